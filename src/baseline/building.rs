//! The Building descriptor of Cho, Kim, Lee and Ryu ("OpenStreetMap-based LiDAR global
//! localization in urban environment without a prior LiDAR map", RA-L 2022), as the authors
//! define it:
//! - the descriptor: 360 bins of 1°, bin j centred on azimuth j° (counter-clockwise from the
//!   sensor's x axis, or from east on the map), each the planar distance to the nearest
//!   building within 50 m, 0 for none;
//! - the key: the counts of `ceil(d / 5 m)` over the non-empty bins, 10 slices to 50 m,
//!   compared by L1 (rotation invariant: the first stage);
//! - the shift distance: the smallest L1 difference of the two descriptors over the 360
//!   circular shifts (the second stage, which also gives the heading).

use crate::consts::{BUILDING_RANGE_M, BUILDING_RAYS, POLAR_RINGS, POLAR_SECTORS, VIS_MAX_RANGE};

/// The training class of buildings (SemanticKITTI learning map: raw 50 -> 13).
pub const BUILDING_CLASS: u8 = 13;

/// The value of a bin that sees no building within range.
pub const EMPTY: f32 = 0.0;

/// Width of one slice of the key, m (the authors' 5 m: 10 slices to 50 m).
pub const KEY_SLICE_M: f32 = 5.0;

/// The LiDAR side: per 1° wedge centred on each whole degree (`[j - 0.5°, j + 0.5°)`), the
/// smallest planar range of the points labelled building, from `(x, y, training class)` per
/// point in the sensor frame. Points farther than [`BUILDING_RANGE_M`] do not count. The
/// points are the shards' (the reference loader's filter: planar range under 50 m and
/// |z| under 3 m of the sensor, spec §6.2), so no other range or height filter applies.
pub fn lidar(points: impl IntoIterator<Item = (f32, f32, u8)>) -> Vec<f32> {
    let mut d = vec![EMPTY; BUILDING_RAYS];
    for (x, y, _) in points.into_iter().filter(|p| p.2 == BUILDING_CLASS) {
        let (x, y) = (x as f64, y as f64);
        let rho = x.hypot(y);
        if !(rho > 0.0 && rho <= BUILDING_RANGE_M) {
            continue;
        }
        let j = (y.atan2(x).to_degrees().round() as i64).rem_euclid(BUILDING_RAYS as i64) as usize;
        let rho = rho as f32;
        if d[j] == EMPTY || rho < d[j] {
            d[j] = rho;
        }
    }
    d
}

/// The map side from a tile's raster instead of its footprints (`--building-map raster`): per
/// bin, the distance to the first building-outline sample along the ray of OPAL's building
/// visibility nearest the bin's azimuth (`vis_first_ring`: 360 rays over
/// `linspace(-π, π, 360)`, 480 radii over 0-50 m from the centre of crop pixel (100, 100);
/// 479 where the ray meets none).
pub fn raster(first_ring: &[u16; POLAR_SECTORS]) -> Vec<f32> {
    let ring_m = VIS_MAX_RANGE / (POLAR_RINGS - 1) as f64;
    (0..BUILDING_RAYS)
        .map(|j| {
            // azimuth j° in [-180°, 180°), as a fraction of the turn from -180°
            let turn = ((j as f64 + 180.0) / 360.0).fract();
            let s = (turn * (POLAR_SECTORS - 1) as f64).round() as usize;
            let first = first_ring[s] as usize;
            let r = first as f64 * ring_m;
            if first >= POLAR_RINGS - 1 || r > BUILDING_RANGE_M {
                EMPTY
            } else {
                r as f32
            }
        })
        .collect()
}

/// The key of a descriptor: `slices` counts, the bins with `ceil(d / 5 m)` = 1, 2, ...,
/// `slices` (a distance past the last slice counts in it).
pub fn key(d: &[f32], slices: usize) -> Vec<f32> {
    let mut k = vec![0.0; slices];
    for &v in d.iter().filter(|&&v| v != EMPTY) {
        let s = ((v / KEY_SLICE_M).ceil() as usize).clamp(1, slices);
        k[s - 1] += 1.0;
    }
    k
}

