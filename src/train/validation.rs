//! What training measures beside the loss: descriptors of a `pairs` set's tiles and scans, the
//! share of scans whose own tile ranks first, and the circle loss over precomputed descriptors.

use super::config::TrainConfig;
use crate::error::Result;
use crate::net::augment::Pair;
use crate::net::batch::PolarResampler;
use crate::net::model::Opal;
use crate::net::retrieval::{self, Descriptors};
use crate::shards::{Set, ShardSet};
use burn::prelude::*;
use rayon::prelude::*;

/// One training pair of a set.
pub(super) fn load_pair(shards: &ShardSet, set: &Set, frame: i32) -> Result<Pair> {
    let scan = shards.scan(&set.seq, frame)?;
    let (raster, first_ring) = shards.train_tile(&set.tiles, &set.seq, frame)?;
    Ok(Pair { scan, raster, first_ring })
}

/// Descriptors of the tiles and scans of `frames` of a `pairs` set (streamed in chunks).
pub fn pair_descriptors(
    model: &Opal,
    shards: &ShardSet,
    set: &Set,
    frames: &[i32],
    device: &Device,
) -> Result<(Descriptors, Descriptors)> {
    let sampler = PolarResampler::new(model.grid(), device);
    let (mut tiles, mut scans) = (Descriptors::new(), Descriptors::new());
    for chunk in frames.chunks(retrieval::TILES_PER_BATCH) {
        let pairs: Vec<Pair> = chunk.par_iter().map(|&f| load_pair(shards, set, f)).collect::<Result<_>>()?;
        let t: Vec<(&[u8], [u16; 360])> = pairs.iter().map(|p| (&p.raster[..], p.first_ring)).collect();
        tiles.append(retrieval::tile_descriptors(model, &sampler, &t));
        let s: Vec<_> = pairs.into_iter().map(|p| p.scan).collect();
        scans.append(retrieval::scan_descriptors(model, &s, 0, device));
    }
    Ok((tiles, scans))
}

/// Top-1 recall @5 m of the scans of the `eval` sets `sets` against their road databases, pooled
/// over their queries.
pub fn road_recall(model: &Opal, shards: &ShardSet, sets: &[String], device: &Device) -> Result<f64> {
    let source = std::path::PathBuf::from("(training)");
    let method = crate::ranking::Method::Opal { model, source: &source, device };
    let (hits, total) = crate::ranking::top1_hits(&method, shards, sets, crate::ranking::THRESHOLDS_M[1])?;
    Ok(hits as f64 / total.max(1) as f64)
}

/// Share of scans whose own tile (same index) is the top-1 tile.
pub fn own_tile_top1(tiles: &Descriptors, scans: &Descriptors, device: &Device) -> f64 {
    let top = retrieval::top_k(scans, tiles, 1, device);
    top.iter().enumerate().filter(|(i, t)| t[0].0 == *i).count() as f64 / top.len().max(1) as f64
}

/// The circle loss over consecutive batches of precomputed descriptors (the last batch may be
/// smaller; batches of one pair have no negatives and are skipped).
pub fn batched_loss(cfg: &TrainConfig, tiles: &Descriptors, scans: &Descriptors, device: &Device) -> Option<f64> {
    let (n, d) = (tiles.len(), tiles.dim);
    let mut losses = Vec::new();
    for start in (0..n).step_by(cfg.batch_size) {
        let m = (n - start).min(cfg.batch_size);
        if m < 2 {
            continue;
        }
        let t = |x: &Descriptors| {
            Tensor::<2>::from_data(TensorData::new(x.values[start * d..(start + m) * d].to_vec(), [m, d]), device)
        };
        losses.push(cfg.loss.forward(t(tiles), t(scans)).into_scalar::<f32>() as f64);
    }
    (!losses.is_empty()).then(|| losses.iter().sum::<f64>() / losses.len() as f64)
}
