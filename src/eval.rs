//! Descriptors and retrieval (spec §10): batched descriptors of scans and tiles, cosine
//! similarity by matrix products, the top-k results of every query, Recall@1/5/10 m of the
//! top-1, top-5 and top-1 % results with their upper bounds, the recall@N curve, and the
//! per-query table.
//!
//! Ties in similarity go to the lower database index. Distances are 2-D, in metres, in one local
//! East-North frame for queries and tiles (float64), inclusive of the threshold.

use crate::data::scan_inputs;
use crate::model::{Opal, PolarResampler};
use crate::shards::{ScanRecord, TileRecord};
use burn::prelude::*;

/// Recall thresholds in metres.
pub const THRESHOLDS_M: [f64; 3] = [1.0, 5.0, 10.0];
/// The recall@N curve runs over N = 1..=CURVE_N.
pub const CURVE_N: usize = 25;
/// Scans and tiles per descriptor batch.
pub const SCANS_PER_BATCH: usize = 4;
pub const TILES_PER_BATCH: usize = 16;
/// Queries per similarity matrix product.
const QUERIES_PER_PRODUCT: usize = 256;

/// Descriptors, row-major `[n, dim]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Descriptors {
    pub dim: usize,
    pub values: Vec<f32>,
}

impl Descriptors {
    pub fn len(&self) -> usize {
        self.values.len().checked_div(self.dim).unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    pub fn row(&self, i: usize) -> &[f32] {
        &self.values[i * self.dim..(i + 1) * self.dim]
    }

    fn push(&mut self, t: Tensor<2>) {
        self.dim = t.dims()[1];
        self.values.extend(t.into_data().try_into_vec::<f32>().expect("float32 descriptors"));
    }
}

/// Descriptors of scans, `SCANS_PER_BATCH` at a time (`seed` draws the per-voxel cap). `model`
/// should be a validation snapshot (`model.valid()`).
pub fn scan_descriptors(model: &Opal, scans: &[ScanRecord], seed: u64, device: &Device) -> Descriptors {
    let mut d = Descriptors { dim: 0, values: Vec::new() };
    for (b, chunk) in scans.chunks(SCANS_PER_BATCH).enumerate() {
        d.push(model.lidar_descriptors(&scan_inputs(chunk), seed ^ b as u64, device));
    }
    d
}

/// Descriptors of tiles (rasters and first invisible rings), `TILES_PER_BATCH` at a time.
pub fn tile_descriptors(model: &Opal, sampler: &PolarResampler, tiles: &[(&[u8], [u16; 360])]) -> Descriptors {
    let mut d = Descriptors { dim: 0, values: Vec::new() };
    for chunk in tiles.chunks(TILES_PER_BATCH) {
        let rasters: Vec<Vec<u8>> = chunk.iter().map(|t| t.0.to_vec()).collect();
        let rings: Vec<[u16; 360]> = chunk.iter().map(|t| t.1).collect();
        d.push(model.map_descriptors(sampler, &rasters, &rings));
    }
    d
}

/// Descriptors of tile records.
pub fn tile_record_descriptors(model: &Opal, sampler: &PolarResampler, tiles: &[TileRecord]) -> Descriptors {
    let t: Vec<(&[u8], [u16; 360])> = tiles.iter().map(|t| (&t.raster[..], t.vis_first_ring)).collect();
    tile_descriptors(model, sampler, &t)
}

/// The `k` most similar database rows of every query (cosine of L2-normalised descriptors),
/// best first, with their similarities.
pub fn top_k(queries: &Descriptors, db: &Descriptors, k: usize, device: &Device) -> Vec<Vec<(usize, f32)>> {
    let (n, dim) = (db.len(), db.dim);
    let k = k.min(n);
    let dbt = Tensor::<2>::from_data(TensorData::new(db.values.clone(), [n, dim]), device).transpose();
    let mut out = Vec::with_capacity(queries.len());
    for start in (0..queries.len()).step_by(QUERIES_PER_PRODUCT) {
        let m = (queries.len() - start).min(QUERIES_PER_PRODUCT);
        let q = Tensor::<2>::from_data(
            TensorData::new(queries.values[start * dim..(start + m) * dim].to_vec(), [m, dim]),
            device,
        );
        let sim: Vec<f32> = q.matmul(dbt.clone()).into_data().try_into_vec::<f32>().expect("similarities");
        for row in sim.chunks_exact(n) {
            let mut idx: Vec<usize> = (0..n).collect();
            let better = |a: &usize, b: &usize| row[*b].total_cmp(&row[*a]).then(a.cmp(b));
            if k < n {
                idx.select_nth_unstable_by(k, better);
                idx.truncate(k);
            }
            idx.sort_by(better);
            out.push(idx.into_iter().map(|i| (i, row[i])).collect());
        }
    }
    out
}

/// `k` of the top-1 % results: `max(1, ⌊0.01 N⌋)`.
pub fn top_one_percent(n_db: usize) -> usize {
    (n_db / 100).max(1)
}

/// Recall tables of a retrieval.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Recalls {
    pub queries: usize,
    pub database: usize,
    /// k of each row: 1, 5 and the top-1 % k.
    pub k: [usize; 3],
    /// `recall[row][threshold]`: rows top-1, top-5, top-1 %; thresholds 1, 5, 10 m.
    pub recall: [[f64; 3]; 3],
    /// Share of queries with any database entry within each threshold (the ceiling of every
    /// recall).
    pub upper_bound: [f64; 3],
    /// `curve[n - 1][threshold]`: recall of the top-n results, n = 1..=25.
    pub curve: Vec<[f64; 3]>,
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Recalls of `top` (from [`top_k`], at least `max(25, top-1 % k)` long or the whole database)
/// for queries at `query_xy` and a database at `db_xy`.
pub fn recalls(top: &[Vec<(usize, f32)>], query_xy: &[[f64; 2]], db_xy: &[[f64; 2]]) -> Recalls {
    let q = query_xy.len().max(1) as f64;
    let k = [1, 5, top_one_percent(db_xy.len())];
    // the rank of the first hit per query and threshold
    let first_hit: Vec<[usize; 3]> = top
        .iter()
        .zip(query_xy)
        .map(|(t, &xy)| {
            std::array::from_fn(|x| {
                t.iter().position(|&(j, _)| dist(db_xy[j], xy) <= THRESHOLDS_M[x]).map_or(usize::MAX, |r| r + 1)
            })
        })
        .collect();
    let share = |n: usize, x: usize| first_hit.iter().filter(|h| h[x] <= n).count() as f64 / q;
    let upper_bound = std::array::from_fn(|x| {
        query_xy.iter().filter(|&&xy| db_xy.iter().any(|&d| dist(d, xy) <= THRESHOLDS_M[x])).count() as f64 / q
    });
    Recalls {
        queries: query_xy.len(),
        database: db_xy.len(),
        k,
        recall: std::array::from_fn(|r| std::array::from_fn(|x| share(k[r], x))),
        upper_bound,
        curve: (1..=CURVE_N).map(|n| std::array::from_fn(|x| share(n, x))).collect(),
    }
}

impl Recalls {
    /// The 3 x 3 table (and the upper bounds) as text.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{} queries, {} database tiles (top-1 % = top-{})\n{:<10}{:>9}{:>9}{:>9}\n",
            self.queries, self.database, self.k[2], "recall", "@1 m", "@5 m", "@10 m"
        );
        for (name, row) in ["top-1", "top-5", "top-1 %"].iter().zip(&self.recall) {
            s += &format!("{name:<10}{:>9.4}{:>9.4}{:>9.4}\n", row[0], row[1], row[2]);
        }
        let u = self.upper_bound;
        s += &format!("{:<10}{:>9.4}{:>9.4}{:>9.4}\n", "ceiling", u[0], u[1], u[2]);
        s
    }
}
