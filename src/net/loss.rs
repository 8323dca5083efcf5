//! The circle loss of the reference (`loss.py`, spec §9.4): rows are map tiles, columns are
//! scans, the diagonal pairs are the positives and every other pair of the batch a negative.
//!
//! With `S = cos(osm_i, pc_j)`, `α_p = max(0, 1 + m − s_p)`, `α_n = max(0, s_n + m)`,
//! `Δ_p = 1 − m`, `Δ_n = m`:
//! `L = mean_i log(1 + exp(−γ α_p (s_p − Δ_p)) · Σ_{j≠i} exp(γ α_n (s_n − Δ_n)))`.
//! As in the reference the α weights carry gradients; `detach_alpha` treats them as constants,
//! as the Circle Loss paper does.

use burn::prelude::*;

/// Hyper-parameters of the circle loss (reference: m = 0.25, γ = 10).
#[derive(Config, Debug, PartialEq)]
pub struct CircleLossConfig {
    /// Relaxation margin m.
    #[config(default = 0.25)]
    pub m: f64,
    /// Scale γ.
    #[config(default = 10.0)]
    pub gamma: f64,
    /// Stop gradients through the α weights (the paper's formulation, not the reference's).
    #[config(default = false)]
    pub detach_alpha: bool,
}

/// `F.cosine_similarity`'s epsilon.
const EPS: f64 = 1e-8;

/// Rows divided by their L2 norm (clamped at `EPS`, as `F.cosine_similarity` does).
fn normalise(x: Tensor<2>) -> Tensor<2> {
    let norm = x.clone().powf_scalar(2.0).sum_dim(1).sqrt().clamp_min(EPS);
    x / norm
}

impl CircleLossConfig {
    /// The similarity matrix `S[i, j] = cos(osm_i, pc_j)`, `[B, B]`.
    pub fn similarity(&self, osm: Tensor<2>, pc: Tensor<2>) -> Tensor<2> {
        normalise(osm).matmul(normalise(pc).transpose())
    }

    /// The loss of a batch of descriptors `[B, D]` (pair i of `osm` and `pc` is positive), as a
    /// one-element tensor.
    pub fn forward(&self, osm: Tensor<2>, pc: Tensor<2>) -> Tensor<1> {
        let device = osm.device();
        let b = osm.dims()[0];
        let s = self.similarity(osm, pc);
        let eye = Tensor::<2>::eye(b, &device);
        let off = eye.clone().neg().add_scalar(1.0);
        let (m, g) = (self.m, self.gamma);
        let sp = (s.clone() * eye).sum_dim(1); // [B, 1]
        let alpha_p = sp.clone().neg().add_scalar(1.0 + m).clamp_min(0.0);
        let alpha_n = s.clone().add_scalar(m).clamp_min(0.0);
        let (alpha_p, alpha_n) =
            if self.detach_alpha { (alpha_p.detach(), alpha_n.detach()) } else { (alpha_p, alpha_n) };
        let pos = (alpha_p * sp.sub_scalar(1.0 - m)).mul_scalar(-g).exp();
        let neg = ((alpha_n * s.sub_scalar(m)).mul_scalar(g).exp() * off).sum_dim(1);
        (pos * neg).log1p().mean()
    }
}
