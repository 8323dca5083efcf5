//! Scan Context (Kim and Kim, "Scan Context: egocentric spatial descriptor for place
//! recognition within 3D point cloud map", IROS 2018; the authors' code
//! `gisbi-kim/scancontext_tro`) in OPAL's cross-modal form: building points only on both sides
//! (the LiDAR's points of the building class; a tile's building-outline pixels as points),
//! binned into a ring x sector matrix around the sensor or the tile centre.
//!
//! The published form (`scan-context`, [`ScanContext::PUBLISHED`]): 20 rings over 80 m, 60
//! sectors of 6° from azimuth 0; a LiDAR cell holds the largest `z + 2 m` of its points (the
//! code's `LIDAR_HEIGHT`), 0 when empty; the map has no heights, so a map cell holds 1 where
//! an outline pixel falls. The ring key is each ring's occupied share (the paper's; the C++
//! code takes each ring's mean), its 10 nearest tiles (the code's
//! `NUM_CANDIDATES_FROM_TREE`) are re-ranked by the column-shift distance over all 60 shifts
//! (the paper's; the C++ code searches ±3 shifts around a sector-key alignment, which does not
//! hold across modalities). The variant `scan-context-binary` (this project's first form):
//! 50 m, binary cells on both sides, as many candidates as the metrics read.

use super::building::BUILDING_CLASS;
use crate::consts::{PPM, TILE_PX};
use crate::map::classes::Class;

/// The sensor's height the authors' code adds to z so that cell values are positive, m.
pub const LIDAR_HEIGHT_M: f32 = 2.0;

/// The descriptor's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanContext {
    /// Rings (the paper: 20).
    pub rings: usize,
    /// Sectors (the paper: 60).
    pub sectors: usize,
    /// Radius of the outer ring, m (the paper: 80 m).
    pub max_range: f32,
    /// LiDAR cells hold the largest `z + 2 m` (the paper), or 1 (binary).
    pub heights: bool,
}

impl ScanContext {
    /// The authors' parameters.
    pub const PUBLISHED: ScanContext = ScanContext { rings: 20, sectors: 60, max_range: 80.0, heights: true };
    /// The variant: a tile's 50 m reach, binary cells.
    pub const BINARY: ScanContext = ScanContext { rings: 20, sectors: 60, max_range: 50.0, heights: false };

    /// Values of a context: `rings x sectors`, row-major (ring r, sector s at
    /// `r * sectors + s`).
    pub fn cells(&self) -> usize {
        self.rings * self.sectors
    }

    /// The cell of a point at planar range `rho` and azimuth `phi` (radians), if within range:
    /// ring `floor(rho / max_range * rings)`, sector `floor(θ / 360° * sectors)` with θ the
    /// azimuth in [0°, 360°).
    fn cell(&self, rho: f32, phi: f32) -> Option<usize> {
        if rho.is_nan() || rho >= self.max_range || !phi.is_finite() {
            return None;
        }
        let ring = ((rho / self.max_range * self.rings as f32) as usize).min(self.rings - 1);
        let t = phi.rem_euclid(std::f32::consts::TAU) / std::f32::consts::TAU;
        let sector = ((t * self.sectors as f32) as usize).min(self.sectors - 1);
        Some(ring * self.sectors + sector)
    }

    /// The LiDAR side, from `(x, y, z, training class)` per point (sensor frame).
    pub fn lidar(&self, points: impl IntoIterator<Item = (f32, f32, f32, u8)>) -> Vec<f32> {
        let mut c = vec![f32::NEG_INFINITY; self.cells()];
        for (x, y, z, class) in points {
            if class != BUILDING_CLASS {
                continue;
            }
            if let Some(i) = self.cell(x.hypot(y), y.atan2(x)) {
                c[i] = c[i].max(if self.heights { z + LIDAR_HEIGHT_M } else { 1.0 });
            }
        }
        c.iter().map(|&v| if v == f32::NEG_INFINITY { 0.0 } else { v }).collect()
    }

    /// The OSM side: the building-outline pixels of a `[3, 200, 200]` tile raster as points,
    /// seen from the centre of pixel (100, 100) (the polar sampler's centre), north up.
    pub fn osm(&self, raster: &[u8]) -> Vec<f32> {
        let mut c = vec![0.0; self.cells()];
        let plane = TILE_PX * TILE_PX;
        let metre = 1.0 / PPM as f32;
        let centre = (TILE_PX / 2) as f32;
        for (i, &v) in raster[plane..2 * plane].iter().enumerate() {
            if v == Class::BUILDING_OUTLINE.index {
                let (row, col) = ((i / TILE_PX) as f32, (i % TILE_PX) as f32);
                let (x, y) = ((col - centre) * metre, (centre - row) * metre);
                if let Some(i) = self.cell(x.hypot(y), y.atan2(x)) {
                    c[i] = 1.0;
                }
            }
        }
        c
    }

    /// The ring key of a context: the occupied (non-zero) share of each ring (rotation
    /// invariant).
    pub fn ring_key(&self, c: &[f32]) -> Vec<f32> {
        c.chunks(self.sectors).map(|r| r.iter().filter(|&&v| v != 0.0).count() as f32 / self.sectors as f32).collect()
    }

