//! The measures by which simulated scans are compared with real ones and with the map: the
//! per-laser structure of a scan (its elevation-angle histogram), and the agreement of a scan's
//! LiDAR visibility with the OSM building visibility of its tile.

use crate::consts::{POLAR_SECTORS, VIS_MAX_RANGE, VIS_MIN_RANGE, VIS_RINGS, VIS_SECTORS};

/// The histogram's range, degrees: the HDL-64E's lasers span -25 to +2 degrees.
pub const ELEVATION_RANGE_DEG: [f64; 2] = [-26.0, 4.0];

/// The share of points per `bin_deg` bin of elevation (`atan2(z, hypot(x, y))` seen from the
/// sensor origin) over [`ELEVATION_RANGE_DEG`].
pub fn elevation_histogram(points: &[[f32; 4]], bin_deg: f64) -> Vec<f64> {
    let [lo, hi] = ELEVATION_RANGE_DEG;
    let n = ((hi - lo) / bin_deg).round() as usize;
    let mut h = vec![0.0; n];
    for p in points {
        let el = (p[2] as f64).atan2((p[0] as f64).hypot(p[1] as f64)).to_degrees();
        let b = ((el - lo) / bin_deg).floor();
        if b >= 0.0 && (b as usize) < n {
            h[b as usize] += 1.0;
        }
    }
    let total = points.len().max(1) as f64;
    h.iter_mut().for_each(|v| *v /= total);
    h
}

/// Pearson's correlation of two equally long series.
pub fn correlation(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "series of different lengths");
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    sab / (saa * sbb).sqrt()
}

/// The share of the OSM polar cells between 3 and 50 m (`vis_first_ring`: 480 radii over
/// 0-50 m by 360 angles over [-pi, pi], counter-clockwise from East, north-up) where the tile's
/// building visibility agrees with the LiDAR visibility of the scan taken there, whose sensor x
/// axis points at `heading` (radians, counter-clockwise from East) and whose max range per
/// sensor-frame sector is `max_range` (sector s covers [-pi + s 2pi/360, -pi + (s+1) 2pi/360)).
/// The pipeline itself never aligns the two (the network is taught rotation invariance); this
/// check does, so a wrong yaw, axis or north convention lowers the agreement.
pub fn visibility_agreement(max_range: &[f32; VIS_SECTORS], heading: f64, first_ring: &[u16; POLAR_SECTORS]) -> f64 {
    use std::f64::consts::{PI, TAU};
    let (mut same, mut cells) = (0usize, 0usize);
    for (j, &first) in first_ring.iter().enumerate() {
        let theta = -PI + j as f64 * TAU / (POLAR_SECTORS - 1) as f64;
        let phi = (theta - heading).rem_euclid(TAU);
        let sector = ((phi / TAU * VIS_SECTORS as f64) as usize + VIS_SECTORS / 2) % VIS_SECTORS;
        for ring in 0..VIS_RINGS {
            let r = VIS_MAX_RANGE * ring as f64 / (VIS_RINGS - 1) as f64;
            if !(VIS_MIN_RANGE..VIS_MAX_RANGE).contains(&r) {
                continue;
            }
            let lidar = r <= max_range[sector] as f64;
            same += (lidar == (ring < first as usize)) as usize;
            cells += 1;
        }
    }
    same as f64 / cells as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histograms_correlations_and_agreement() {
        // points at 10 m on two elevations: -10.05 and +1.05 degrees
        let at = |deg: f64| {
            let r = deg.to_radians();
            [(10.0 * r.cos()) as f32, 0.0, (10.0 * r.sin()) as f32, 0.0]
        };
        let h = elevation_histogram(&[at(-10.05), at(-10.05), at(1.05), at(30.0)], 0.1);
        assert_eq!(h.len(), 300);
        assert_eq!((h[159], h[270]), (0.5, 0.25));
        let a = [1.0, 2.0, 3.0, 4.0];
        assert!((correlation(&a, &[2.0, 4.0, 6.0, 8.0]) - 1.0).abs() < 1e-12);
        assert!((correlation(&a, &[4.0, 3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        // a scan that sees 50 m everywhere agrees with a tile without buildings (first invisible
        // ring 479) everywhere; one that sees nothing beyond 3 m agrees nowhere
        assert_eq!(visibility_agreement(&[50.0; 360], 0.3, &[479; 360]), 1.0);
        assert_eq!(visibility_agreement(&[2.0; 360], 0.3, &[479; 360]), 0.0);
        // a wall 20 m east of a sensor heading north: the scan's sectors to its right (sensor
        // angle -90 deg) see 20 m, the tile's columns at 0 deg (East, j = 179.5) stop at ring 192
        let mut scan = [50.0f32; 360];
        let mut tile = [479u16; 360];
        for k in 0..20 {
            scan[80 + k] = 20.0;
            tile[170 + k] = (20.0f64 / 50.0 * 479.0).ceil() as u16;
        }
        let north = std::f64::consts::FRAC_PI_2;
        let right = visibility_agreement(&scan, north, &tile);
        let wrong = visibility_agreement(&scan, 0.0, &tile);
        assert!(right > 0.995 && wrong < 0.99, "{right} {wrong}");
    }
}
