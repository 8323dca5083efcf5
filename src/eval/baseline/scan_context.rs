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

/// A ring x sector matrix, row-major (ring r, sector s at `r * sectors + s`), 0 or 1.
#[derive(Debug, Clone, PartialEq)]
pub struct Context {
    pub rings: usize,
    pub sectors: usize,
    pub cells: Vec<f32>,
}

impl ScanContext {
    fn empty(&self) -> Context {
        Context { rings: self.rings, sectors: self.sectors, cells: vec![0.0; self.rings * self.sectors] }
    }

    fn mark(&self, c: &mut Context, rho: f32, phi: f32) {
        if rho.is_nan() || rho >= self.max_range || !phi.is_finite() {
            return;
        }
        let ring = ((rho / self.max_range * self.rings as f32) as usize).min(self.rings - 1);
        let t = (phi + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU) / std::f32::consts::TAU;
        let sector = ((t * self.sectors as f32) as usize).min(self.sectors - 1);
        c.cells[ring * self.sectors + sector] = 1.0;
    }

    /// The LiDAR side, from `(ρ, φ, training class)` per point.
    pub fn lidar(&self, points: impl IntoIterator<Item = (f32, f32, u8)>) -> Context {
        let mut c = self.empty();
        for (rho, phi, class) in points {
            if class == BUILDING_CLASS {
                self.mark(&mut c, rho, phi);
            }
        }
        c
    }

    /// The OSM side: the building-outline pixels of a `[3, 200, 200]` tile raster as points,
    /// seen from the centre of pixel (100, 100) (the polar sampler's centre), north up.
    pub fn osm(&self, raster: &[u8]) -> Context {
        let mut c = self.empty();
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
}

impl Context {
    /// The ring key: the occupied share of each ring (rotation invariant).
    pub fn ring_key(&self) -> Vec<f32> {
        self.cells.chunks(self.sectors).map(|r| r.iter().sum::<f32>() / self.sectors as f32).collect()
    }

    fn column(&self, s: usize) -> impl Iterator<Item = f32> + '_ {
        (0..self.rings).map(move |r| self.cells[r * self.sectors + s])
    }
}

/// The column-shift distance of Scan Context and its shift: over circular shifts k of `b`'s
/// sectors, 1 minus the mean cosine similarity of the column pairs where both columns hold
/// something; the smallest over k. `None` when no shift pairs two non-empty columns.
pub fn shift_distance(a: &Context, b: &Context) -> Option<(f32, usize)> {
    assert!(a.rings == b.rings && a.sectors == b.sectors, "scan contexts of different sizes");
    let n = a.sectors;
    let norms = |c: &Context| -> Vec<f32> { (0..n).map(|s| c.column(s).map(|v| v * v).sum::<f32>().sqrt()).collect() };
    let (na, nb) = (norms(a), norms(b));
    let mut best: Option<(f32, usize)> = None;
    for k in 0..n {
        let (mut sum, mut count) = (0.0f32, 0usize);
        for (s, &ns) in na.iter().enumerate() {
            let t = (s + k) % n;
            if ns > 0.0 && nb[t] > 0.0 {
                let dot: f32 = a.column(s).zip(b.column(t)).map(|(x, y)| x * y).sum();
                sum += dot / (ns * nb[t]);
                count += 1;
            }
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
        assert_eq!(shift_distance(&a, &a), Some((0.0, 0)));
        // turned by 7 sectors (42 degrees)
        let step = std::f32::consts::TAU / 60.0;
        let turned = sc.lidar(points.iter().map(|&(r, phi, c)| (r, phi + 7.0 * step, c)));
        let (d, k) = shift_distance(&turned, &a).unwrap();
        assert!(d < 0.1 && k == 53, "{d} at shift {k}");
        let keys = a.ring_key().into_iter().zip(turned.ring_key());
        assert!(keys.into_iter().all(|(x, y)| (x - y).abs() <= 1.0 / 60.0 + 1e-6), "ring keys differ");
        let other = sc.lidar(points.iter().map(|&(r, phi, c)| (45.0 - 0.5 * r, phi, c)));
        assert!(shift_distance(&other, &a).unwrap().0 > d);
        assert_eq!(shift_distance(&sc.lidar([]), &a), None);
    }

    #[test]
    fn tiles_with_buildings_are_their_own_best_match_through_the_ring_key() {
        let sc = ScanContext::default();
        let tiles = crate::eval::baseline::building::tests::karlsruhe_tiles();
        let contexts: Vec<Context> = tiles.iter().map(|t| sc.osm(&t.0)).collect();
        let keys: Vec<Vec<f32>> = contexts.iter().map(Context::ring_key).collect();
        for (i, q) in contexts.iter().enumerate() {
            let ranked = crate::eval::baseline::rank_two_stage(&keys[i], &keys, 10, |j| {
                shift_distance(q, &contexts[j]).map(|v| v.0)
            });
            // a sparse context can match another perfectly over the column pairs both occupy
            // (the original's distance ignores columns empty on either side), so the tile is
            // among the best, at distance 0 (to rounding), rather than alone
            assert!(ranked[0].1 < 1e-6, "tile {i}: {:?}", ranked[0]);
            assert!(ranked.iter().take_while(|r| r.1 < 1e-6).any(|r| r.0 == i), "tile {i}: {:?}", &ranked[..3]);
        }
    }
}
