//! The OPAL network in Burn (spec §7–§8), generic over the device (CPU `flex` here): the LiDAR
//! branch to its BEV input ([`LidarInput`]), the map branch's polar input ([`MapEmbedding`],
//! [`PolarResampler`], [`map_bev_input`]), the circular BEV encoder ([`BevEncoder`]), the
//! adaptive radial fusion ([`Arf`]) and the whole network ([`Opal`]), each loadable from the
//! reference's state dict.

use crate::consts::{POLAR_RINGS, POLAR_SECTORS, TILE_PX};
use crate::net::ops::batch_norm::batch_norm_leaky;
use crate::net::ops::linear::linear;
use crate::map::polar::sample_table;
use crate::net::weights::RawTensor;
use burn::module::{Param, RunningState};
use burn::nn::attention::{MhaInput, MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::conv::Conv2dConfig;
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{
    BatchNorm, BatchNormConfig, Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig,
};
use burn::prelude::*;
use burn::tensor::activation::relu;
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
            areas: e(crate::map::classes::AREAS.len() + 1),
            ways: e(crate::map::classes::WAYS.len() + 1),
            nodes: e(crate::map::classes::NODES.len() + 1),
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
        let grid = sampler.grid;
        let channels = self.tables().into_iter().enumerate().map(|(c, table)| {
            let a = sampler.class_weights(rasters, c, table.weight.dims()[0]);
            let t = table.weight.val().transpose().unsqueeze_dim::<3>(0);
            t.matmul(a).reshape([rasters.len(), EMBEDDING_DIM, grid.rings, grid.sectors])
        });
        Tensor::cat(channels.collect(), 1)
    }
}

/// The polar grid the network sees: the reference grid (480 rings x 360 sectors, shared by the
/// LiDAR cells and the map sampler) or a coarser one whose rings and sectors divide it. A coarse
/// cell pools the LiDAR points of its `f_r x f_s` fine cells, and samples the map and both
/// visibility masks at its first fine cell `(i f_r, j f_s)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Grid {
    pub rings: usize,
    pub sectors: usize,
}

impl Grid {
    /// The reference grid.
    pub const REFERENCE: Grid = Grid { rings: POLAR_RINGS, sectors: POLAR_SECTORS };

    /// A grid of `rings x sectors`, which must divide 480 x 360.
    pub fn new(rings: usize, sectors: usize) -> Result<Grid, String> {
        if rings == 0 || sectors == 0 || !POLAR_RINGS.is_multiple_of(rings) || !POLAR_SECTORS.is_multiple_of(sectors) {
            return Err(format!("a grid of {rings} x {sectors} does not divide the reference 480 x 360 grid"));
        }
        Ok(Grid { rings, sectors })
    }

    pub fn cells(&self) -> usize {
        self.rings * self.sectors
    }

    /// Fine cells per coarse cell along (rings, sectors).
    pub fn pool(&self) -> [usize; 2] {
        [POLAR_RINGS / self.rings, POLAR_SECTORS / self.sectors]
    }

    /// The coarse cell of a fine cell `ρ * 360 + φ`.
    pub fn cell_of(&self, fine: u32) -> usize {
        let [fr, fs] = self.pool();
        let (r, s) = (fine as usize / POLAR_SECTORS, fine as usize % POLAR_SECTORS);
        (r / fr) * self.sectors + s / fs
    }
}

/// The polar resampling of 200 x 200 tiles to the grid by the precomputed 4-tap bilinear table
/// (`polar::sample_table`), each coarse cell at its first fine cell.
pub struct PolarResampler {
    /// Flat pixel index of each cell's 4 taps (-1: outside the tile).
    taps: Vec<[i32; 4]>,
    weights: Vec<[f32; 4]>,
    grid: Grid,
    device: Device,
}

