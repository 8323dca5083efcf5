//! The descriptor heads (spec §8.4): adaptive radial fusion (ARF) or the angular / global
//! average pooling of the ablations, each ending in an L2-normalised descriptor.

use super::encoder::Conv3x3;
use super::reference::Binder;
use crate::error::Result;
use crate::net::ops::batch_norm::batch_norm_leaky;
use crate::net::weights::StateDict;
use burn::module::Param;
use burn::nn::attention::{MhaInput, MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::{BatchNorm, BatchNormConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::Distribution;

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
    pub fn from_reference(w: &StateDict, branch: &str, device: &Device) -> Result<Arf> {
        let arf = Arf::new(ARF_DIM, RADIAL_PROPOSALS, ARF_HEADS, ROW_DIM, device);
        Binder::import(w).imported(arf, |m, b| m.bind(b, branch))
    }

    /// `{branch}.BEV_model.boaq.*` of the reference.
    pub(super) fn bind(&mut self, b: &mut Binder, branch: &str) -> Result<()> {
        let p = format!("{branch}.BEV_model.boaq");
        self.proj.bind(b, &format!("{p}.proj_c"))?;
        b.batch_norm(&mut self.norm_input, &format!("{p}.norm_input"))?;
        b.param(&mut self.queries, &format!("{p}.boqs.0.pqueries"))?;
        b.multi_head_attention(&mut self.self_attn, &format!("{p}.boqs.0.self_attn_pq"))?;
        b.layer_norm(&mut self.norm_q, &format!("{p}.boqs.0.norm_pq"))?;
        b.multi_head_attention(&mut self.cross_attn, &format!("{p}.boqs.0.p_cross_attn"))?;
        b.layer_norm(&mut self.norm_out, &format!("{p}.boqs.0.p_norm_out"))?;
        b.linear(&mut self.fc, &format!("{p}.fc"))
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

/// How a branch turns its encoder output `[B, C, R, W]` into a descriptor.
#[derive(Config, Debug, Copy, PartialEq, Eq, clap::ValueEnum)]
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
