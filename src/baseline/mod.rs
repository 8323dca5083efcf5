//! The paper's hand-crafted baselines on the same shards and database as OPAL: the Building
//! descriptor of Cho et al. ([`building`]) ranked as its authors rank it (Building¹: the key
//! alone; Building²: the key's candidates re-ranked by the shift distance), this project's
//! exhaustive RMS variant ([`rms`]), and Scan Context in its cross-modal form
//! ([`scan_context`]), published and binary. Descriptors come from what the shards store: the
//! scans' points with their labels; the tiles' building rays (ray-cast from the footprints
//! when the database was built), rasters and first invisible rings. How a drive's building
//! points agree with its map bin by bin ([`agreement`]) measures simulated worlds against real
//! ones. The network's candidates re-ranked by Building²'s shift search: [`rerank`].

pub mod agreement;
pub mod building;
pub mod rerank;
pub mod rms;
pub mod scan_context;

use crate::net::retrieval::Descriptors;
use crate::shards::{ScanRecord, TileRecord};
use crate::util::progress::Progress;
use building::EMPTY;
use rayon::prelude::*;
use rms::Correlator;
use scan_context::ScanContext;

/// A hand-crafted method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Baseline {
    /// Building¹ (Cho et al.): every tile ranked by the L1 distance of the keys.
    Building1,
    /// Building² (Cho et al.): the key's nearest candidates re-ranked by the L1 shift distance.
    Building2,
    /// This project's variant: every tile ranked by the RMS shift distance.
    BuildingRms,
    /// Scan Context as published: the ring key's nearest candidates re-ranked by the
    /// column-shift distance, cells holding heights.
    ScanContext,
    /// Scan Context over a tile's 50 m with binary cells, every reported rank re-ranked.
    ScanContextBinary,
}

impl Baseline {
    pub const ALL: [Baseline; 5] = [
        Baseline::Building1,
        Baseline::Building2,
        Baseline::BuildingRms,
        Baseline::ScanContext,
        Baseline::ScanContextBinary,
    ];

    /// The method's name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Baseline::Building1 => "building1",
            Baseline::Building2 => "building2",
            Baseline::BuildingRms => "building-rms",
            Baseline::ScanContext => "scan-context",
            Baseline::ScanContextBinary => "scan-context-binary",
        }
    }

    fn is_building(self) -> bool {
        matches!(self, Baseline::Building1 | Baseline::Building2 | Baseline::BuildingRms)
    }
}

/// Where the Building descriptor's map side comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BuildingMap {
    /// The tile's building rays, cast from the footprint polygons at its exact position (the
    /// authors' form).
    #[default]
    Vector,
    /// The tile's raster: OPAL's building visibility rays from the crop centre.
    Raster,
}

/// Building²'s candidates, the authors' number.
pub const BUILDING2_CANDIDATES: usize = 200;
/// Scan Context's candidates, the authors' code's `NUM_CANDIDATES_FROM_TREE`.
pub const SCAN_CONTEXT_CANDIDATES: usize = 10;

/// The baselines' parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaselineConfig {
    /// Building: slices of the key (5 m each).
    pub key_slices: usize,
    pub building_map: BuildingMap,
    /// Candidates the first stage passes to the second (Building², Scan Context); `None`: each
    /// method's own ([`BUILDING2_CANDIDATES`], [`SCAN_CONTEXT_CANDIDATES`]; the binary Scan
    /// Context as many as the metrics read, `max(25, top-1 % k)`).
    pub candidates: Option<usize>,
    /// Scan Context's rings and sectors, both forms.
    pub sc_rings: usize,
    pub sc_sectors: usize,
    /// Scan Context's radius, m; `None`: each form's (80 m published, 50 m binary).
    pub sc_range: Option<f32>,
}

impl Default for BaselineConfig {
    fn default() -> BaselineConfig {
        let p = ScanContext::PUBLISHED;
        BaselineConfig {
            key_slices: 10,
            building_map: BuildingMap::Vector,
            candidates: None,
            sc_rings: p.rings,
            sc_sectors: p.sectors,
            sc_range: None,
        }
    }
}