impl PolarResampler {
    pub fn new(grid: Grid, device: &Device) -> PolarResampler {
        let t = sample_table();
        let [fr, fs] = grid.pool();
        let fine = |c: usize| (c / grid.sectors) * fr * POLAR_SECTORS + (c % grid.sectors) * fs;
        PolarResampler {
            taps: (0..grid.cells()).map(|c| t.taps[fine(c)]).collect(),
            weights: (0..grid.cells()).map(|c| t.weights[fine(c)]).collect(),
            grid,
            device: device.clone(),
        }
    }

    /// `[B, classes, cells]`: for each raster, the summed sampling weight of each cell's taps
    /// that fall on a pixel of each class in raster channel `channel`.
    ///
    /// # Panics
    /// If a pixel's class is not below `classes` (the shards' readers check the rasters).
    pub fn class_weights(&self, rasters: &[impl AsRef<[u8]>], channel: usize, classes: usize) -> Tensor<3> {
        let cells = self.grid.cells();
        let mut a = vec![0f32; rasters.len() * classes * cells];
        for (r, a) in rasters.iter().zip(a.chunks_exact_mut(classes * cells)) {
            let plane = &r.as_ref()[channel * TILE_PX * TILE_PX..][..TILE_PX * TILE_PX];
            for (cell, (taps, weights)) in self.taps.iter().zip(&self.weights).enumerate() {
                for (&k, &w) in taps.iter().zip(weights) {
                    if k >= 0 {
                        let class = plane[k as usize] as usize;
                        assert!(class < classes, "class {class} of raster channel {channel} has no embedding row");
                        a[class * cells + cell] += w;
                    }
                }
            }
        }
        Tensor::from_data(TensorData::new(a, [rasters.len(), classes, cells]), &self.device)
    }
}

/// The building visibility channel `[B, 1, rings, sectors]` of tiles: 1 where the ring is
/// before the first invisible one of its angle column (`vis_first_ring`), else 0.
pub fn map_visibility(first_rings: &[[u16; POLAR_SECTORS]], grid: Grid, device: &Device) -> Tensor<4> {
    let [fr, fs] = grid.pool();
    let vis: Vec<f32> = first_rings
        .iter()
        .flat_map(|f| {
            (0..grid.rings)
                .flat_map(move |i| (0..grid.sectors).map(move |j| if i * fr < f[j * fs] as usize { 1.0 } else { 0.0 }))
        })
        .collect();
    Tensor::from_data(TensorData::new(vis, [first_rings.len(), 1, grid.rings, grid.sectors]), device)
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
        Some(f) => Tensor::cat(vec![polar, map_visibility(f, sampler.grid, &sampler.device)], 1),
        None => polar,
    }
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
        let x = linear(&self.fc1, batch_norm_leaky(&self.bn0, x, 1.0));
        let x = batch_norm_leaky(&self.bn1, x, 0.0);
        let x = batch_norm_leaky(&self.bn2, linear(&self.fc2, x), 0.0);
        linear(&self.fc3, x)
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
    /// Voxel of each point (index into `voxels`).
    pub voxel_of_point: Vec<usize>,
    /// Occupied voxels sorted by (scan, ρ, φ): `b * cells + cell` of the grid.
    pub voxels: Vec<usize>,
    pub batch: usize,
    pub grid: Grid,
    /// Points dropped by the per-voxel cap.
    pub capped: usize,
}

