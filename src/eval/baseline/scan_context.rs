//! Scan Context (Kim and Kim, IROS 2018) in OPAL's cross-modal form: building points only on
//! both sides (LiDAR points of the building class; a tile's building-outline pixels as points),
//! binned into a ring x sector matrix around the sensor or the tile centre. The bin value is
//! binary (occupied or not), since the map has no heights. The ring key (the occupied share of
//! each ring) is rotation invariant and finds candidates; the column-shift cosine distance
//! re-ranks them.

use super::building::BUILDING_CLASS;
use crate::consts::{PPM, TILE_PX};
use crate::map::classes::Class;

/// The descriptor's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanContext {
    /// Rings (the paper: 20).
    pub rings: usize,
    /// Sectors (the paper: 60).
    pub sectors: usize,
    /// Radius of the outer ring, m (the paper: 80 m; a tile reaches 50 m, the default here).
    pub max_range: f32,
}

impl Default for ScanContext {
    fn default() -> ScanContext {
        ScanContext { rings: 20, sectors: 60, max_range: 50.0 }
    }
}

impl ScanContext {
    /// Values of a context: `rings x sectors`, row-major (ring r, sector s at
    /// `r * sectors + s`), 0 or 1.
    pub fn cells(&self) -> usize {
        self.rings * self.sectors
    }

    fn mark(&self, c: &mut [f32], rho: f32, phi: f32) {
        if rho.is_nan() || rho >= self.max_range || !phi.is_finite() {
            return;
        }
        let ring = ((rho / self.max_range * self.rings as f32) as usize).min(self.rings - 1);
        let t = (phi + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU) / std::f32::consts::TAU;
        let sector = ((t * self.sectors as f32) as usize).min(self.sectors - 1);
        c[ring * self.sectors + sector] = 1.0;
    }

    /// The LiDAR side, from `(ρ, φ, training class)` per point.
    pub fn lidar(&self, points: impl IntoIterator<Item = (f32, f32, u8)>) -> Vec<f32> {
        let mut c = vec![0.0; self.cells()];
        for (rho, phi, class) in points {
            if class == BUILDING_CLASS {
                self.mark(&mut c, rho, phi);
            }
        }
        c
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
                self.mark(&mut c, x.hypot(y), y.atan2(x));
            }
        }
        c
    }

    /// The ring key of a context: the occupied share of each ring (rotation invariant).
    pub fn ring_key(&self, c: &[f32]) -> Vec<f32> {
        c.chunks(self.sectors).map(|r| r.iter().sum::<f32>() / self.sectors as f32).collect()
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

    #[test]
    fn a_turned_scan_matches_itself_at_the_turn() {
        let sc = ScanContext::default();
        // walls at ranges that grow with the angle
        let points: Vec<(f32, f32, u8)> =
            (0..2000).map(|k| (5.0 + 0.02 * k as f32, -3.1 + k as f32 * 0.003, BUILDING_CLASS)).collect();
        let a = sc.lidar(points.iter().copied());
        assert_eq!(sc.shift_distance(&a, &a), Some((0.0, 0)));
        // turned by 7 sectors (42 degrees)
        let step = std::f32::consts::TAU / 60.0;
        let turned = sc.lidar(points.iter().map(|&(r, phi, c)| (r, phi + 7.0 * step, c)));
        let (d, k) = sc.shift_distance(&turned, &a).unwrap();
        assert!(d < 0.1 && k == 53, "{d} at shift {k}");
        let keys = sc.ring_key(&a).into_iter().zip(sc.ring_key(&turned));
        assert!(keys.into_iter().all(|(x, y)| (x - y).abs() <= 1.0 / 60.0 + 1e-6), "ring keys differ");
        let other = sc.lidar(points.iter().map(|&(r, phi, c)| (45.0 - 0.5 * r, phi, c)));
        assert!(sc.shift_distance(&other, &a).unwrap().0 > d);
        assert_eq!(sc.shift_distance(&sc.lidar([]), &a), None);
    }

    #[test]
    fn tiles_with_buildings_are_their_own_best_match_through_the_ring_key() {
        let sc = ScanContext::default();
        let tiles = crate::eval::baseline::building::tests::karlsruhe_tiles();
        let contexts: Vec<Vec<f32>> = tiles.iter().map(|t| sc.osm(&t.0)).collect();
        let cfg = super::super::BaselineConfig { candidates: Some(10), ..Default::default() };
        let db = crate::eval::Descriptors { dim: sc.cells(), values: contexts.concat() };
        let hidden = crate::util::progress::Progress::hidden();
        let all = super::super::rank(super::super::Baseline::ScanContext, &cfg, &db, &db, 10, &hidden);
        for (i, ranked) in all.iter().enumerate() {
            // a sparse context can match another perfectly over the column pairs both occupy
            // (the original's distance ignores columns empty on either side), so the tile is
            // among the best, at distance 0 (to rounding), rather than alone
            assert!(ranked[0].1 > -1e-6, "tile {i}: {:?}", ranked[0]);
            assert!(ranked.iter().take_while(|r| r.1 > -1e-6).any(|r| r.0 == i), "tile {i}: {:?}", &ranked[..3]);
        }
    }
}
