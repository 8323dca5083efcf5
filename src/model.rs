//! The OPAL network in Burn (spec §7–§8), generic over the device (CPU `flex` here): the LiDAR
//! branch to its BEV input ([`LidarInput`]), the map branch's polar input ([`MapEmbedding`],
//! [`PolarResampler`], [`map_bev_input`]), the circular BEV encoder ([`BevEncoder`]), the
//! adaptive radial fusion ([`Arf`]) and the whole network ([`Opal`]), each loadable from the
//! reference's state dict.

use crate::consts::{POLAR_RINGS, POLAR_SECTORS, TILE_PX};
use crate::polar::sample_table;
use crate::weights::RawTensor;
use burn::module::{Param, RunningState};
use burn::nn::attention::{MhaInput, MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{
    BatchNorm, BatchNormConfig, Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig,
    PaddingConfig2d,
};
use burn::prelude::*;
use burn::tensor::activation::{leaky_relu, relu};
use burn::tensor::Distribution;
use burn::tensor::IndexingUpdateOp;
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

/// Rows of the semantic embedding (`nn.Embedding(32, 16)`; classes 0..19 are used).
pub const SEMANTIC_ROWS: usize = 32;
/// Width of the point features fed to the PointNet: 8 geometric + 16 semantic.
pub const POINT_FEATURES: usize = 24;
/// PointNet output width (`out_pt_fea_dim`) and compressed voxel width (`fea_compre`).
pub const POINT_OUT: usize = 64;
pub const VOXEL_FEATURES: usize = 32;

fn param1(w: &BTreeMap<String, RawTensor>, key: &str, device: &Device) -> Option<Tensor<1>> {
    let t = w.get(key)?;
    Some(Tensor::from_data(TensorData::new(t.f32s()?, [t.shape[0]]), device))
}

/// A `Linear` from PyTorch's `weight [out, in]` and `bias [out]`.
fn ref_linear(w: &BTreeMap<String, RawTensor>, prefix: &str, device: &Device) -> Option<Linear> {
    let t = w.get(&format!("{prefix}.weight"))?;
    let weight = Tensor::<2>::from_data(TensorData::new(t.f32s()?, [t.shape[0], t.shape[1]]), device).transpose();
    let bias = param1(w, &format!("{prefix}.bias"), device).map(Param::from_tensor);
    Some(Linear { weight: Param::from_tensor(weight), bias })
}

/// A `BatchNorm` from PyTorch's weight, bias, running mean and variance (eps 1e-5, momentum 0.1).
fn ref_batch_norm(w: &BTreeMap<String, RawTensor>, prefix: &str, device: &Device) -> Option<BatchNorm> {
    let p = |s: &str| param1(w, &format!("{prefix}.{s}"), device);
    let mut bn = BatchNormConfig::new(w.get(&format!("{prefix}.weight"))?.shape[0]).init(device);
    bn.gamma = Param::from_tensor(p("weight")?);
    bn.beta = Param::from_tensor(p("bias")?);
    bn.running_mean = RunningState::new(p("running_mean")?);
    bn.running_var = RunningState::new(p("running_var")?);
    Some(bn)
}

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
    pub fn from_reference(w: &BTreeMap<String, RawTensor>, device: &Device) -> Option<PointNet> {
        let k = |i: u32| format!("pc_encoder.PPmodel.{i}");
        Some(PointNet {
            bn0: ref_batch_norm(w, &k(0), device)?,
            fc1: ref_linear(w, &k(1), device)?,
            bn1: ref_batch_norm(w, &k(2), device)?,
            fc2: ref_linear(w, &k(4), device)?,
            bn2: ref_batch_norm(w, &k(5), device)?,
            fc3: ref_linear(w, &k(7), device)?,
        })
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let x = self.fc1.forward(self.bn0.forward(x));
        let x = relu(self.bn1.forward(x));
        let x = relu(self.bn2.forward(self.fc2.forward(x)));
        self.fc3.forward(x)
    }
}

/// One scan's points: polar cells (`ρ * 360 + φ`), 8 features and labels.
pub type ScanPoints<'a> = (&'a [u32], &'a [[f32; 8]], &'a [u8]);

/// The points of a batch of scans, grouped into voxels (host side, no gradients).
pub struct Points {
    /// `[N, 8]` geometric features.
    pub features: Tensor<2>,
    /// `[N, 1]` training classes.
    pub labels: Tensor<2, Int>,
    /// `[N]` voxel of each point (index into `voxels`).
    pub voxel_of_point: Tensor<1, Int>,
    /// Occupied voxels sorted by (scan, ρ, φ): `b * 480 * 360 + ρ * 360 + φ`.
    pub voxels: Vec<usize>,
    pub batch: usize,
}