impl Points {
    /// From per-scan fine polar cells (`ρ * 360 + φ`), 8 features and labels, in any point
    /// order, grouped into the cells of `grid`. A voxel keeps at most `cap` points, drawn at
    /// random (seeded by `seed`) when it has more, as the reference's `max_pt_per_encode`.
    ///
    /// With `per_scan`, a scan keeps at most that many points, drawn at random first.
    pub fn new(
        scans: &[ScanPoints],
        grid: Grid,
        cap: usize,
        per_scan: Option<usize>,
        seed: u64,
        device: &Device,
    ) -> Points {
        let mut keys: Vec<usize> = Vec::new();
        let mut keep = Vec::new();
        let mut rng = crate::util::rng::Rng::new(seed);
        for (b, (cells, _, _)) in scans.iter().enumerate() {
            keys.extend(cells.iter().map(|&c| b * grid.cells() + grid.cell_of(c)));
            match per_scan {
                Some(m) if m > 0 && cells.len() > m => {
                    let mut idx: Vec<u32> = (0..cells.len() as u32).collect();
                    for k in 0..m {
                        let j = k + rng.below((idx.len() - k) as u64) as usize;
                        idx.swap(k, j);
                    }
                    let mut mask = vec![false; cells.len()];
                    for &i in &idx[..m] {
                        mask[i as usize] = true;
                    }
                    keep.extend(mask);
                }
                _ => keep.extend(std::iter::repeat_n(true, cells.len())),
            }
        }
        let mut order: Vec<u32> = (0..keys.len() as u32).filter(|&i| keep[i as usize]).collect();
        order.sort_by_key(|&i| keys[i as usize]);
        // the points kept: all of a voxel's, or `cap` of them at random
        let mut capped = 0;
        let mut start = 0;
        while start < order.len() {
            let key = keys[order[start] as usize];
            let end = start + order[start..].iter().take_while(|&&i| keys[i as usize] == key).count();
            if end - start > cap {
                let group = &mut order[start..end];
                for k in 0..cap {
                    let j = k + rng.below((group.len() - k) as u64) as usize;
                    group.swap(k, j);
                }
                for &i in &group[cap..] {
                    keep[i as usize] = false;
                }
                capped += end - start - cap;
            }
            start = end;
        }
        let mut voxels: Vec<usize> = keys.iter().zip(&keep).filter(|(_, &k)| k).map(|(&v, _)| v).collect();
        voxels.sort_unstable();
        voxels.dedup();
        let (mut feats, mut labels, mut index) = (Vec::new(), Vec::new(), Vec::new());
        let mut i = 0;
        for (_, f, l) in scans {
            for (p, q) in f.iter().zip(l.iter()) {
                if keep[i] {
                    feats.extend_from_slice(p);
                    labels.push(*q as i64);
                    index.push(voxels.binary_search(&keys[i]).expect("voxel"));
                }
                i += 1;
            }
        }
        let n = labels.len();
        Points {
            features: Tensor::from_data(TensorData::new(feats, [n, 8]), device),
            labels: Tensor::from_data(TensorData::new(labels, [n, 1]), device),
            voxel_of_point: index,
            voxels,
            batch: scans.len(),
            grid,
            capped,
        }
    }
}

/// The LiDAR visibility channel `[B, 1, rings, sectors]` of scans from their max range per
/// 2π/360 sector (`vis_max_range`): 1/50 where `linspace(3, 50, 480)[ring] <= max range` (float64)
/// at the cell's first fine ring and sector, else 0 (the reference's `mask / 50`).
pub fn lidar_visibility(max_ranges: &[&[f32]], grid: Grid, device: &Device) -> Tensor<4> {
    let rings = crate::scan::lidar::vis_rings();
    let [fr, fs] = grid.pool();
    let vis: Vec<f32> = max_ranges
        .iter()
        .flat_map(|m| {
            let rings = &rings;
            (0..grid.rings).flat_map(move |i| {
                (0..grid.sectors).map(move |j| if rings[i * fr] <= m[j * fs] as f64 { 1.0 / 50.0 } else { 0.0 })
            })
        })
        .collect();
    Tensor::from_data(TensorData::new(vis, [max_ranges.len(), 1, grid.rings, grid.sectors]), device)
}