    /// The column-shift distance of Scan Context and its shift: over circular shifts k of `b`'s
    /// sectors, 1 minus the mean cosine similarity of the column pairs where both columns hold
    /// something; the smallest over k (ties: the smaller shift). `None` when no shift pairs two
    /// non-empty columns.
    pub fn shift_distance(&self, a: &[f32], b: &[f32]) -> Option<(f32, usize)> {
        assert!(a.len() == self.cells() && b.len() == self.cells(), "scan contexts of another size");
        let n = self.sectors;
        // the columns scaled to unit length (empty ones stay zero), sector-major
        let unit = |c: &[f32]| -> (Vec<f32>, Vec<bool>) {
            let mut cols = vec![0.0; c.len()];
            let mut full = vec![false; n];
            for s in 0..n {
                let norm = (0..self.rings).map(|r| c[r * n + s] * c[r * n + s]).sum::<f32>().sqrt();
                if norm > 0.0 {
                    full[s] = true;
                    for r in 0..self.rings {
                        cols[s * self.rings + r] = c[r * n + s] / norm;
                    }
                }
            }
            (cols, full)
        };
        let ((ua, fa), (ub, fb)) = (unit(a), unit(b));
        let mut best: Option<(f32, usize)> = None;
        for k in 0..n {
            let (mut sum, mut count) = (0.0f32, 0usize);
            for s in (0..n).filter(|&s| fa[s] && fb[(s + k) % n]) {
                let t = (s + k) % n;
                let (x, y) = (&ua[s * self.rings..(s + 1) * self.rings], &ub[t * self.rings..(t + 1) * self.rings]);
                sum += x.iter().zip(y).map(|(p, q)| p * q).sum::<f32>();
                count += 1;
            }
            if count > 0 {
                let d = (1.0 - sum / count as f32).max(0.0);
                if best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, k));
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A building point at range `r`, azimuth `phi` (radians) and height `z`.
    fn at(r: f32, phi: f32, z: f32) -> (f32, f32, f32, u8) {
        (r * phi.cos(), r * phi.sin(), z, BUILDING_CLASS)
    }

    #[test]
    fn a_turned_scan_matches_itself_at_the_turn() {
        for sc in [ScanContext::PUBLISHED, ScanContext::BINARY] {
            // walls at ranges and heights that grow with the angle
            let walls: Vec<(f32, f32, f32)> =
                (0..2000).map(|k| (5.0 + 0.02 * k as f32, -3.1 + k as f32 * 0.003, -1.0 + 0.001 * k as f32)).collect();
            let a = sc.lidar(walls.iter().map(|&(r, phi, z)| at(r, phi, z)));
            assert_eq!(sc.shift_distance(&a, &a), Some((0.0, 0)));
            // turned by 7 sectors (42 degrees)
            let step = std::f32::consts::TAU / 60.0;
            let turned = sc.lidar(walls.iter().map(|&(r, phi, z)| at(r, phi + 7.0 * step, z)));
            let (d, k) = sc.shift_distance(&turned, &a).unwrap();
            assert!(d < 0.1 && k == 53, "{sc:?}: {d} at shift {k}");
            let keys = sc.ring_key(&a).into_iter().zip(sc.ring_key(&turned));
            assert!(keys.into_iter().all(|(x, y)| (x - y).abs() <= 1.0 / 60.0 + 1e-6), "ring keys differ");
            let other = sc.lidar(walls.iter().map(|&(r, phi, z)| at(45.0 - 0.5 * r, phi, z)));
            assert!(sc.shift_distance(&other, &a).unwrap().0 > d);
            assert_eq!(sc.shift_distance(&sc.lidar([]), &a), None);
        }
    }

    #[test]
    fn a_published_cell_holds_the_highest_point_plus_the_sensor_height() {
        let sc = ScanContext::PUBLISHED;
        // two points in ring 2 (8-12 m over 80 m), sector 0 (azimuth 0-6°), one of another class
        let c = sc.lidar([at(9.0, 0.02, 0.5), at(10.0, 0.05, 1.25), (9.5, 0.1, 2.9, 9)]);
        assert_eq!(c[2 * 60], 1.25 + LIDAR_HEIGHT_M);
        assert_eq!(c.iter().filter(|&&v| v != 0.0).count(), 1);
        assert_eq!(ScanContext::BINARY.lidar([at(9.0, 0.02, 0.5)]).iter().sum::<f32>(), 1.0);
        // azimuth 359° is the last sector, not the first
        let c = sc.lidar([at(9.0, 359f32.to_radians(), 0.0)]);
        assert!(c[2 * 60 + 59] > 0.0, "{:?}", &c[120..180]);
    }

    #[test]
    fn tiles_with_buildings_are_their_own_best_match_through_the_ring_key() {
        let sc = ScanContext::BINARY;
        let tiles = crate::baseline::building::tests::karlsruhe_tiles();
        let contexts: Vec<Vec<f32>> = tiles.iter().map(|t| sc.osm(&t.0)).collect();
        let cfg = super::super::BaselineConfig { candidates: Some(10), ..Default::default() };
        let db = crate::net::retrieval::Descriptors { dim: sc.cells(), values: contexts.concat() };
        let hidden = crate::util::progress::Progress::hidden();
        let all = super::super::rank(super::super::Baseline::ScanContextBinary, &cfg, &db, &db, 10, &hidden);
        for (i, ranked) in all.iter().enumerate() {
            // a sparse context can match another perfectly over the column pairs both occupy
            // (the original's distance ignores columns empty on either side), so the tile is
            // among the best, at distance 0 (to rounding), rather than alone
            assert!(ranked[0].1 > -1e-6, "tile {i}: {:?}", ranked[0]);
            assert!(ranked.iter().take_while(|r| r.1 > -1e-6).any(|r| r.0 == i), "tile {i}: {:?}", &ranked[..3]);
        }
    }
}
