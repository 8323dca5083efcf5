//! The Building descriptor (Cho et al., RA-L 2022) in OPAL's cross-modal form: per angular bin
//! around the sensor (or the tile centre), the horizontal distance to the nearest building, and a
//! rotation-invariant match: the smallest, over circular shifts, root mean square difference
//! over the bins valid in both.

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

/// Building²'s rotation-invariant key of a descriptor, for the first stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Key {
    /// The share of the bins whose distance falls in each of `slices` equal slices of
    /// `[0, max_range]`, then the share of empty bins (`slices + 1` values).
    Histogram { slices: usize },
    /// The distances sorted, empty bins as `max_range`, divided by `max_range` (`bins` values).
    Sorted,
}

impl Default for Key {
    fn default() -> Key {
        Key::Histogram { slices: 10 }
    }
}

impl Key {
    /// The key of descriptor `d` of a Building with reach `max_range`.
    pub fn of(&self, d: &[f32], max_range: f32) -> Vec<f32> {
        match *self {
            Key::Histogram { slices } => {
                let mut k = vec![0.0; slices + 1];
                for &v in d {
                    let i =
                        if v == EMPTY { slices } else { ((v / max_range * slices as f32) as usize).min(slices - 1) };
                    k[i] += 1.0 / d.len() as f32;
                }
                k
            }
            Key::Sorted => {
                let mut k: Vec<f32> = d.iter().map(|&v| if v == EMPTY { 1.0 } else { v / max_range }).collect();
                k.sort_by(f32::total_cmp);
                k
            }
        }
    }
}

/// The share of the denser descriptor's valid bins that a shift must pair to count: without
/// it, a tile that sees few buildings would match any scan on the few bins that line up by
/// chance (on a simulated drive, a share of the sparser descriptor's bins let such tiles take
/// most of Building¹'s top-1 places).
pub const MIN_OVERLAP: f32 = 0.5;

/// The rotation-invariant distance of two descriptors and the shift that gives it: the smallest,
/// over circular shifts k, root mean square of `a[i] - b[(i + k) mod n]` over the bins valid in
/// both, among the shifts where those bins are at least [`MIN_OVERLAP`] of the denser
/// descriptor's valid bins; `None` when no shift qualifies (for instance when either side sees
/// no building). Ties go to the smaller shift. This is the definition, computed directly
/// (O(n²)); [`super::correlate`] computes the same by circular correlation.
pub fn shift_distance(a: &[f32], b: &[f32]) -> Option<(f32, usize)> {
    assert_eq!(a.len(), b.len(), "descriptors of different sizes");
    let n = a.len();
    let need = super::correlate::min_overlap(super::correlate::valid(a), super::correlate::valid(b))?;
    let mut best: Option<(f32, usize)> = None;
    for k in 0..n {
        let (mut sum, mut count) = (0.0f64, 0usize);
        for (i, &x) in a.iter().enumerate() {
            let y = b[(i + k) % n];
            if x != EMPTY && y != EMPTY {
                sum += ((x - y) as f64).powi(2);
                count += 1;
            }
        }
        if count >= need {
            let d = (sum / count as f64).sqrt() as f32;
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

    fn descriptors(rows: &[Vec<f32>]) -> crate::eval::Descriptors {
        crate::eval::Descriptors { dim: rows[0].len(), values: rows.concat() }
    }

    #[test]
    fn tiles_with_buildings_retrieve_themselves() {
        let b = Building::default();
        let tiles = karlsruhe_tiles();
        assert!(tiles.len() >= 8, "{} tiles with buildings", tiles.len());
        let osm = descriptors(&tiles.iter().map(|t| b.osm(&t.1)).collect::<Vec<_>>());
        let cfg = super::super::BaselineConfig::default();
        let hidden = crate::util::progress::Progress::hidden();
        let ranked = super::super::rank(super::super::Baseline::Building1, &cfg, &osm, &osm, 3, &hidden);
        for (i, r) in ranked.iter().enumerate() {
            assert_eq!(r[0].0, i, "tile {i}: {r:?}");
            assert!(r[0].1.abs() < 1e-3 && r[1].1 < -0.1, "tile {i}: {r:?}");
        }
    }

    #[test]
    fn the_key_ignores_rotation_and_two_stages_still_retrieve_the_tile() {
        let b = Building::default();
        let rows: Vec<Vec<f32>> = karlsruhe_tiles().iter().map(|t| b.osm(&t.1)).collect();
        let keys: Vec<Vec<f32>> = rows.iter().map(|d| Key::default().of(d, b.max_range)).collect();
        let mut turned = rows[0].clone();
        turned.rotate_left(123);
        assert_eq!(Key::default().of(&turned, b.max_range), keys[0]);
        assert_eq!(Key::Sorted.of(&turned, b.max_range), Key::Sorted.of(&rows[0], b.max_range));
        assert!((keys[0].iter().sum::<f32>() - 1.0).abs() < 1e-5);
        let hidden = crate::util::progress::Progress::hidden();
        for key in [Key::default(), Key::Sorted] {
            let cfg = super::super::BaselineConfig { key, candidates: Some(5), ..Default::default() };
            let osm = descriptors(&rows);
            let ranked = super::super::rank(super::super::Baseline::Building2, &cfg, &osm, &osm, 10, &hidden);
            for (i, r) in ranked.iter().enumerate() {
                assert_eq!(r[0].0, i, "{key:?}, tile {i}");
                assert!(r.len() <= 5, "{key:?}: more than the candidates");
            }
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