/// Max over the points of each voxel, per channel, with gradients only to the winning point
/// (the first one on ties, as `scatter_max` gives one argmax): one backend operation on `flex`
/// ([`crate::net::ops::voxel_max`]). Elsewhere the winners are found on the host from the detached
/// values and gathered on the device, so the backward pass is a plain scatter of unique indices
/// (Burn's scatter-max backward is wrong for repeated indices).
pub fn voxel_max(values: Tensor<2>, voxel_of_point: &[usize], voxels: usize) -> Tensor<2> {
    if let Some(pooled) = crate::net::ops::voxel_max::voxel_max(values.clone(), voxel_of_point, voxels) {
        return pooled;
    }
    let [n, c] = values.dims();
    let host: Vec<f32> = values.clone().detach().into_data().try_into_vec::<f32>().expect("float32 values");
    let mut best = vec![u32::MAX; voxels * c];
    for (p, &v) in voxel_of_point.iter().enumerate() {
        let (row, slots) = (&host[p * c..(p + 1) * c], &mut best[v * c..(v + 1) * c]);
        for (k, (&x, slot)) in row.iter().zip(slots.iter_mut()).enumerate() {
            if *slot == u32::MAX || x > host[*slot as usize] {
                *slot = (p * c + k) as u32;
            }
        }
    }
    let idx: Vec<i64> = best.into_iter().map(|i| i as i64).collect();
    let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [voxels * c]), &values.device());
    values.reshape([n * c]).select(0, idx).reshape([voxels, c])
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
        let pooled = voxel_max(self.pointnet.forward(self.point_input(p)), &p.voxel_of_point, p.voxels.len());
        relu(linear(&self.compress, pooled))
    }

    /// The dense BEV input `[B, 32 (+1), rings, sectors]`: the voxel features scattered into
    /// the grid (empty cells 0) and, last, the visibility channel of each scan when given
    /// ([`lidar_visibility`]).
    pub fn forward(&self, p: &Points, visibility: Option<Tensor<4>>) -> Tensor<4> {
        let device = p.features.device();
        let v = self.voxel_features(p);
        let (rings, sectors) = (p.grid.rings, p.grid.sectors);
        let idx: Vec<i64> = p.voxels.iter().map(|&k| k as i64).collect();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [p.voxels.len()]), &device);
        let dense = Tensor::<2>::zeros([p.batch * p.grid.cells(), VOXEL_FEATURES], &device).select_assign(
            0,
            idx,
            v,
            IndexingUpdateOp::Assign,
        );
        let dense = dense.reshape([p.batch, rings, sectors, VOXEL_FEATURES]).permute([0, 3, 1, 2]);
        match visibility {
            Some(vis) => Tensor::cat(vec![dense, vis], 1),
            None => dense,
        }
    }
}

/// Slope of the encoder's LeakyReLU (PyTorch's default).
pub const LEAKY_SLOPE: f64 = 0.01;
/// Channel widths of the BEV encoder: `inc` then `down1`..`down4`.
pub const ENCODER_WIDTHS: [usize; 5] = [32, 64, 128, 256, 512];

/// A 3 x 3 convolution (stride 1), zero-padded along the radius and circularly or
/// zero-padded along the angle: [`crate::net::ops::conv::conv3x3`].
#[derive(Module, Debug)]
pub struct Conv3x3 {
    /// `[C_out, C_in, 3, 3]`, PyTorch's layout.
    pub weight: Param<Tensor<4>>,
    pub bias: Param<Tensor<1>>,
}

impl Conv3x3 {
    /// PyTorch's default initialisation (Kaiming uniform over the fan-in, as Burn's `Conv2d`).
    pub fn new(cin: usize, cout: usize, device: &Device) -> Conv3x3 {
        let c = Conv2dConfig::new([cin, cout], [3, 3]).init(device);
        Conv3x3 { weight: c.weight, bias: c.bias.expect("a bias") }
    }

    fn from_reference(w: &BTreeMap<String, RawTensor>, prefix: &str, device: &Device) -> Option<Conv3x3> {
        let t = w.get(&format!("{prefix}.weight"))?;
        let [cout, cin, 3, 3] = t.shape[..] else { return None };
        Some(Conv3x3 {
            weight: Param::from_tensor(Tensor::from_data(TensorData::new(t.f32s()?, [cout, cin, 3, 3]), device)),
            bias: Param::from_tensor(param1(w, &format!("{prefix}.bias"), device)?),
        })
    }

