//! The OPAL network in Burn (spec §7–§8), generic over the device (CPU `flex` here). Started
//! with the map branch's input: class embeddings resampled to the polar grid with the
//! precomputed bilinear table, plus the building visibility channel.

use crate::consts::{POLAR_RINGS, POLAR_SECTORS, TILE_PX};
use crate::polar::sample_table;
use crate::weights::RawTensor;
use burn::module::Param;
use burn::nn::{Embedding, EmbeddingConfig};
use burn::prelude::*;
use std::collections::BTreeMap;

/// Width of each class embedding (`embedding_dim: 16`).
pub const EMBEDDING_DIM: usize = 16;

/// The three class embeddings of the map branch (`MapEncoder`: areas 8, ways 11, nodes 34 rows,
/// one per class plus background).
#[derive(Module, Debug)]
pub struct MapEmbedding {
    pub areas: Embedding,
    pub ways: Embedding,
    pub nodes: Embedding,
}

impl MapEmbedding {
    /// Randomly initialised (N(0, 1), as the reference's `nn.Embedding`).
    pub fn new(device: &Device) -> MapEmbedding {
        let e = |n: usize| EmbeddingConfig::new(n, EMBEDDING_DIM).init(device);
        MapEmbedding {
            areas: e(crate::classes::AREAS.len() + 1),
            ways: e(crate::classes::WAYS.len() + 1),
            nodes: e(crate::classes::NODES.len() + 1),
        }
    }

    /// From the reference's state dict (`map_encoder.map_encoder.embeddings.*.weight`).
    pub fn from_reference(w: &BTreeMap<String, RawTensor>, device: &Device) -> Option<MapEmbedding> {
        let table = |name: &str| -> Option<Embedding> {
            let t = w.get(&format!("map_encoder.map_encoder.embeddings.{name}.weight"))?;
            let data = TensorData::new(t.f32s()?, [t.shape[0], t.shape[1]]);
            Some(Embedding { weight: Param::from_tensor(Tensor::from_data(data, device)) })
        };
        Some(MapEmbedding { areas: table("areas")?, ways: table("ways")?, nodes: table("nodes")? })
    }

    /// `[B, 3, 200, 200]` class indices to `[B, 48, 200, 200]`: channels 0-15 areas, 16-31 ways,
    /// 32-47 nodes.
    pub fn forward(&self, raster: Tensor<4, Int>) -> Tensor<4> {
        let [b, _, h, w] = raster.dims();
        let channel = |c: usize, e: &Embedding| -> Tensor<4> {
            let idx = raster.clone().narrow(1, c, 1).reshape([b, h * w]);
            e.forward(idx).reshape([b, h, w, EMBEDDING_DIM]).permute([0, 3, 1, 2])
        };
        Tensor::cat(vec![channel(0, &self.areas), channel(1, &self.ways), channel(2, &self.nodes)], 1)
    }
}

/// The polar resampling of `[B, C, 200, 200]` maps to `[B, C, 480, 360]` by the precomputed
/// 4-tap bilinear table (`polar::sample_table`); a gather and a weighted sum, differentiable.
pub struct PolarResampler {
    /// Flat pixel index of each tap (outside taps point at an appended zero pixel).
    taps: Tensor<1, Int>,
    /// `[1, 1, cells, 4]`.
    weights: Tensor<4>,
}

impl PolarResampler {
    pub fn new(device: &Device) -> PolarResampler {
        let t = sample_table();
        let zero = (TILE_PX * TILE_PX) as i64;
        let taps: Vec<i64> = t.taps.iter().flatten().map(|&k| if k < 0 { zero } else { k as i64 }).collect();
        let weights: Vec<f32> = t.weights.iter().flatten().copied().collect();
        let cells = t.taps.len();
        PolarResampler {
            taps: Tensor::from_data(TensorData::new(taps, [cells * 4]), device),
            weights: Tensor::from_data(TensorData::new(weights, [1, 1, cells, 4]), device),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, c, h, w] = x.dims();
        let flat = Tensor::cat(vec![x.reshape([b, c, h * w]), Tensor::zeros([b, c, 1], &self.taps.device())], 2);
        let cells = POLAR_RINGS * POLAR_SECTORS;
        let picked = flat.select(2, self.taps.clone()).reshape([b, c, cells, 4]);
        (picked * self.weights.clone()).sum_dim(3).reshape([b, c, POLAR_RINGS, POLAR_SECTORS])
    }
}

/// The map branch's BEV input `[B, 49, 480, 360]`: the polar class embeddings and, last, the
/// building visibility (`r < first_ring[a]` as 0/1) of each tile.
pub fn map_bev_input(
    embedding: &MapEmbedding,
    sampler: &PolarResampler,
    rasters: &[Vec<u8>],
    first_rings: &[[u16; POLAR_SECTORS]],
    device: &Device,
) -> Tensor<4> {
    let b = rasters.len();
    let idx: Vec<i64> = rasters.iter().flatten().map(|&v| v as i64).collect();
    let raster = Tensor::<4, Int>::from_data(TensorData::new(idx, [b, 3, TILE_PX, TILE_PX]), device);
    let polar = sampler.forward(embedding.forward(raster));
    let vis: Vec<f32> = first_rings
        .iter()
        .flat_map(|f| {
            (0..POLAR_RINGS).flat_map(move |r| f.iter().map(move |&first| if r < first as usize { 1.0 } else { 0.0 }))
        })
        .collect();
    let vis = Tensor::<4>::from_data(TensorData::new(vis, [b, 1, POLAR_RINGS, POLAR_SECTORS]), device);
    Tensor::cat(vec![polar, vis], 1)
}