/// The L1 distance of two keys.
pub fn key_distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum()
}

/// A query ready for many shift distances: its non-empty bins.
pub struct Query {
    bins: Vec<(usize, f64)>,
}

impl Query {
    pub fn new(d: &[f32]) -> Query {
        assert_eq!(d.len(), BUILDING_RAYS, "a Building descriptor of {} bins", d.len());
        Query { bins: d.iter().enumerate().filter(|(_, &v)| v != EMPTY).map(|(i, &v)| (i, v as f64)).collect() }
    }

    /// [`shift_distance`] of this query to `b`, from the query's non-empty bins only: an empty
    /// query bin adds `b`'s value, so the sum is `Σ b + Σ_{q_i ≠ 0} (|q_i − b_{i+k}| − b_{i+k})`.
    pub fn shift_distance(&self, b: &[f32]) -> (f32, usize) {
        let n = BUILDING_RAYS;
        let total: f64 = b.iter().map(|&v| v as f64).sum();
        let twice: Vec<f64> = b.iter().chain(b).map(|&v| v as f64).collect();
        let mut best = (f64::INFINITY, 0);
        for k in 0..n {
            let t = &twice[k..k + n];
            let sum = total + self.bins.iter().map(|&(i, q)| (q - t[i]).abs() - t[i]).sum::<f64>();
            if sum < best.0 {
                best = (sum, k);
            }
        }
        (best.0.max(0.0) as f32, best.1)
    }
}