impl BaselineConfig {
    /// The Scan Context of `method` (published or binary) with these parameters.
    pub fn scan_context(&self, method: Baseline) -> ScanContext {
        let base = if method == Baseline::ScanContextBinary { ScanContext::BINARY } else { ScanContext::PUBLISHED };
        ScanContext {
            rings: self.sc_rings,
            sectors: self.sc_sectors,
            max_range: self.sc_range.unwrap_or(base.max_range),
            ..base
        }
    }

    /// The candidates of a two-stage method when the metrics read `k` ranks.
    pub fn candidates(&self, method: Baseline, k: usize) -> usize {
        self.candidates.unwrap_or(match method {
            Baseline::Building2 => BUILDING2_CANDIDATES,
            Baseline::ScanContext => SCAN_CONTEXT_CANDIDATES,
            _ => k,
        })
    }

    /// The descriptor of a scan from its points (sensor frame) and labels.
    pub fn scan(&self, method: Baseline, scan: &ScanRecord) -> Vec<f32> {
        let points = scan.features.iter().zip(&scan.labels);
        if method.is_building() {
            building::lidar(points.map(|(f, &l)| (f[6], f[7], l)))
        } else {
            self.scan_context(method).lidar(points.map(|(f, &l)| (f[6], f[7], f[5], l)))
        }
    }

