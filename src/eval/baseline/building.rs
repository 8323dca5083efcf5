//! The Building descriptor (Cho et al., RA-L 2022) in OPAL's cross-modal form: per angular bin
//! around the sensor (or the tile centre), the horizontal distance to the nearest building, and a
//! rotation-invariant match: the smallest, over circular shifts, mean absolute difference over
//! the bins valid in both.

use crate::consts::{POLAR_RINGS, POLAR_SECTORS, VIS_MAX_RANGE};

/// The training class of buildings (SemanticKITTI learning map: raw 50 -> 13).
pub const BUILDING_CLASS: u8 = 13;

/// The value of a bin that sees no building within range.
pub const EMPTY: f32 = -1.0;

/// The descriptor's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Building {
    /// Angular bins over the full turn; bin b covers `[-pi + b 2pi/bins, -pi + (b+1) 2pi/bins)`.
    pub bins: usize,
    /// Distances beyond this are no building, m (50 m: the reach of a tile and of OPAL's masks).
    pub max_range: f32,
}

impl Default for Building {
    fn default() -> Building {
        Building { bins: 360, max_range: VIS_MAX_RANGE as f32 }
    }
}

impl Building {
    fn bin(&self, phi: f64) -> usize {
        let t = (phi + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU;
        ((t * self.bins as f64) as usize).min(self.bins - 1)
    }

    /// The LiDAR side: per bin the smallest horizontal range ρ of the building points, from
    /// `(ρ, φ, training class)` per point (`φ` counter-clockwise from the sensor's x axis).
    pub fn lidar(&self, points: impl IntoIterator<Item = (f32, f32, u8)>) -> Vec<f32> {
        let mut d = vec![EMPTY; self.bins];
        for (rho, phi, class) in points {
            if class == BUILDING_CLASS && rho <= self.max_range {
                let b = &mut d[self.bin(phi as f64)];
                if *b == EMPTY || rho < *b {
                    *b = rho;
                }
            }
        }
        d
    }

    /// The OSM side, from a tile's first invisible ring per angle (`vis_first_ring`: the first
    /// building-outline sample along each of 360 rays over [-pi, pi], 480 radii over 0-50 m; 479
    /// where the ray meets none): per bin, the distance of that ring along the ray nearest the
    /// bin's centre.
    pub fn osm(&self, first_ring: &[u16; POLAR_SECTORS]) -> Vec<f32> {
        let ring_m = VIS_MAX_RANGE / (POLAR_RINGS - 1) as f64;
        (0..self.bins)
            .map(|b| {
                let centre = (b as f64 + 0.5) / self.bins as f64; // of the turn, from -pi
                let j = (centre * (POLAR_SECTORS - 1) as f64).round() as usize;
                let first = first_ring[j] as usize;
                let r = (first as f64 * ring_m) as f32;
                if first >= POLAR_RINGS - 1 || r > self.max_range {
                    EMPTY
                } else {
                    r
                }
            })
            .collect()
    }
}

/// Building²'s rotation-invariant key of a descriptor: the share of its bins whose distance falls
/// in each of `slices` equal slices of `[0, max_range]`, then the share of empty bins.
pub fn key(d: &[f32], max_range: f32, slices: usize) -> Vec<f32> {
    let mut k = vec![0.0; slices + 1];
    for &v in d {
        let i = if v == EMPTY { slices } else { ((v / max_range * slices as f32) as usize).min(slices - 1) };
        k[i] += 1.0 / d.len() as f32;
    }
    k
}

/// The share of the sparser descriptor's valid bins that a shift must overlap to count: without
/// it, a shift that lines up one or two bins by chance would match unrelated places.
pub const MIN_OVERLAP: f32 = 0.5;

/// The rotation-invariant distance of two descriptors and the shift that gives it: the smallest,
/// over circular shifts k, mean of `|a[i] - b[(i + k) mod n]|` over the bins valid in both, among
/// the shifts where those bins are at least [`MIN_OVERLAP`] of the sparser descriptor's valid
/// bins; `None` when no shift qualifies (for instance when either side sees no building).
pub fn shift_distance(a: &[f32], b: &[f32]) -> Option<(f32, usize)> {
    assert_eq!(a.len(), b.len(), "descriptors of different sizes");
    let n = a.len();
    let valid = |d: &[f32]| d.iter().filter(|&&v| v != EMPTY).count();
    let need = ((MIN_OVERLAP * valid(a).min(valid(b)) as f32).ceil() as usize).max(1);
    let mut best: Option<(f32, usize)> = None;
    for k in 0..n {
        let (mut sum, mut count) = (0.0f32, 0usize);
        for (i, &x) in a.iter().enumerate() {
            let y = b[(i + k) % n];
            if x != EMPTY && y != EMPTY {
                sum += (x - y).abs();
                count += 1;
            }
        }
        if count >= need {
            let d = sum / count as f32;
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, k));
            }
        }
    }
    best
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::map::mapdata::MapData;
    use crate::map::mosaic::{Mosaic, Region};
    use crate::map::polar::first_invisible_ring;
    use std::path::Path;

    /// Crops of the Karlsruhe sample with buildings in view, and their first invisible rings.
    pub(crate) fn karlsruhe_tiles() -> Vec<(Vec<u8>, [u16; POLAR_SECTORS])> {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/osm/ira_2011_09_26_drive_0005_sync.osm.pbf");
        let osm = crate::map::osm::read(&path).unwrap();
        let proj = crate::geo::projection::Projection::new(49.0113, 8.4231);
        let region = Region::new(-400.0, -400.0, 400.0, 400.0).unwrap();
        let map = MapData::build(&osm, &proj, region.rect()).unwrap();
        let mosaic = Mosaic::render(&map, &region, &crate::util::progress::Progress::hidden());
        let mut tiles = Vec::new();
        for y in (-150..=150).step_by(30) {
            for x in (-150..=150).step_by(30) {
                let crop = mosaic.crop([x as f64, y as f64]);
                let first = first_invisible_ring(&crop.raster);
                // in the open (no building within 2 m, as on a street), with buildings in view
                if first.iter().all(|&f| f > 20) && first.iter().filter(|&&f| f < 479).count() > 40 {
                    tiles.push((crop.raster, first));
                }
            }
        }
        tiles
    }

    #[test]
    fn a_scan_turned_by_whole_bins_matches_at_the_same_distance_with_the_shift_recovered() {
        let b = Building::default();
        // building points at ranges that vary with the angle, and some of other classes
        let points: Vec<(f32, f32, u8)> = (0..3000)
            .map(|k| {
                // a range that grows with the angle: no shift but the true one lines it up
                let phi = -3.1 + k as f32 * 0.002;
                (10.0 + 0.01 * k as f32, phi, if k % 7 == 0 { 9 } else { BUILDING_CLASS })
            })
            .collect();
        let scan = b.lidar(points.iter().copied());
        let tile = scan.clone();
        let (d0, k0) = shift_distance(&scan, &tile).unwrap();
        assert_eq!((d0, k0), (0.0, 0));
        for turn in [1usize, 17, 90, 359] {
            let step = std::f32::consts::TAU / 360.0;
            let turned = b.lidar(points.iter().map(|&(r, phi, c)| {
                let p = phi + turn as f32 * step;
                (r, if p >= std::f32::consts::PI { p - std::f32::consts::TAU } else { p }, c)
            }));
            let (d, k) = shift_distance(&turned, &tile).unwrap();
            assert!((d - d0).abs() < 0.05, "turn {turn}: {d} vs {d0}");
            assert_eq!(k, (360 - turn) % 360, "turn {turn}");
        }
        assert_eq!(shift_distance(&[EMPTY; 4], &[1.0; 4]), None);
    }

    #[test]
    fn tiles_with_buildings_retrieve_themselves() {
        let b = Building::default();
        let tiles = karlsruhe_tiles();
        assert!(tiles.len() >= 8, "{} tiles with buildings", tiles.len());
        let osm: Vec<Vec<f32>> = tiles.iter().map(|t| b.osm(&t.1)).collect();
        for (i, q) in osm.iter().enumerate() {
            let dist = |j: usize| shift_distance(q, &osm[j]).map_or(f32::INFINITY, |v| v.0);
            let best = (0..osm.len()).min_by(|&x, &y| dist(x).total_cmp(&dist(y))).unwrap();
            assert_eq!(best, i, "tile {i} retrieved tile {best} (distances {} and {})", dist(i), dist(best));
        }
    }

    #[test]
    fn the_key_ignores_rotation_and_two_stages_still_retrieve_the_tile() {
        let b = Building::default();
        let osm: Vec<Vec<f32>> = karlsruhe_tiles().iter().map(|t| b.osm(&t.1)).collect();
        let keys: Vec<Vec<f32>> = osm.iter().map(|d| key(d, b.max_range, 10)).collect();
        let mut turned = osm[0].clone();
        turned.rotate_left(123);
        assert_eq!(key(&turned, b.max_range, 10), keys[0]);
        assert!((keys[0].iter().sum::<f32>() - 1.0).abs() < 1e-5);
        for (i, q) in osm.iter().enumerate() {
            let ranked = super::super::rank_two_stage(&keys[i], &keys, 5, |j| shift_distance(q, &osm[j]).map(|v| v.0));
            assert_eq!(ranked[0].0, i, "tile {i}");
        }
    }

    #[test]
    fn the_building_pixels_of_a_tile_as_dense_points_give_its_descriptor() {
        // every outline pixel of a tile as a 5 x 5 grid of points over its square, seen from the
        // centre of pixel (100, 100): as dense as a LiDAR's returns from a wall
        let b = Building::default();
        let plane = crate::consts::TILE_PX * crate::consts::TILE_PX;
        let (mut compared, mut worst) = (0, 0.0f32);
        for (raster, first) in karlsruhe_tiles() {
            let outline = &raster[plane..2 * plane];
            let mut points = Vec::new();
            for (i, _) in outline.iter().enumerate().filter(|(_, &v)| v == 5) {
                let (row, col) = ((i / 200) as f32, (i % 200) as f32);
                for k in 0..25 {
                    let (dr, dc) = ((k / 5) as f32 / 5.0 - 0.4, (k % 5) as f32 / 5.0 - 0.4);
                    let (x, y) = ((col + dc - 100.0) * 0.5, (100.0 - row - dr) * 0.5);
                    points.push((x.hypot(y), y.atan2(x), BUILDING_CLASS));
                }
            }
            let lidar = b.lidar(points);
            let tile = b.osm(&first);
            let diffs: Vec<f32> = lidar
                .iter()
                .zip(&tile)
                .filter(|(l, t)| **l != EMPTY && **t != EMPTY)
                .map(|(l, t)| (t - l).abs())
                .collect();
            let mut sorted = diffs.clone();
            sorted.sort_by(f32::total_cmp);
            let median = sorted[sorted.len() / 2];
            assert!(median < 0.5, "median difference {median} m over {} bins", diffs.len());
            worst = worst.max(median);
            compared += 1;
        }
        println!("check: building pixels as points vs the OSM descriptor: per-tile median |difference| at most {worst:.2} m ({compared} tiles)");
        assert!(compared >= 8);
    }
}