impl Points {
    /// From per-scan polar cells (`ρ * 360 + φ`), 8 features and labels, in any point order.
    pub fn new(scans: &[ScanPoints], device: &Device) -> Points {
        let cells_per_scan = POLAR_RINGS * POLAR_SECTORS;
        let mut keys: Vec<usize> = Vec::new();
        let mut feats: Vec<f32> = Vec::new();
        let mut labels: Vec<i64> = Vec::new();
        for (b, (cells, f, l)) in scans.iter().enumerate() {
            keys.extend(cells.iter().map(|&c| b * cells_per_scan + c as usize));
            feats.extend(f.iter().flatten());
            labels.extend(l.iter().map(|&v| v as i64));
        }
        let mut voxels = keys.clone();
        voxels.sort_unstable();
        voxels.dedup();
        let index: Vec<i64> = keys.iter().map(|k| voxels.binary_search(k).expect("voxel") as i64).collect();
        let n = keys.len();
        Points {
            features: Tensor::from_data(TensorData::new(feats, [n, 8]), device),
            labels: Tensor::from_data(TensorData::new(labels, [n, 1]), device),
            voxel_of_point: Tensor::from_data(TensorData::new(index, [n]), device),
            voxels,
            batch: scans.len(),
        }
    }
}

/// Max over the points of each voxel, with gradients only to the winning points (Burn's
/// scatter-max backward is wrong for repeated indices; ties share the gradient).
pub fn voxel_max(values: Tensor<2>, voxel_of_point: Tensor<1, Int>, voxels: usize) -> Tensor<2> {
    let [n, c] = values.dims();
    let device = values.device();
    let idx = voxel_of_point.reshape([n, 1]).repeat_dim(1, c);
    let detached = values.clone().detach();
    let m = Tensor::<2>::full([voxels, c], f32::MIN, &device).scatter(
        0,
        idx.clone(),
        detached.clone(),
        IndexingUpdateOp::Max,
    );
    let win = detached.equal(m.gather(0, idx.clone())).float();
    let zeros = Tensor::<2>::zeros([voxels, c], &device);
    let count = zeros.clone().scatter(0, idx.clone(), win.clone(), IndexingUpdateOp::Add).clamp_min(1.0);
    zeros.scatter(0, idx, values * win, IndexingUpdateOp::Add) / count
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

    pub fn from_reference(w: &BTreeMap<String, RawTensor>, device: &Device) -> Option<LidarInput> {
        let t = w.get("pc_encoder.semantic_embedding.weight")?;
        let table = Tensor::from_data(TensorData::new(t.f32s()?, [t.shape[0], t.shape[1]]), device);
        Some(LidarInput {
            semantic: Embedding { weight: Param::from_tensor(table) },
            pointnet: PointNet::from_reference(w, device)?,
            compress: ref_linear(w, "pc_encoder.fea_compression.0", device)?,
        })
    }

    /// The PointNet input `[N, 24]`: features and the semantic embedding of the labels.
    pub fn point_input(&self, p: &Points) -> Tensor<2> {
        let n = p.features.dims()[0];
        let sem = self.semantic.forward(p.labels.clone()).reshape([n, EMBEDDING_DIM]);
        Tensor::cat(vec![p.features.clone(), sem], 1)
    }

    /// The compressed voxel features `[voxels, 32]`, in `p.voxels` order.
    pub fn voxel_features(&self, p: &Points) -> Tensor<2> {
        let pooled = voxel_max(self.pointnet.forward(self.point_input(p)), p.voxel_of_point.clone(), p.voxels.len());
        relu(self.compress.forward(pooled))
    }

    /// The dense BEV input `[B, 33, 480, 360]`: the voxel features scattered into the grid
    /// (empty cells 0) and, last, the visibility mask (values {0, 0.02}) of each scan.
    pub fn forward(&self, p: &Points, vis_masks: &[Vec<bool>]) -> Tensor<4> {
        let device = p.features.device();
        let v = self.voxel_features(p);
        let cells = POLAR_RINGS * POLAR_SECTORS;
        let idx: Vec<i64> = p.voxels.iter().map(|&k| k as i64).collect();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [p.voxels.len()]), &device);
        let dense = Tensor::<2>::zeros([p.batch * cells, VOXEL_FEATURES], &device).select_assign(
            0,
            idx,
            v,
            IndexingUpdateOp::Assign,
        );
        let dense = dense.reshape([p.batch, POLAR_RINGS, POLAR_SECTORS, VOXEL_FEATURES]).permute([0, 3, 1, 2]);
        let vis: Vec<f32> = vis_masks.iter().flatten().map(|&b| if b { 1.0 / 50.0 } else { 0.0 }).collect();
        let vis = Tensor::<4>::from_data(TensorData::new(vis, [p.batch, 1, POLAR_RINGS, POLAR_SECTORS]), &device);
        Tensor::cat(vec![dense, vis], 1)
    }
}

