//! Descriptors and retrieval (spec §10): batched descriptors of scans and tiles, and the top-k
//! database rows of every query by cosine similarity (matrix products). Ties in similarity go to
//! the lower database index.

use crate::net::batch::{scan_inputs, PolarResampler};
use crate::net::model::Opal;
use crate::shards::{ScanRecord, TileRecord};
use burn::prelude::*;

/// Scans and tiles per descriptor batch.
pub const SCANS_PER_BATCH: usize = 4;
pub const TILES_PER_BATCH: usize = 16;
/// Queries per similarity matrix product.
const QUERIES_PER_PRODUCT: usize = 256;

/// Descriptors, row-major `[n, dim]`.
#[derive(Debug, Clone, PartialEq, Default)]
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

    /// No descriptors yet (their size is set by the first ones added).
    pub fn new() -> Descriptors {
        Descriptors { dim: 0, values: Vec::new() }
    }

    /// Add the rows of `other` after these.
    pub fn append(&mut self, other: Descriptors) {
        if !other.is_empty() {
            assert!(self.is_empty() || self.dim == other.dim, "descriptors of {} and {} values", self.dim, other.dim);
            self.dim = other.dim;
            self.values.extend(other.values);
        }
    }

    fn push(&mut self, t: Tensor<2>) {
        self.dim = t.dims()[1];
        self.values.extend(t.into_data().try_into_vec::<f32>().expect("float32 descriptors"));
    }
}

/// Descriptors of scans, `SCANS_PER_BATCH` at a time (`seed` draws the per-voxel cap). `model`
/// should be a validation snapshot (`model.valid()`).
pub fn scan_descriptors(model: &Opal, scans: &[ScanRecord], seed: u64, device: &Device) -> Descriptors {
    let mut d = Descriptors::new();
    for (b, chunk) in scans.chunks(SCANS_PER_BATCH).enumerate() {
        d.push(model.lidar_descriptors(&scan_inputs(chunk), seed ^ b as u64, device));
    }
    d
}

/// Descriptors of tiles (rasters and first invisible rings), `TILES_PER_BATCH` at a time.
pub fn tile_descriptors(model: &Opal, sampler: &PolarResampler, tiles: &[(&[u8], [u16; 360])]) -> Descriptors {
    let mut d = Descriptors::new();
    for chunk in tiles.chunks(TILES_PER_BATCH) {
        let rasters: Vec<&[u8]> = chunk.iter().map(|t| t.0).collect();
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