/// The shift distance of two descriptors and the shift that gives it: the smallest, over the
/// circular shifts k, of `Σ_i |a_i − b_{(i + k) mod 360}|` over all bins (an empty bin is 0);
/// ties go to the smaller shift. A copy of `a` turned by r bins (`b_{(i + r) mod 360} = a_i`)
/// is at distance 0 at shift r. This is the definition, computed directly; [`Query`] computes
/// the same from the query's non-empty bins.
pub fn shift_distance(a: &[f32], b: &[f32]) -> (f32, usize) {
    assert_eq!(a.len(), b.len(), "descriptors of different sizes");
    let n = a.len();
    let mut best = (f64::INFINITY, 0);
    for k in 0..n {
        let sum: f64 = a.iter().enumerate().map(|(i, &x)| (x as f64 - b[(i + k) % n] as f64).abs()).sum();
        if sum < best.0 {
            best = (sum, k);
        }
    }
    (best.0 as f32, best.1)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::map::footprints::Footprints;
    use crate::map::mapdata::MapData;
    use crate::map::mosaic::{Mosaic, Region};
    use crate::map::polar::first_invisible_ring;
    use std::path::Path;

    /// Tiles of the Karlsruhe sample with buildings in view: their rasters, first invisible
    /// rings and building rays.
    pub(crate) fn karlsruhe_tiles() -> Vec<(Vec<u8>, [u16; POLAR_SECTORS], [f32; BUILDING_RAYS])> {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/osm/ira_2011_09_26_drive_0005_sync.osm.pbf");
        let osm = crate::map::osm::read(&path).unwrap();
        let proj = crate::geo::projection::Projection::new(49.0113, 8.4231);
        let region = Region::new(-400.0, -400.0, 400.0, 400.0).unwrap();
        let map = MapData::build(&osm, &proj, region.rect(), Default::default()).unwrap();
        let mosaic = Mosaic::render(&map, &region, &crate::util::progress::Progress::hidden());
        let footprints = Footprints::of(&map);
        let mut tiles = Vec::new();
        for y in (-150..=150).step_by(30) {
            for x in (-150..=150).step_by(30) {
                let crop = mosaic.crop([x as f64, y as f64]);
                let first = first_invisible_ring(&crop.raster);
                // in the open (no building within 2 m, as on a street), with buildings in view
                if first.iter().all(|&f| f > 20) && first.iter().filter(|&&f| f < 479).count() > 40 {
                    tiles.push((crop.raster, first, footprints.rays([x as f64, y as f64])));
                }
            }
        }
        tiles
    }

    /// A point of the building class at range `r` and azimuth `deg`.
    fn at(r: f64, deg: f64) -> (f32, f32, u8) {
        let a = deg.to_radians();
        ((r * a.cos()) as f32, (r * a.sin()) as f32, BUILDING_CLASS)
    }

    #[test]
    fn the_lidar_bins_are_centred_on_whole_degrees_and_hold_the_nearest_building() {
        let d = lidar([at(10.0, 0.25), at(12.0, 0.45), at(8.0, 0.55), at(20.0, -0.4), at(30.0, 359.6)]);
        // 0.25°, 0.45°, -0.4° and 359.6° fall in bin 0 (the nearest, 10 m); 0.55° in bin 1
        assert!((d[0] - 10.0).abs() < 1e-5 && (d[1] - 8.0).abs() < 1e-5, "{:?}", &d[..2]);
        assert!(d[2..].iter().all(|&v| v == EMPTY));
        // other classes and points past 50 m do not count
        let (x, y, _) = at(10.0, 90.0);
        assert!(lidar([(x, y, 9), at(50.5, 180.0)]).iter().all(|&v| v == EMPTY));
    }

    #[test]
    fn the_key_counts_the_five_metre_slices_of_the_non_empty_bins() {
        let mut d = vec![EMPTY; 360];
        d[..4].copy_from_slice(&[0.1, 5.0, 5.01, 49.9]);
        d[100] = 50.0;
        d[200] = 12.0;
        // ceil(d / 5): 1, 1, 2, 10, 10, 3; empty bins count nowhere
        assert_eq!(key(&d, 10), vec![2.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0]);
        let mut turned = d.clone();
        turned.rotate_left(77);
        assert_eq!(key(&turned, 10), key(&d, 10));
        assert_eq!(key_distance(&key(&d, 10), &key(&vec![EMPTY; 360], 10)), 6.0);
    }

    #[test]
    fn the_shift_distance_finds_the_turn_of_a_rotated_copy() {
        let mut rng = crate::util::rng::Rng::new(3);
        let a: Vec<f32> = (0..360).map(|_| if rng.unit() < 0.4 { EMPTY } else { (rng.unit() * 50.0) as f32 }).collect();
        for r in [0usize, 1, 90, 271, 359] {
            // b_{(i + r) mod 360} = a_i
            let mut b = a.clone();
            b.rotate_right(r);
            assert_eq!(shift_distance(&a, &b), (0.0, r), "turn {r}");
            assert_eq!(Query::new(&a).shift_distance(&b), (0.0, r), "turn {r}, from the non-empty bins");
        }
        // against another descriptor, the two computations agree
        let c: Vec<f32> = (0..360).map(|_| if rng.unit() < 0.7 { EMPTY } else { (rng.unit() * 50.0) as f32 }).collect();
        let (direct, fast) = (shift_distance(&a, &c), Query::new(&a).shift_distance(&c));
        assert!((direct.0 - fast.0).abs() < 1e-2 && direct.1 == fast.1, "{direct:?} vs {fast:?}");
        // the L1 over every bin: an empty query against a tile is the tile's sum
        let sum: f32 = c.iter().sum();
        assert!((Query::new(&vec![EMPTY; 360]).shift_distance(&c).0 - sum).abs() < 1e-2);
    }

    #[test]
    fn the_raster_form_follows_the_footprints_within_a_pixel() {
        // the raster ray nearest each degree against the exact ray cast at the same point: on
        // the bins both see, the median difference is under a pixel (0.5 m)
        let tiles = karlsruhe_tiles();
        assert!(tiles.len() >= 8, "{} tiles with buildings", tiles.len());
        let mut diffs = Vec::new();
        for (_, first, rays) in &tiles {
            let r = raster(first);
            diffs.extend(r.iter().zip(rays).filter(|(a, b)| **a != EMPTY && **b != EMPTY).map(|(a, b)| (a - b).abs()));
        }
        diffs.sort_by(f32::total_cmp);
        let median = diffs[diffs.len() / 2];
        println!("check: raster vs vector building rays: median |difference| {median:.3} m over {} bins", diffs.len());
        assert!(median < 0.5, "median {median}");
    }
}