    /// The descriptor of a tile (north up, from its position).
    pub fn tile(&self, method: Baseline, tile: &TileRecord) -> Vec<f32> {
        match (method.is_building(), self.building_map) {
            (true, BuildingMap::Vector) => tile.building_rays.to_vec(),
            (true, BuildingMap::Raster) => building::raster(&tile.vis_first_ring),
            (false, _) => self.scan_context(method).osm(&tile.raster),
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
        let map = match self.building_map {
            BuildingMap::Vector => "vector",
            BuildingMap::Raster => "raster",
        };
        let building = serde_json::json!({
            "bins": crate::consts::BUILDING_RAYS, "max_range_m": crate::consts::BUILDING_RANGE_M, "map": map,
        });
        let mut p = match method {
            Baseline::Building1 => {
                serde_json::json!({"key_slices": self.key_slices, "key_slice_m": building::KEY_SLICE_M})
            }
            Baseline::Building2 => serde_json::json!({
                "key_slices": self.key_slices, "key_slice_m": building::KEY_SLICE_M, "candidates": self.candidates(method, 0),
            }),
            Baseline::BuildingRms => serde_json::json!({"min_overlap": rms::MIN_OVERLAP}),
            Baseline::ScanContext | Baseline::ScanContextBinary => {
                let sc = self.scan_context(method);
                return serde_json::json!({
                    "rings": sc.rings, "sectors": sc.sectors, "max_range_m": sc.max_range, "heights": sc.heights,
                    "candidates": self.candidates.or((method == Baseline::ScanContext).then_some(SCAN_CONTEXT_CANDIDATES)),
                });
            }
        };
        p.as_object_mut().unwrap().extend(building.as_object().unwrap().clone());
        p
    }
}

/// One query's ranking: (database row, similarity), best first.
pub type Ranked = Vec<(usize, f32)>;

fn rows(v: Vec<Vec<f32>>) -> Descriptors {
    Descriptors { dim: v.first().map_or(0, Vec::len), values: v.concat() }
}

fn is_empty(d: &[f32]) -> bool {
    d.iter().all(|&v| v == EMPTY)
}

/// The `k` best database rows of every query, best first, as (row, similarity) with
/// similarity = −distance (Building¹: the keys' L1; Building²: the L1 shift distance, m;
/// building-rms: the RMS shift distance, m; Scan Context: 1 − mean cosine). A two-stage method
/// ranks its candidates by the second stage, then, when `k` asks for more, the rest in the
/// first stage's order with similarity −∞. Tiles that cannot match (no building on either side,
/// or for building-rms no shift that pairs enough bins) are not ranked, so a query without
/// buildings gets an empty list: a miss at every k. Ties go to the lower row, as in the
/// authors' code.
pub fn rank(
    method: Baseline,
    cfg: &BaselineConfig,
    queries: &Descriptors,
    db: &Descriptors,
    k: usize,
    progress: &Progress,
) -> Vec<Ranked> {
    let n = db.len();
    let usable: Vec<usize> = (0..n).filter(|&i| !is_empty(db.row(i))).collect();
    let candidates = cfg.candidates(method, k);
    let each = |f: &(dyn Fn(&[f32]) -> Ranked + Sync)| -> Vec<Ranked> {
        (0..queries.len())
            .into_par_iter()
            .map(|i| {
                let q = queries.row(i);
                let r = if is_empty(q) { Vec::new() } else { f(q) };
                progress.inc(1);
                r
            })
            .collect()
    };
    match method {
        Baseline::Building1 | Baseline::Building2 => {
            let keys: Vec<Vec<f32>> = (0..n).map(|i| building::key(db.row(i), cfg.key_slices)).collect();
            each(&|q| {
                let key = building::key(q, cfg.key_slices);
                let first = usable.iter().map(|&i| (i, Some(building::key_distance(&key, &keys[i]))));
                if method == Baseline::Building1 {
                    return best(first, k);
                }
                let query = building::Query::new(q);
                two_stage(best(first, candidates.max(k)), candidates, k, |i| Some(query.shift_distance(db.row(i)).0))
            })
        }
        Baseline::BuildingRms => {
            let c = Correlator::new(db.dim);
            let tiles = c.tiles(&db.values);
            each(&|q| {
                let qs = c.query(q);
                let mut scratch = Vec::new();
                best(usable.iter().map(|&i| (i, c.distance(&qs, &tiles, i, &mut scratch).map(|v| v.0))), k)
            })
        }
        Baseline::ScanContext | Baseline::ScanContextBinary => {
            let sc = cfg.scan_context(method);
            let keys: Vec<Vec<f32>> = (0..n).map(|i| sc.ring_key(db.row(i))).collect();
            each(&|q| {
                let first = nearest(&sc.ring_key(q), &keys, &usable, candidates.max(k));
                two_stage(first, candidates, k, |i| sc.shift_distance(q, db.row(i)).map(|v| v.0))
            })
        }
    }
}

/// The second stage of a two-stage ranking: the first `candidates` of the first stage's
/// ranking re-ranked by `distance` (those it cannot match left out), then the rest of the
/// first stage's ranking with similarity −∞, `k` in all.
fn two_stage(first: Ranked, candidates: usize, k: usize, distance: impl Fn(usize) -> Option<f32>) -> Ranked {
    let head = first.len().min(candidates);
    let mut r = best(first[..head].iter().map(|&(i, _)| (i, distance(i))), k);
    r.extend(first[head..].iter().take(k.saturating_sub(r.len())).map(|&(i, _)| (i, f32::NEG_INFINITY)));
    r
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

/// The `n` rows among `rows` whose keys are nearest `key` (squared Euclidean distance, exact,
/// as the authors' k-d tree; ties: the lower row), with −distance².
fn nearest(key: &[f32], keys: &[Vec<f32>], rows: &[usize], n: usize) -> Ranked {
    let d2 = |k: &[f32]| k.iter().zip(key).map(|(a, b)| (a - b) * (a - b)).sum::<f32>();
    best(rows.iter().map(|&i| (i, Some(d2(&keys[i])))), n)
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
        let rows = |r: Ranked| r.into_iter().map(|r| r.0).collect::<Vec<_>>();
        assert_eq!(rows(nearest(&[0.0], &keys, &[0, 1, 2, 3, 4], 3)), vec![0, 2, 3]);
        // a row left out of `rows` (an empty descriptor) is never a candidate
        assert_eq!(rows(nearest(&[0.0], &keys, &[1, 2, 3, 4], 3)), vec![2, 3, 1]);
    }

    fn descriptors(rows: &[Vec<f32>]) -> Descriptors {
        Descriptors { dim: rows[0].len(), values: rows.concat() }
    }

    #[test]
    fn building1_ranks_by_the_key_and_building2_re_ranks_the_keys_candidates_by_the_shift() {
        // the query: 30 bins at 10 m, 20 at 30 m
        let mut q = vec![EMPTY; 360];
        q[..30].fill(10.0);
        q[180..200].fill(30.0);
        // row 0: the same key, the bins scattered (no shift lines them up)
        let mut scattered = vec![EMPTY; 360];
        for i in 0..30 {
            scattered[i * 7] = 10.0;
        }
        for i in 0..20 {
            scattered[i * 7 + 3] = 30.0;
        }
        // row 1: the query turned by 40 bins (the same key, shift distance 0)
        let mut turned = q.clone();
        turned.rotate_right(40);
        // row 2: turned by 10 bins with three more bins at 45 m (key distance 3)
        let mut more = q.clone();
        more[300..303].fill(45.0);
        more.rotate_right(10);
        let db = descriptors(&[scattered, turned, more]);
        let query = descriptors(&[q]);
        let cfg = BaselineConfig::default();
        let hidden = Progress::hidden();
        // the key alone: rows 0 and 1 tie at 0, the lower row first
        let b1 = rank(Baseline::Building1, &cfg, &query, &db, 3, &hidden);
        assert_eq!(b1, vec![vec![(0, -0.0), (1, -0.0), (2, -3.0)]]);
        // two stages: the turned copy first, at distance 0, then the 135 m of row 2's extra bins
        let b2 = rank(Baseline::Building2, &cfg, &query, &db, 3, &hidden);
        assert_eq!(&b2[0][..2], &[(1, -0.0), (2, -135.0)]);
        assert_eq!(b2[0][2].0, 0);
        // the key comes first: with one candidate only the key's best is re-ranked, the rest
        // follow in the key's order
        let one = BaselineConfig { candidates: Some(1), ..cfg };
        let b2 = rank(Baseline::Building2, &one, &query, &db, 3, &hidden);
        assert_eq!(b2[0].iter().map(|r| r.0).collect::<Vec<_>>(), vec![0, 1, 2]);
        assert!(b2[0][1].1 == f32::NEG_INFINITY && b2[0][0].1 < -100.0, "{:?}", b2[0]);
    }

    #[test]
    fn a_query_or_a_database_without_buildings_ranks_nothing() {
        let cfg = BaselineConfig::default();
        let empty = Descriptors { dim: 360, values: vec![EMPTY; 2 * 360] };
        let mut some = vec![EMPTY; 360];
        some[..90].fill(12.0);
        let one = Descriptors { dim: 360, values: some };
        let hidden = Progress::hidden();
        for method in [Baseline::Building1, Baseline::Building2, Baseline::BuildingRms] {
            assert_eq!(rank(method, &cfg, &empty, &one, 5, &hidden), vec![Vec::new(), Vec::new()], "{method:?}");
            assert_eq!(rank(method, &cfg, &one, &empty, 5, &hidden), vec![Vec::new()], "{method:?}");
            assert_eq!(rank(method, &cfg, &one, &one, 5, &hidden), vec![vec![(0, -0.0)]], "{method:?}");
        }
        for method in [Baseline::ScanContext, Baseline::ScanContextBinary] {
            let cells = cfg.scan_context(method).cells();
            let zeros = Descriptors { dim: cells, values: vec![0.0; cells] };
            assert_eq!(rank(method, &cfg, &zeros, &zeros, 5, &hidden), vec![Vec::new()]);
        }
    }

    #[test]
    fn a_scan_without_building_points_has_every_bin_empty() {
        // points of other classes only (road 9, vegetation 15): every descriptor is empty
        let points: Vec<(f32, f32, u8)> = (0..500).map(|k| (k as f32 * 0.1 - 25.0, 7.0, [9, 15][k % 2])).collect();
        assert!(is_empty(&building::lidar(points.iter().copied())));
        for sc in [ScanContext::PUBLISHED, ScanContext::BINARY] {
            assert!(is_empty(&sc.lidar(points.iter().map(|&(x, y, c)| (x, y, 0.0, c)))));
        }
    }
}