/// Slope of the encoder's LeakyReLU (PyTorch's default).
pub const LEAKY_SLOPE: f64 = 0.01;
/// Channel widths of the BEV encoder: `inc` then `down1`..`down4`.
pub const ENCODER_WIDTHS: [usize; 5] = [32, 64, 128, 256, 512];

/// Conv2d(3x3, padding (1, 0)) -> BatchNorm2d -> LeakyReLU.
#[derive(Module, Debug)]
pub struct ConvBn {
    pub conv: Conv2d,
    pub bn: BatchNorm,
}

impl ConvBn {
    fn new(cin: usize, cout: usize, device: &Device) -> ConvBn {
        ConvBn {
            conv: Conv2dConfig::new([cin, cout], [3, 3])
                .with_padding(PaddingConfig2d::Explicit(1, 0, 1, 0))
                .init(device),
            bn: BatchNormConfig::new(cout).init(device),
        }
    }

    /// `{prefix}.0` (conv) and `{prefix}.1` (batch norm) of a state dict.
    fn from_reference(w: &BTreeMap<String, RawTensor>, prefix: &str, device: &Device) -> Option<ConvBn> {
        let t = w.get(&format!("{prefix}.0.weight"))?;
        let [cout, cin, kh, kw] = t.shape[..] else { return None };
        let mut c = ConvBn::new(cin, cout, device);
        c.conv.weight = Param::from_tensor(Tensor::from_data(TensorData::new(t.f32s()?, [cout, cin, kh, kw]), device));
        c.conv.bias = Some(Param::from_tensor(param1(w, &format!("{prefix}.0.bias"), device)?));
        c.bn = ref_batch_norm(w, &format!("{prefix}.1"), device)?;
        Some(c)
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        leaky_relu(self.bn.forward(self.conv.forward(circular_pad(x))), LEAKY_SLOPE)
    }
}

/// Pad the angle axis (the last) by one column on each side, circularly.
pub fn circular_pad(x: Tensor<4>) -> Tensor<4> {
    let w = x.dims()[3];
    Tensor::cat(vec![x.clone().narrow(3, w - 1, 1), x.clone(), x.narrow(3, 0, 1)], 3)
}

/// `double_conv_circular`: two circularly padded 3x3 conv + BN + LeakyReLU blocks.
#[derive(Module, Debug)]
pub struct DoubleConv {
    pub conv1: ConvBn,
    pub conv2: ConvBn,
}

impl DoubleConv {
    fn new(cin: usize, cout: usize, device: &Device) -> DoubleConv {
        DoubleConv { conv1: ConvBn::new(cin, cout, device), conv2: ConvBn::new(cout, cout, device) }
    }

    fn from_reference(w: &BTreeMap<String, RawTensor>, prefix: &str, device: &Device) -> Option<DoubleConv> {
        Some(DoubleConv {
            conv1: ConvBn::from_reference(w, &format!("{prefix}.conv1"), device)?,
            conv2: ConvBn::from_reference(w, &format!("{prefix}.conv2"), device)?,
        })
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.conv2.forward(self.conv1.forward(x))
    }
}

/// The BEV U-Net's down path (`BEV_Unet.py`): input BatchNorm, `inc`, then four
/// MaxPool(2) + double conv stages (32 -> 512 channels).
#[derive(Module, Debug)]
pub struct BevEncoder {
    pub input_bn: BatchNorm,
    pub inc: DoubleConv,
    pub downs: Vec<DoubleConv>,
    pub pool: MaxPool2d,
}

