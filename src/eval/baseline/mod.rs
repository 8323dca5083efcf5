//! The paper's hand-crafted baselines on the same shards and database as OPAL: the Building
//! descriptor and its rotation-invariant match ([`building`], computed in bulk by circular
//! correlation in [`correlate`]), Scan Context in its cross-modal form ([`scan_context`]), and
//! the two ways they rank a database: every tile by the shift distance (Building¹), or the
//! candidates nearest by a rotation-invariant key, re-ranked (Building², Scan Context).
//! Descriptors come from what the shards store: the scans' points with their labels, the
//! tiles' rasters and first invisible rings.

pub mod building;
pub mod correlate;
pub mod scan_context;

use super::retrieval::Descriptors;
use crate::shards::{ScanRecord, TileRecord};
use crate::util::progress::Progress;
use building::{Building, Key, EMPTY};
use correlate::Correlator;
use rayon::prelude::*;
use scan_context::ScanContext;

/// A hand-crafted method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Baseline {
    /// Building descriptors, every tile ranked by the shift distance (brute force).
    Building1,
    /// Building descriptors, the key's nearest candidates re-ranked by the shift distance.
    Building2,
    /// Scan Context: the ring key's nearest candidates re-ranked by the column-shift distance.
    ScanContext,
}

impl Baseline {
    pub const ALL: [Baseline; 3] = [Baseline::Building1, Baseline::Building2, Baseline::ScanContext];

    /// The method's name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Baseline::Building1 => "building1",
            Baseline::Building2 => "building2",
            Baseline::ScanContext => "scan-context",
        }
    }

    fn is_empty(self, d: &[f32]) -> bool {
        match self {
            Baseline::Building1 | Baseline::Building2 => d.iter().all(|&v| v == EMPTY),
            Baseline::ScanContext => d.iter().all(|&v| v == 0.0),
        }
    }
}

/// The baselines' parameters.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaselineConfig {
    pub building: Building,
    /// Building²'s first-stage key.
    pub key: Key,
    /// Candidates the key retrieves for re-ranking (Building², Scan Context); `None`: as many
    /// as the metrics read (`max(25, top-1 % k)`), so every reported rank is re-ranked.
    pub candidates: Option<usize>,
    pub scan_context: ScanContext,
}

impl BaselineConfig {
    /// The descriptor of a scan: its points' horizontal range ρ and azimuth φ (features 3 and
    /// 4, sensor frame) with their labels.
    pub fn scan(&self, method: Baseline, scan: &ScanRecord) -> Vec<f32> {
        let points = scan.features.iter().zip(&scan.labels).map(|(f, &l)| (f[3], f[4], l));
        match method {
            Baseline::Building1 | Baseline::Building2 => self.building.lidar(points),
            Baseline::ScanContext => self.scan_context.lidar(points),
        }
    }

    /// The descriptor of a tile (north up, from its centre).
    pub fn tile(&self, method: Baseline, tile: &TileRecord) -> Vec<f32> {
        match method {
            Baseline::Building1 | Baseline::Building2 => self.building.osm(&tile.vis_first_ring),
            Baseline::ScanContext => self.scan_context.osm(&tile.raster),
        }
    }

    /// Descriptors of scans, on all cores.
    pub fn scans(&self, method: Baseline, scans: &[ScanRecord]) -> Descriptors {
        rows(scans.par_iter().map(|s| self.scan(method, s)).collect())
    }

    /// Descriptors of tiles, on all cores.
    pub fn tiles(&self, method: Baseline, tiles: &[TileRecord]) -> Descriptors {
        rows(tiles.par_iter().map(|t| self.tile(method, t)).collect())
    }

    /// The parameters `method` uses, for reports.
    pub fn parameters(&self, method: Baseline) -> serde_json::Value {
        let b = &self.building;
        let sc = &self.scan_context;
        let key = match self.key {
            Key::Histogram { slices } => format!("histogram of {slices} slices"),
            Key::Sorted => "sorted".into(),
        };
        match method {
            Baseline::Building1 => serde_json::json!({"bins": b.bins, "max_range_m": b.max_range}),
            Baseline::Building2 => serde_json::json!({
                "bins": b.bins, "max_range_m": b.max_range, "key": key, "candidates": self.candidates,
            }),
            Baseline::ScanContext => serde_json::json!({
                "rings": sc.rings, "sectors": sc.sectors, "max_range_m": sc.max_range, "candidates": self.candidates,
            }),
        }
    }
}

/// One query's ranking: (database row, similarity), best first.
pub type Ranked = Vec<(usize, f32)>;

fn rows(v: Vec<Vec<f32>>) -> Descriptors {
    Descriptors { dim: v.first().map_or(0, Vec::len), values: v.concat() }
}

