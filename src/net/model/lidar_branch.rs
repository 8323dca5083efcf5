//! The LiDAR branch up to its BEV input (spec §8.1): the point features with the semantic
//! embedding of their labels, the per-point MLP, the max over each voxel's points, the
//! compression to 32 channels and the scatter into the dense polar grid.

use super::encoder::{bn_mode, VOXEL_FEATURES};
use super::map_branch::EMBEDDING_DIM;
use super::reference::Binder;
use crate::error::Result;
use crate::net::batch::Points;
use crate::net::ops::batch_norm::batch_norm_leaky;
use crate::net::ops::linear::linear;
use crate::net::weights::StateDict;
use burn::nn::{BatchNorm, BatchNormConfig, Embedding, EmbeddingConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// Rows of the semantic embedding (`nn.Embedding(32, 16)`; classes 0..19 are used).
pub const SEMANTIC_ROWS: usize = 32;
/// Width of the point features fed to the PointNet: 8 geometric + 16 semantic.
pub const POINT_FEATURES: usize = 24;
/// PointNet output width (`out_pt_fea_dim`).
pub const POINT_OUT: usize = 64;

/// The per-point MLP of the LiDAR branch (`PPmodel`): BN1d(24) -> Linear(24, 32) -> BN -> ReLU
/// -> Linear(32, 64) -> BN -> ReLU -> Linear(64, 64).
#[derive(Module, Debug)]
pub struct PointNet {
    pub bn0: BatchNorm,
    pub fc1: Linear,
    pub bn1: BatchNorm,
    pub fc2: Linear,
    pub bn2: BatchNorm,
    pub fc3: Linear,
}

impl PointNet {
    pub fn new(device: &Device) -> PointNet {
        PointNet {
            bn0: BatchNormConfig::new(POINT_FEATURES).init(device),
            fc1: LinearConfig::new(POINT_FEATURES, 32).init(device),
            bn1: BatchNormConfig::new(32).init(device),
            fc2: LinearConfig::new(32, POINT_OUT).init(device),
            bn2: BatchNormConfig::new(POINT_OUT).init(device),
            fc3: LinearConfig::new(POINT_OUT, POINT_OUT).init(device),
        }
    }

    /// `pc_encoder.PPmodel.{0,1,2,4,5,7}` of the reference's state dict.
    /// `pc_encoder.PPmodel.{0..7}` of the reference (ReLUs at 3 and 6).
    pub(super) fn bind(&mut self, b: &mut Binder) -> Result<()> {
        let k = |i: u32| format!("pc_encoder.PPmodel.{i}");
        b.batch_norm(&mut self.bn0, &k(0))?;
        b.linear(&mut self.fc1, &k(1))?;
        b.batch_norm(&mut self.bn1, &k(2))?;
        b.linear(&mut self.fc2, &k(4))?;
        b.batch_norm(&mut self.bn2, &k(5))?;
        b.linear(&mut self.fc3, &k(7))
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let x = linear(&self.fc1, batch_norm_leaky(&self.bn0, x, 1.0));
        let x = batch_norm_leaky(&self.bn1, x, 0.0);
        let x = batch_norm_leaky(&self.bn2, linear(&self.fc2, x), 0.0);
        linear(&self.fc3, x)
    }
}

impl PointNet {
    pub(super) fn with_bn_training(self, t: bool) -> Self {
        PointNet { bn0: bn_mode(self.bn0, t), bn1: bn_mode(self.bn1, t), bn2: bn_mode(self.bn2, t), ..self }
    }
}

/// The LiDAR branch up to its BEV input (`ptBEVnet`, spec §8.1 steps 1-10).
#[derive(Module, Debug)]
pub struct LidarInput {
    pub semantic: Embedding,
    pub pointnet: PointNet,
    pub compress: Linear,
}

impl LidarInput {
    pub fn new(device: &Device) -> LidarInput {
        LidarInput {
            semantic: EmbeddingConfig::new(SEMANTIC_ROWS, EMBEDDING_DIM).init(device),
            pointnet: PointNet::new(device),
            compress: LinearConfig::new(POINT_OUT, VOXEL_FEATURES).init(device),
        }
    }

    pub fn from_reference(w: &StateDict, device: &Device) -> Result<LidarInput> {
        Binder::import(w).imported(LidarInput::new(device), |m, b| m.bind(b))
    }

    /// `pc_encoder.{semantic_embedding, PPmodel, fea_compression.0}` of the reference.
    pub(super) fn bind(&mut self, b: &mut Binder) -> Result<()> {
        b.embedding(&mut self.semantic, "pc_encoder.semantic_embedding.weight")?;
        self.pointnet.bind(b)?;
        b.linear(&mut self.compress, "pc_encoder.fea_compression.0")
    }

    /// The PointNet input `[N, 24]`: features and the semantic embedding of the labels.
    pub fn point_input(&self, p: &Points) -> Tensor<2> {
        let n = p.features.dims()[0];
        let sem = crate::net::ops::embedding(&self.semantic, p.labels.clone()).reshape([n, EMBEDDING_DIM]);
        Tensor::cat(vec![p.features.clone(), sem], 1)
    }

    /// The compressed voxel features `[voxels, 32]`, in `p.voxels` order.
    pub fn voxel_features(&self, p: &Points) -> Tensor<2> {
        let pooled = crate::net::ops::voxel_max::voxel_max(
            self.pointnet.forward(self.point_input(p)),
            &p.voxel_of_point,
            p.voxels.len(),
        );
        relu(linear(&self.compress, pooled))
    }

    /// The dense BEV input `[B, 32 (+1), rings, sectors]`: the voxel features scattered into
    /// the grid (empty cells 0) and, last, the visibility channel of each scan when given
    /// ([`crate::net::batch::lidar_visibility`]).
    pub fn forward(&self, p: &Points, visibility: Option<Tensor<4>>) -> Tensor<4> {
        let device = p.features.device();
        let v = self.voxel_features(p);
        let (rings, sectors) = (p.grid.rings, p.grid.sectors);
        let idx: Vec<i64> = p.voxels.iter().map(|&k| k as i64).collect();
        let dense = crate::net::ops::assign_rows(
            Tensor::<2>::zeros([p.batch * p.grid.cells(), VOXEL_FEATURES], &device),
            &idx,
            v,
        );
        let dense = dense.reshape([p.batch, rings, sectors, VOXEL_FEATURES]).permute([0, 3, 1, 2]);
        match visibility {
            Some(vis) => Tensor::cat(vec![dense, vis], 1),
            None => dense,
        }
    }
}