impl BevEncoder {
    pub fn new(in_channels: usize, device: &Device) -> BevEncoder {
        let w = ENCODER_WIDTHS;
        BevEncoder {
            input_bn: BatchNormConfig::new(in_channels).init(device),
            inc: DoubleConv::new(in_channels, w[0], device),
            downs: (1..w.len()).map(|i| DoubleConv::new(w[i - 1], w[i], device)).collect(),
            pool: MaxPool2dConfig::new([2, 2]).init(),
        }
    }

    /// `{branch}.BEV_model.*` of the reference (`branch` = `pc_encoder` or `map_encoder`).
    pub fn from_reference(w: &BTreeMap<String, RawTensor>, branch: &str, device: &Device) -> Option<BevEncoder> {
        let p = format!("{branch}.BEV_model");
        Some(BevEncoder {
            input_bn: ref_batch_norm(w, &format!("{p}.inc.conv.0"), device)?,
            inc: DoubleConv::from_reference(w, &format!("{p}.inc.conv.1"), device)?,
            downs: (1..=4)
                .map(|i| DoubleConv::from_reference(w, &format!("{p}.down{i}.mpconv.1"), device))
                .collect::<Option<_>>()?,
            pool: MaxPool2dConfig::new([2, 2]).init(),
        })
    }

    /// Every stage's output: `inc`, `down1`, ..., `down4` (the last is the encoder's output).
    pub fn stages(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        let mut out = vec![self.inc.forward(self.input_bn.forward(x))];
        for d in &self.downs {
            let prev = out.last().expect("inc").clone();
            out.push(d.forward(self.pool.forward(prev)));
        }
        out
    }
}

/// Radial proposals (queries) of the ARF: one per ring band left after four poolings.
pub const RADIAL_PROPOSALS: usize = 30;
/// Width of the ARF's features and attention heads.
pub const ARF_DIM: usize = 512;
pub const ARF_HEADS: usize = 8;
/// The ARF head mixes the 30 radial slots into this many outputs per channel (2048 = 512 x 4).
pub const ROW_DIM: usize = 4;

/// `PositionEmbeddingCoordsSine(1, 512)` of positions 0..n: `PE[p, 2k] = sin(2πp / T^(2k/d))`,
/// `PE[p, 2k+1] = cos(2πp / T^(2k/d))`, T = 10000, in float32 as PyTorch computes it (the
/// argument reaches 182 rad, where float32 rounding shows at 1e-5).
pub fn sine_position_embedding(n: usize, d: usize) -> Vec<f32> {
    let scale = (2.0 * std::f64::consts::PI) as f32;
    let mut pe = vec![0f32; n * d];
    for p in 0..n {
        for i in 0..d {
            let dim_t = 10000f32.powf((2 * (i / 2)) as f32 / d as f32);
            let v = (p as f32 * scale) / dim_t;
            pe[p * d + i] = if i % 2 == 0 { v.sin() } else { v.cos() };
        }
    }
    pe
}

/// An `nn.MultiheadAttention` from its `in_proj_weight` (q, k, v stacked), `in_proj_bias` and
/// `out_proj`.
fn ref_mha(w: &BTreeMap<String, RawTensor>, prefix: &str, device: &Device) -> Option<MultiHeadAttention> {
    let ip = w.get(&format!("{prefix}.in_proj_weight"))?.f32s()?;
    let ib = w.get(&format!("{prefix}.in_proj_bias"))?.f32s()?;
    let d = ARF_DIM;
    let part = |k: usize| -> Linear {
        let weight = Tensor::<2>::from_data(TensorData::new(ip[k * d * d..(k + 1) * d * d].to_vec(), [d, d]), device);
        let bias = Tensor::<1>::from_data(TensorData::new(ib[k * d..(k + 1) * d].to_vec(), [d]), device);
        Linear { weight: Param::from_tensor(weight.transpose()), bias: Some(Param::from_tensor(bias)) }
    };
    let mut mha = MultiHeadAttentionConfig::new(d, ARF_HEADS).with_dropout(0.0).init(device);
    mha.query = part(0);
    mha.key = part(1);
    mha.value = part(2);
    mha.output = ref_linear(w, &format!("{prefix}.out_proj"), device)?;
    Some(mha)
}

fn ref_layer_norm(w: &BTreeMap<String, RawTensor>, prefix: &str, device: &Device) -> Option<LayerNorm> {
    let mut ln = LayerNormConfig::new(ARF_DIM).init(device);
    ln.gamma = Param::from_tensor(param1(w, &format!("{prefix}.weight"), device)?);
    ln.beta = Some(Param::from_tensor(param1(w, &format!("{prefix}.bias"), device)?));
    Some(ln)
}