/// The `k` best database rows of every query, best first, as (row, similarity) with
/// similarity = −distance (RMS metres for Building, 1 − mean cosine for Scan Context). Tiles
/// that cannot match (an empty descriptor on either side, or no shift that pairs enough bins)
/// are not ranked, so a query without buildings gets an empty list: a miss at every k. Ties go
/// to the lower row.
pub fn rank(
    method: Baseline,
    cfg: &BaselineConfig,
    queries: &Descriptors,
    db: &Descriptors,
    k: usize,
    progress: &Progress,
) -> Vec<Ranked> {
    let n = db.len();
    let usable: Vec<usize> = (0..n).filter(|&i| !method.is_empty(db.row(i))).collect();
    let candidates = cfg.candidates.unwrap_or(k);
    let each = |f: &(dyn Fn(&[f32]) -> Ranked + Sync)| -> Vec<Ranked> {
        (0..queries.len())
            .into_par_iter()
            .map(|i| {
                let q = queries.row(i);
                let r = if method.is_empty(q) { Vec::new() } else { f(q) };
                progress.inc(1);
                r
            })
            .collect()
    };
    match method {
        Baseline::Building1 | Baseline::Building2 => {
            let c = Correlator::new(cfg.building.bins);
            let tiles = c.tiles(&db.values);
            let range = cfg.building.max_range;
            let keys: Vec<Vec<f32>> = match method {
                Baseline::Building2 => (0..n).map(|i| cfg.key.of(db.row(i), range)).collect(),
                _ => Vec::new(),
            };
            each(&|q| {
                let qs = c.query(q);
                let mut scratch = Vec::new();
                let mut distance = |i: usize| c.distance(&qs, &tiles, i, &mut scratch).map(|v| v.0);
                match method {
                    Baseline::Building1 => best(usable.iter().map(|&i| (i, distance(i))), k),
                    _ => {
                        let near = nearest(&cfg.key.of(q, range), &keys, &usable, candidates);
                        best(near.into_iter().map(|i| (i, distance(i))), k)
                    }
                }
            })
        }
        Baseline::ScanContext => {
            let sc = &cfg.scan_context;
            let keys: Vec<Vec<f32>> = (0..n).map(|i| sc.ring_key(db.row(i))).collect();
            each(&|q| {
                let near = nearest(&sc.ring_key(q), &keys, &usable, candidates);
                best(near.into_iter().map(|i| (i, sc.shift_distance(q, db.row(i)).map(|v| v.0))), k)
            })
        }
    }
}

/// The `k` smallest distances (`None`: no match, left out), best first, as (row, −distance).
fn best(scored: impl Iterator<Item = (usize, Option<f32>)>, k: usize) -> Ranked {
    let mut r: Vec<(usize, f32)> = scored.filter_map(|(i, d)| d.map(|d| (i, d))).collect();
    let order = |a: &(usize, f32), b: &(usize, f32)| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0));
    if k < r.len() {
        r.select_nth_unstable_by(k, order);
        r.truncate(k);
    }
    r.sort_by(order);
    r.into_iter().map(|(i, d)| (i, -d)).collect()
}

/// The `n` rows among `rows` whose keys are nearest `key` (squared Euclidean distance, exact;
/// ties: the lower row).
fn nearest(key: &[f32], keys: &[Vec<f32>], rows: &[usize], n: usize) -> Vec<usize> {
    let d2 = |k: &[f32]| k.iter().zip(key).map(|(a, b)| (a - b) * (a - b)).sum::<f32>();
    best(rows.iter().map(|&i| (i, Some(d2(&keys[i])))), n).into_iter().map(|r| r.0).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn best_orders_by_distance_and_nearest_takes_the_closest_keys() {
        let dist = [Some(3.0), None, Some(1.0), Some(1.0), Some(0.5)];
        let all = best(dist.iter().copied().enumerate(), 10);
        assert_eq!(all, vec![(4, -0.5), (2, -1.0), (3, -1.0), (0, -3.0)]);
        assert_eq!(best(dist.iter().copied().enumerate(), 2), vec![(4, -0.5), (2, -1.0)]);
        let keys = vec![vec![0.0], vec![5.0], vec![0.1], vec![0.2], vec![9.0]];
        assert_eq!(nearest(&[0.0], &keys, &[0, 1, 2, 3, 4], 3), vec![0, 2, 3]);
        // a row left out of `rows` (an empty descriptor) is never a candidate
        assert_eq!(nearest(&[0.0], &keys, &[1, 2, 3, 4], 3), vec![2, 3, 1]);
    }

    #[test]
    fn a_query_or_a_database_without_buildings_ranks_nothing() {
        let cfg = BaselineConfig::default();
        let bins = cfg.building.bins;
        let empty = Descriptors { dim: bins, values: vec![EMPTY; 2 * bins] };
        let mut some = vec![EMPTY; bins];
        some[..90].fill(12.0);
        let one = Descriptors { dim: bins, values: some };
        for method in [Baseline::Building1, Baseline::Building2] {
            let hidden = Progress::hidden();
            assert_eq!(rank(method, &cfg, &empty, &one, 5, &hidden), vec![Vec::new(), Vec::new()]);
            assert_eq!(rank(method, &cfg, &one, &empty, 5, &hidden), vec![Vec::new()]);
            assert_eq!(rank(method, &cfg, &one, &one, 5, &hidden), vec![vec![(0, -0.0)]]);
        }
        let sc = cfg.scan_context;
        let zeros = Descriptors { dim: sc.cells(), values: vec![0.0; sc.cells()] };
        assert_eq!(rank(Baseline::ScanContext, &cfg, &zeros, &zeros, 5, &Progress::hidden()), vec![Vec::new()]);
    }
}