    /// `[B, C_in, H, W]` to `[B, C_out, H, W]`.
    pub fn forward(&self, x: Tensor<4>, circular: bool) -> Tensor<4> {
        crate::net::ops::conv::conv3x3(x, self.weight.val(), self.bias.val(), circular)
    }
}

/// Conv 3x3 (zero padding along the radius, circular along the angle) -> BatchNorm2d ->
/// LeakyReLU.
#[derive(Module, Debug)]
pub struct ConvBn {
    pub conv: Conv3x3,
    pub bn: BatchNorm,
}

impl ConvBn {
    fn new(cin: usize, cout: usize, device: &Device) -> ConvBn {
        ConvBn { conv: Conv3x3::new(cin, cout, device), bn: BatchNormConfig::new(cout).init(device) }
    }

    /// `{prefix}.0` (conv) and `{prefix}.1` (batch norm) of a state dict.
    fn from_reference(w: &BTreeMap<String, RawTensor>, prefix: &str, device: &Device) -> Option<ConvBn> {
        Some(ConvBn {
            conv: Conv3x3::from_reference(w, &format!("{prefix}.0"), device)?,
            bn: ref_batch_norm(w, &format!("{prefix}.1"), device)?,
        })
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        batch_norm_leaky(&self.bn, self.conv.forward(x, true), LEAKY_SLOPE)
    }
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
    /// `widths[0]` channels after `inc`, then one max-pool + double conv stage per further width.
    pub fn new(in_channels: usize, widths: &[usize], device: &Device) -> BevEncoder {
        let w = widths;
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
        let mut out = vec![self.inc.forward(batch_norm_leaky(&self.input_bn, x, 1.0))];
        for d in &self.downs {
            let prev = out.last().expect("inc").clone();
            out.push(d.forward(crate::net::ops::pool::max_pool2x2(&self.pool, prev)));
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
    /// 3x3, zero padding on both axes.
    pub proj: Conv3x3,
    pub norm_input: BatchNorm,
    pub queries: Param<Tensor<3>>,
    pub self_attn: MultiHeadAttention,
    pub norm_q: LayerNorm,
    pub cross_attn: MultiHeadAttention,
    pub norm_out: LayerNorm,
    pub fc: Linear,
}

impl Arf {
    /// An ARF over `dim` channels with `proposals` radial queries, `heads` attention heads and
    /// `rows` outputs per channel (descriptor `dim * rows`).
    pub fn new(dim: usize, proposals: usize, heads: usize, rows: usize, device: &Device) -> Arf {
        let d = dim;
        let mha = || MultiHeadAttentionConfig::new(d, heads).with_dropout(0.0).init(device);
        Arf {
            proj: Conv3x3::new(d, d, device),
            norm_input: BatchNormConfig::new(d).init(device),
            queries: Param::from_tensor(Tensor::random([1, proposals, d], Distribution::Normal(0.0, 1.0), device)),
            self_attn: mha(),
            norm_q: LayerNormConfig::new(d).init(device),
            cross_attn: mha(),
            norm_out: LayerNormConfig::new(d).init(device),
            fc: LinearConfig::new(proposals, rows).init(device),
        }
    }

    /// `{branch}.BEV_model.boaq.*` of the reference.
    pub fn from_reference(w: &BTreeMap<String, RawTensor>, branch: &str, device: &Device) -> Option<Arf> {
        let p = format!("{branch}.BEV_model.boaq");
        let mut arf = Arf::new(ARF_DIM, RADIAL_PROPOSALS, ARF_HEADS, ROW_DIM, device);
        arf.proj = Conv3x3::from_reference(w, &format!("{p}.proj_c"), device)?;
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

    /// `[B, C, R, W]` encoder output to the L2-normalised `[B, C * rows]` descriptor
    /// (`[B, 512, 30, 22]` to `[B, 2048]` in the reference).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let [b, c, r, _] = x.dims();
        let device = x.device();
        let x = batch_norm_leaky(&self.norm_input, self.proj.forward(x, false), 1.0);
        let q = self.queries.val().repeat_dim(0, b);
        let q = self.norm_q.forward(q.clone() + self.self_attn.forward(MhaInput::self_attn(q)).context);
        let pe = Tensor::<3>::from_data(TensorData::new(sine_position_embedding(r, c), [1, r, c]), &device);
        let xr = x.mean_dim(3).reshape([b, c, r]).swap_dims(1, 2) + pe;
        let o = self.cross_attn.forward(MhaInput::new(q, xr.clone(), xr.clone())).context;
        let o = self.norm_out.forward(o) + xr;
        let rows = self.fc.weight.dims()[1];
        let d = self.fc.forward(o.swap_dims(1, 2)).reshape([b, c * rows]);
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

/// How a branch turns its encoder output `[B, C, R, W]` into a descriptor.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum Aggregator {
    /// Adaptive radial fusion (the reference): learned radial proposals with attention.
    Arf,
    /// Angular average pooling: mean over φ, then a linear map of the R rings to `rows`.
    Aap,
    /// Global average pooling: mean over ρ and φ, then a linear map of C to `C * rows`.
    Gap,
}

/// The descriptor head of a branch: exactly one of its parts is present.
#[derive(Module, Debug)]
pub struct Head {
    pub arf: Option<Arf>,
    /// AAP: rings -> rows.
    pub radial: Option<Linear>,
    /// GAP: C -> C * rows.
    pub global: Option<Linear>,
}

impl Head {
    /// The L2-normalised descriptor `[B, C * rows]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let [b, c, r, _] = x.dims();
        if let Some(arf) = &self.arf {
            return arf.forward(x);
        }
        let d = if let Some(fc) = &self.radial {
            let rows = fc.weight.dims()[1];
            fc.forward(x.mean_dim(3).reshape([b, c, r])).reshape([b, c * rows])
        } else {
            let fc = self.global.as_ref().expect("a descriptor head");
            fc.forward(x.mean_dim(3).mean_dim(2).reshape([b, c]))
        };
        l2_normalise(d)
    }
}

/// The network's hyper-parameters. The defaults are the reference configuration
/// (18.4 M used parameters, a 2048-D descriptor); [`OpalConfig::small`] trains on a CPU.
#[derive(Config, Debug, PartialEq)]
pub struct OpalConfig {
    /// Polar rings the network sees (divides 480; coarser grids pool the reference cells).
    #[config(default = 480)]
    pub rings: usize,
    /// Polar sectors the network sees (divides 360).
    #[config(default = 360)]
    pub sectors: usize,
    /// Encoder widths: `inc`, then one max-pool stage per further width.
    #[config(default = "ENCODER_WIDTHS.to_vec()")]
    pub widths: Vec<usize>,
    /// Radial proposals (queries) of the ARF: one per ring band of the encoder output (its
    /// residual adds them to the rings), so `rings / 2^stages`.
    #[config(default = 30)]
    pub proposals: usize,
    /// Attention heads of the ARF (divides the last width).
    #[config(default = 8)]
    pub heads: usize,
    /// Descriptor rows per channel: the descriptor has `widths.last() * rows` values.
    #[config(default = 4)]
    pub rows: usize,
    #[config(default = "Aggregator::Arf")]
    pub aggregator: Aggregator,
    /// Feed the visibility masks as the last input channel of both branches.
    #[config(default = true)]
    pub visibility: bool,
    /// Points kept per voxel (`max_pt_per_encode`), chosen at random beyond it.
    #[config(default = 256)]
    pub max_points_per_voxel: usize,
    /// Points kept per scan, chosen at random (not in the reference, which keeps all; the small
    /// configuration keeps 16384 so that the point MLP fits a CPU budget). 0 keeps all.
    pub points_per_scan: Option<usize>,
}

impl OpalConfig {
    /// The small configuration for CPU training: a 120 x 90 grid, widths 16-128 over three
    /// pooling stages, 15 proposals, 4 heads, a 512-D descriptor.
    pub fn small() -> OpalConfig {
        OpalConfig::new()
            .with_rings(120)
            .with_sectors(90)
            .with_widths(vec![16, 32, 64, 128])
            .with_proposals(15)
            .with_heads(4)
            .with_points_per_scan(Some(16384))
    }

    pub fn grid(&self) -> Result<Grid, String> {
        Grid::new(self.rings, self.sectors)
    }

    /// The descriptor size.
    pub fn descriptor(&self) -> usize {
        self.widths.last().copied().unwrap_or(0) * self.rows
    }

    /// Check that the values fit together.
    pub fn validate(&self) -> Result<(), String> {
        let grid = self.grid()?;
        let stages = self.widths.len().saturating_sub(1);
        if self.widths.len() < 2 || self.widths.contains(&0) {
            return Err("widths needs at least two non-zero values (inc and one pooling stage)".into());
        }
        if grid.rings >> stages == 0 || grid.sectors >> stages == 0 {
            return Err(format!("{stages} pooling stages leave nothing of a {} x {} grid", grid.rings, grid.sectors));
        }
        let dim = self.widths[stages];
        if self.heads == 0 || !dim.is_multiple_of(self.heads) {
            return Err(format!("heads ({}) must divide the last width ({dim})", self.heads));
        }
        let rings_out = grid.rings >> stages;
        if self.aggregator == Aggregator::Arf && self.proposals != rings_out {
            return Err(format!(
                "the ARF needs one radial proposal per ring band of the encoder output: proposals must be {rings_out} \
                 ({} rings after {stages} poolings), not {}",
                grid.rings, self.proposals
            ));
        }
        if self.proposals == 0 || self.rows == 0 || self.max_points_per_voxel == 0 {
            return Err("proposals, rows and max_points_per_voxel must be positive".into());
        }
        Ok(())
    }

    /// A randomly initialised network (seed the device first for a reproducible one).
    pub fn init(&self, device: &Device) -> Result<Opal, String> {
        self.validate()?;
        let vis = self.visibility as usize;
        let dim = *self.widths.last().expect("widths");
        let rings_out = self.rings >> (self.widths.len() - 1);
        let head = || match self.aggregator {
            Aggregator::Arf => Head {
                arf: Some(Arf::new(dim, self.proposals, self.heads, self.rows, device)),
                radial: None,
                global: None,
            },
            Aggregator::Aap => {
                Head { arf: None, radial: Some(LinearConfig::new(rings_out, self.rows).init(device)), global: None }
            }
            Aggregator::Gap => {
                Head { arf: None, radial: None, global: Some(LinearConfig::new(dim, dim * self.rows).init(device)) }
            }
        };
        Ok(Opal {
            lidar: LidarInput::new(device),
            lidar_encoder: BevEncoder::new(VOXEL_FEATURES + vis, &self.widths, device),
            lidar_head: head(),
            map: MapEmbedding::new(device),
            map_encoder: BevEncoder::new(3 * EMBEDDING_DIM + vis, &self.widths, device),
            map_head: head(),
            rings: self.rings,
            sectors: self.sectors,
            visibility: self.visibility,
            max_points_per_voxel: self.max_points_per_voxel,
            points_per_scan: self.points_per_scan,
        })
    }
}

/// The OPAL network: a LiDAR branch and a map branch (separate weights) that each end in an
/// L2-normalised descriptor (`Pcmapvpr_boaq`).
#[derive(Module, Debug)]
pub struct Opal {
    pub lidar: LidarInput,
    pub lidar_encoder: BevEncoder,
    pub lidar_head: Head,
    pub map: MapEmbedding,
    pub map_encoder: BevEncoder,
    pub map_head: Head,
    pub rings: usize,
    pub sectors: usize,
    pub visibility: bool,
    pub max_points_per_voxel: usize,
    pub points_per_scan: Option<usize>,
}

/// One scan as the network takes it: fine polar cells, 8 features, labels and the max range per
/// visibility sector.
pub type Scan<'a> = (&'a [u32], &'a [[f32; 8]], &'a [u8], &'a [f32]);

impl Opal {
    /// The reference's weights (`model_parity/weights-*.safetensors`), by state-dict name, in
    /// the reference configuration.
    pub fn from_reference(w: &BTreeMap<String, RawTensor>, device: &Device) -> Option<Opal> {
        let head = |branch: &str| -> Option<Head> {
            Some(Head { arf: Some(Arf::from_reference(w, branch, device)?), radial: None, global: None })
        };
        Some(Opal {
            lidar: LidarInput::from_reference(w, device)?,
            lidar_encoder: BevEncoder::from_reference(w, "pc_encoder", device)?,
            lidar_head: head("pc_encoder")?,
            map: MapEmbedding::from_reference(w, device)?,
            map_encoder: BevEncoder::from_reference(w, "map_encoder", device)?,
            map_head: head("map_encoder")?,
            rings: POLAR_RINGS,
            sectors: POLAR_SECTORS,
            visibility: true,
            max_points_per_voxel: 256,
            points_per_scan: None,
        })
    }

    pub fn grid(&self) -> Grid {
        Grid { rings: self.rings, sectors: self.sectors }
    }

    /// Batch statistics (`true`, training) or running statistics (`false`) in every BatchNorm,
    /// whatever the device; `false` on an autodiff device gives the reference's `model.eval()`
    /// with gradients.
    pub fn with_bn_training(self, t: bool) -> Opal {
        let head = |h: Head| Head { arf: h.arf.map(|a| Arf { norm_input: bn_mode(a.norm_input, t), ..a }), ..h };
        Opal {
            lidar: LidarInput { pointnet: self.lidar.pointnet.with_bn_training(t), ..self.lidar },
            lidar_encoder: self.lidar_encoder.with_bn_training(t),
            lidar_head: head(self.lidar_head),
            map_encoder: self.map_encoder.with_bn_training(t),
            map_head: head(self.map_head),
            ..self
        }
    }

    /// The points of a batch of scans on this network's grid (`seed` draws the per-voxel cap).
    pub fn points(&self, scans: &[Scan], seed: u64, device: &Device) -> Points {
        let s: Vec<ScanPoints> = scans.iter().map(|&(c, f, l, _)| (c, f, l)).collect();
        Points::new(&s, self.grid(), self.max_points_per_voxel, self.points_per_scan, seed, device)
    }

    /// Descriptors `[B, D]` of scans.
    pub fn lidar_descriptors(&self, scans: &[Scan], seed: u64, device: &Device) -> Tensor<2> {
        let points = self.points(scans, seed, device);
        let vis = self.visibility.then(|| {
            let ranges: Vec<&[f32]> = scans.iter().map(|s| s.3).collect();
            lidar_visibility(&ranges, self.grid(), device)
        });
        let x = self.lidar.forward(&points, vis);
        self.lidar_head.forward(self.lidar_encoder.stages(x).pop().expect("last stage"))
    }

    /// Descriptors `[B, D]` of tiles (rasters and their first invisible rings).
    pub fn map_descriptors(
        &self,
        sampler: &PolarResampler,
        rasters: &[impl AsRef<[u8]>],
        first_rings: &[[u16; POLAR_SECTORS]],
    ) -> Tensor<2> {
        let vis = self.visibility.then_some(first_rings);
        let x = map_bev_input(&self.map, sampler, rasters, vis);
        self.map_head.forward(self.map_encoder.stages(x).pop().expect("last stage"))
    }
}
