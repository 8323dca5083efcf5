//! The map branch's input (spec §7): the class embeddings of a tile's three raster channels,
//! resampled to the polar grid, and the building visibility channel.

use super::reference::Binder;
use crate::consts::POLAR_SECTORS;
use crate::error::Result;
use crate::map::classes::{AREAS, NODES, WAYS};
use crate::net::batch::{map_visibility, PolarResampler};
use crate::net::weights::StateDict;
use burn::nn::{Embedding, EmbeddingConfig};
use burn::prelude::*;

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
        MapEmbedding { areas: e(AREAS.len() + 1), ways: e(WAYS.len() + 1), nodes: e(NODES.len() + 1) }
    }

    /// From the reference's state dict (`map_encoder.map_encoder.embeddings.*.weight`).
    pub fn from_reference(w: &StateDict, device: &Device) -> Result<MapEmbedding> {
        Binder::import(w).imported(MapEmbedding::new(device), |m, b| m.bind(b))
    }

    pub(super) fn bind(&mut self, b: &mut Binder) -> Result<()> {
        let key = |name: &str| format!("map_encoder.map_encoder.embeddings.{name}.weight");
        b.embedding(&mut self.areas, &key("areas"))?;
        b.embedding(&mut self.ways, &key("ways"))?;
        b.embedding(&mut self.nodes, &key("nodes"))
    }

    /// The three tables, in raster channel order (areas, ways, nodes).
    fn tables(&self) -> [&Embedding; 3] {
        [&self.areas, &self.ways, &self.nodes]
    }

    /// `[B, 3, 200, 200]` class rasters to their polar embeddings `[B, 48, rings, sectors]`
    /// (channels 0-15 areas, 16-31 ways, 32-47 nodes): the reference's embedding of every pixel
    /// followed by the bilinear polar sampling, computed as one product per table. Sampling is
    /// linear and each tap's value is a table row, so a polar cell's embedding is
    /// `Σ_k table[k] · a[k, cell]`, `a[k, cell]` the summed weight of the cell's taps on
    /// class-`k` pixels ([`PolarResampler::class_weights`]). The 48 channels never exist at
    /// 200 x 200, and the table's gradient is one product instead of a scatter over every tap.
    pub fn polar(&self, sampler: &PolarResampler, rasters: &[impl AsRef<[u8]>]) -> Tensor<4> {
        let grid = sampler.grid();
        let channels = self.tables().into_iter().enumerate().map(|(c, table)| {
            let a = sampler.class_weights(rasters, c, table.weight.dims()[0]);
            let t = table.weight.val().transpose().unsqueeze_dim::<3>(0);
            t.matmul(a).reshape([rasters.len(), EMBEDDING_DIM, grid.rings, grid.sectors])
        });
        Tensor::cat(channels.collect(), 1)
    }
}

/// The map branch's BEV input `[B, 48 (+1), rings, sectors]`: the polar class embeddings and,
/// last, the building visibility of each tile when `first_rings` is given.
pub fn map_bev_input(
    embedding: &MapEmbedding,
    sampler: &PolarResampler,
    rasters: &[impl AsRef<[u8]>],
    first_rings: Option<&[[u16; POLAR_SECTORS]]>,
) -> Tensor<4> {
    let polar = embedding.polar(sampler, rasters);
    match first_rings {
        Some(f) => Tensor::cat(vec![polar, map_visibility(f, sampler.grid(), sampler.device())], 1),
        None => polar,
    }
}