/// Adaptive radial fusion (`BoAq_pe` with one `BoAQ_pe_Block`, spec §8.4): 3x3 conv + BN,
/// learned radial queries refined by self-attention, cross-attention to the angle-averaged ring
/// features plus a sine position embedding, and a linear map of the 30 radial slots to 4.
#[derive(Module, Debug)]
pub struct Arf {
    pub proj: Conv2d,
    pub norm_input: BatchNorm,
    pub queries: Param<Tensor<3>>,
    pub self_attn: MultiHeadAttention,
    pub norm_q: LayerNorm,
    pub cross_attn: MultiHeadAttention,
    pub norm_out: LayerNorm,
    pub fc: Linear,
}

impl Arf {
    pub fn new(device: &Device) -> Arf {
        let d = ARF_DIM;
        let mha = || MultiHeadAttentionConfig::new(d, ARF_HEADS).with_dropout(0.0).init(device);
        Arf {
            proj: Conv2dConfig::new([d, d], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(device),
            norm_input: BatchNormConfig::new(d).init(device),
            queries: Param::from_tensor(Tensor::random(
                [1, RADIAL_PROPOSALS, d],
                Distribution::Normal(0.0, 1.0),
                device,
            )),
            self_attn: mha(),
            norm_q: LayerNormConfig::new(d).init(device),
            cross_attn: mha(),
            norm_out: LayerNormConfig::new(d).init(device),
            fc: LinearConfig::new(RADIAL_PROPOSALS, ROW_DIM).init(device),
        }
    }

    /// `{branch}.BEV_model.boaq.*` of the reference.
    pub fn from_reference(w: &BTreeMap<String, RawTensor>, branch: &str, device: &Device) -> Option<Arf> {
        let p = format!("{branch}.BEV_model.boaq");
        let mut arf = Arf::new(device);
        let t = w.get(&format!("{p}.proj_c.weight"))?;
        arf.proj.weight =
            Param::from_tensor(Tensor::from_data(TensorData::new(t.f32s()?, [ARF_DIM, ARF_DIM, 3, 3]), device));
        arf.proj.bias = Some(Param::from_tensor(param1(w, &format!("{p}.proj_c.bias"), device)?));
        arf.norm_input = ref_batch_norm(w, &format!("{p}.norm_input"), device)?;
        let q = w.get(&format!("{p}.boqs.0.pqueries"))?;
        arf.queries =
            Param::from_tensor(Tensor::from_data(TensorData::new(q.f32s()?, [1, RADIAL_PROPOSALS, ARF_DIM]), device));
        arf.self_attn = ref_mha(w, &format!("{p}.boqs.0.self_attn_pq"), device)?;
        arf.norm_q = ref_layer_norm(w, &format!("{p}.boqs.0.norm_pq"), device)?;
        arf.cross_attn = ref_mha(w, &format!("{p}.boqs.0.p_cross_attn"), device)?;
        arf.norm_out = ref_layer_norm(w, &format!("{p}.boqs.0.p_norm_out"), device)?;
        arf.fc = ref_linear(w, &format!("{p}.fc"), device)?;
        Some(arf)
    }

    /// `[B, 512, 30, W]` encoder output to the L2-normalised `[B, 2048]` descriptor.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let [b, c, r, _] = x.dims();
        let device = x.device();
        let x = self.norm_input.forward(self.proj.forward(x));
        let q = self.queries.val().repeat_dim(0, b);
        let q = self.norm_q.forward(q.clone() + self.self_attn.forward(MhaInput::self_attn(q)).context);
        let pe = Tensor::<3>::from_data(TensorData::new(sine_position_embedding(r, c), [1, r, c]), &device);
        let xr = x.mean_dim(3).reshape([b, c, r]).swap_dims(1, 2) + pe;
        let o = self.cross_attn.forward(MhaInput::new(q, xr.clone(), xr.clone())).context;
        let o = self.norm_out.forward(o) + xr;
        let d = self.fc.forward(o.swap_dims(1, 2)).reshape([b, c * ROW_DIM]);
        l2_normalise(d)
    }
}

/// `F.normalize(x, p=2, dim=1)`: rows divided by `max(‖x‖, 1e-12)`.
pub fn l2_normalise(x: Tensor<2>) -> Tensor<2> {
    let n = x.clone().powf_scalar(2.0).sum_dim(1).sqrt().clamp_min(1e-12);
    x / n
}

fn bn_mode(mut bn: BatchNorm, training: bool) -> BatchNorm {
    bn.training = Param::from_bool(training);
    bn
}

impl PointNet {
    fn with_bn_training(self, t: bool) -> Self {
        PointNet { bn0: bn_mode(self.bn0, t), bn1: bn_mode(self.bn1, t), bn2: bn_mode(self.bn2, t), ..self }
    }
}

impl ConvBn {
    fn with_bn_training(self, t: bool) -> Self {
        ConvBn { bn: bn_mode(self.bn, t), ..self }
    }
}

impl DoubleConv {
    fn with_bn_training(self, t: bool) -> Self {
        DoubleConv { conv1: self.conv1.with_bn_training(t), conv2: self.conv2.with_bn_training(t) }
    }
}

impl BevEncoder {
    fn with_bn_training(self, t: bool) -> Self {
        BevEncoder {
            input_bn: bn_mode(self.input_bn, t),
            inc: self.inc.with_bn_training(t),
            downs: self.downs.into_iter().map(|d| d.with_bn_training(t)).collect(),
            pool: self.pool,
        }
    }
}

/// The OPAL network: a LiDAR branch and a map branch (separate weights) that each end in a
/// 2048-D L2-normalised descriptor (`Pcmapvpr_boaq`).
#[derive(Module, Debug)]
pub struct Opal {
    pub lidar: LidarInput,
    pub lidar_encoder: BevEncoder,
    pub lidar_arf: Arf,
    pub map: MapEmbedding,
    pub map_encoder: BevEncoder,
    pub map_arf: Arf,
}

impl Opal {
    /// The reference configuration, randomly initialised.
    pub fn new(device: &Device) -> Opal {
        Opal {
            lidar: LidarInput::new(device),
            lidar_encoder: BevEncoder::new(VOXEL_FEATURES + 1, device),
            lidar_arf: Arf::new(device),
            map: MapEmbedding::new(device),
            map_encoder: BevEncoder::new(3 * EMBEDDING_DIM + 1, device),
            map_arf: Arf::new(device),
        }
    }

    /// The reference's weights (`model_parity/weights-*.safetensors`), by state-dict name.
    pub fn from_reference(w: &BTreeMap<String, RawTensor>, device: &Device) -> Option<Opal> {
        Some(Opal {
            lidar: LidarInput::from_reference(w, device)?,
            lidar_encoder: BevEncoder::from_reference(w, "pc_encoder", device)?,
            lidar_arf: Arf::from_reference(w, "pc_encoder", device)?,
            map: MapEmbedding::from_reference(w, device)?,
            map_encoder: BevEncoder::from_reference(w, "map_encoder", device)?,
            map_arf: Arf::from_reference(w, "map_encoder", device)?,
        })
    }

    /// Batch statistics (`true`, training) or running statistics (`false`) in every BatchNorm,
    /// whatever the device; `false` on an autodiff device gives the reference's `model.eval()`
    /// with gradients.
    pub fn with_bn_training(self, t: bool) -> Opal {
        Opal {
            lidar: LidarInput { pointnet: self.lidar.pointnet.with_bn_training(t), ..self.lidar },
            lidar_encoder: self.lidar_encoder.with_bn_training(t),
            lidar_arf: Arf { norm_input: bn_mode(self.lidar_arf.norm_input, t), ..self.lidar_arf },
            map: self.map,
            map_encoder: self.map_encoder.with_bn_training(t),
            map_arf: Arf { norm_input: bn_mode(self.map_arf.norm_input, t), ..self.map_arf },
        }
    }

    /// Descriptors `[B, 2048]` of the scans (points and visibility masks).
    pub fn lidar_descriptors(&self, points: &Points, vis_masks: &[Vec<bool>]) -> Tensor<2> {
        let x = self.lidar.forward(points, vis_masks);
        l2_normalise(self.lidar_arf.forward(self.lidar_encoder.stages(x).pop().expect("down4")))
    }

    /// Descriptors `[B, 2048]` of the tiles (rasters and their first invisible rings).
    pub fn map_descriptors(
        &self,
        sampler: &PolarResampler,
        rasters: &[Vec<u8>],
        first_rings: &[[u16; POLAR_SECTORS]],
    ) -> Tensor<2> {
        let device = sampler.taps.device();
        let x = map_bev_input(&self.map, sampler, rasters, first_rings, &device);
        l2_normalise(self.map_arf.forward(self.map_encoder.stages(x).pop().expect("down4")))
    }
}
