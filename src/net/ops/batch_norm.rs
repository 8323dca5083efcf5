//! BatchNorm over `[B, C, H, W]` (or `[N, C]`, the per-point features of the LiDAR branch)
//! followed by LeakyReLU (slope 0: ReLU; slope 1: nothing) as one backend operation with its own
//! backward pass, for the CPU (`flex`) backend.
//!
//! Forward: per channel, the batch mean and (biased) variance in float64 in one pass (training),
//! or the running statistics (inference), then `z = x · scale + shift` and `y = max(z, slope·z)`
//! in a second. Backward, with `g = dy` where `z > 0` and `slope · dy` elsewhere and
//! `x̂ = (x − mean) / σ`: `dβ = Σ g`, `dγ = Σ g x̂`, and `dx = γ / σ · (g − dβ / n − x̂ dγ / n)` in
//! training (the batch statistics depend on x), `γ / σ · g` with fixed statistics. Every sum runs
//! over one channel in a fixed order (for `[N, C]`: fixed blocks of rows, added in order), so
//! results do not depend on the number of threads.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, AutodiffBackend, Backend, Dispatch, Flex};
use burn::nn::BatchNorm;
use burn::prelude::*;
use rayon::prelude::*;

use super::{add_in_order, is_flex, sum_pairs, tensor, values, written};
use std::mem::MaybeUninit;

/// The per-channel statistics and the affine map of one normalisation.
#[derive(Clone, Debug)]
struct Norm {
    channels: usize,
    /// Values per image and channel (H · W); 1 for `[N, C]`, whose channels are the last axis.
    plane: usize,
    mean: Vec<f32>,
    var: Vec<f32>,
    /// `1 / sqrt(var + ε)`.
    inv_std: Vec<f32>,
    /// `γ / σ` and `β − mean · γ / σ`: `z = x · scale + shift`.
    scale: Vec<f32>,
    shift: Vec<f32>,
    slope: f32,
}

impl Norm {
    fn new(mean: Vec<f32>, var: Vec<f32>, gamma: &[f32], beta: &[f32], plane: usize, eps: f64, slope: f32) -> Norm {
        let inv_std: Vec<f32> = var.iter().map(|&v| (1.0 / (v as f64 + eps).sqrt()) as f32).collect();
        let scale: Vec<f32> = gamma.iter().zip(&inv_std).map(|(g, i)| g * i).collect();
        let shift = beta.iter().zip(&mean).zip(&scale).map(|((b, m), s)| b - m * s).collect();
        Norm { channels: mean.len(), plane, mean, var, inv_std, scale, shift, slope }
    }

    /// The activation's derivative factor at `z`.
    fn slope_at(&self, z: f32) -> f32 {
        if z > 0.0 {
            1.0
        } else {
            self.slope
        }
    }

    /// Every plane `(image, channel)` of `x` with its channel.
    fn planes<'a>(&self, x: &'a [f32]) -> impl Iterator<Item = (usize, &'a [f32])> + 'a {
        let c = self.channels;
        x.chunks_exact(self.plane).enumerate().map(move |(p, v)| (p % c, v))
    }
}

/// Rows of `[N, C]` per parallel task (fixed, so the order of the sums is too).
const ROWS_PER_TASK: usize = 2048;

/// Per-channel `(Σ f(x, dy), ...)` over the rows of `[N, C]` values `x`, `dy`, in float64:
/// fixed blocks of rows in parallel, added in order.
fn row_sums(x: &[f32], dy: &[f32], c: usize, f: impl Fn(usize, f32, f32) -> (f64, f64) + Sync) -> Vec<(f64, f64)> {
    let block = ROWS_PER_TASK * c;
    // per block: [Σ f.0 of every channel, then Σ f.1 of every channel]
    let parts: Vec<Vec<f64>> = x
        .par_chunks(block)
        .zip(dy.par_chunks(block))
        .map(|(x, dy)| {
            let mut acc = vec![0f64; 2 * c];
            for (x, dy) in x.chunks_exact(c).zip(dy.chunks_exact(c)) {
                for (k, (&x, &d)) in x.iter().zip(dy).enumerate() {
                    let (u, v) = f(k, x, d);
                    acc[k] += u;
                    acc[c + k] += v;
                }
            }
            acc
        })
        .collect();
    let total = add_in_order(parts);
    total[..c].iter().zip(&total[c..]).map(|(&u, &v)| (u, v)).collect()
}

/// Per-channel mean and biased variance of `x` `[B, C, plane]`, accumulated in float64.
fn moments(x: &[f32], channels: usize, plane: usize) -> (Vec<f32>, Vec<f32>) {
    let images = x.len() / (channels * plane);
    let n = (images * plane) as f64;
    let of = |s: f64, s2: f64| {
        let mean = s / n;
        (mean as f32, (s2 / n - mean * mean).max(0.0) as f32)
    };
    if plane == 1 {
        let sums = row_sums(x, x, channels, |_, v, _| (v as f64, v as f64 * v as f64));
        return sums.into_iter().map(|(s, s2)| of(s, s2)).unzip();
    }
    let stats: Vec<(f32, f32)> = (0..channels)
        .into_par_iter()
        .map(|c| {
            let (mut s, mut s2) = (0f64, 0f64);
            for b in 0..images {
                let v = &x[(b * channels + c) * plane..][..plane];
                let (a, a2) = sum_pairs(v, v, |v, _| (v as f64, v as f64 * v as f64));
                s += a;
                s2 += a2;
            }
            of(s, s2)
        })
        .collect();
    stats.into_iter().unzip()
}

/// `y = leaky(x · scale + shift)`.
fn forward(x: &[f32], norm: &Norm) -> Vec<f32> {
    let (c, slope) = (norm.channels, norm.slope);
    let leaky = |z: f32| if z > 0.0 { z } else { z * slope };
    let fill = |y: &mut [MaybeUninit<f32>]| {
        if norm.plane == 1 {
            let block = ROWS_PER_TASK * c;
            y.par_chunks_mut(block).zip(x.par_chunks(block)).for_each(|(y, x)| {
                for (y, x) in y.chunks_exact_mut(c).zip(x.chunks_exact(c)) {
                    for (((y, &x), &s), &t) in y.iter_mut().zip(x).zip(&norm.scale).zip(&norm.shift) {
                        y.write(leaky(x * s + t));
                    }
                }
            });
        } else {
            y.par_chunks_mut(norm.plane).zip(x.par_chunks(norm.plane)).enumerate().for_each(|(p, (y, x))| {
                let (s, t) = (norm.scale[p % c], norm.shift[p % c]);
                for (y, &x) in y.iter_mut().zip(x) {
                    y.write(leaky(x * s + t));
                }
            });
        }
    };
    // SAFETY: both layouts' chunks cover y, and every element of a chunk is written.
    unsafe { written(x.len(), fill) }
}

/// `(dx, dγ, dβ)` from the input `x` and the output gradient `dy`.
fn backward(x: &[f32], dy: &[f32], norm: &Norm, training: bool) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    assert_eq!(x.len(), dy.len(), "batch norm: output gradient of another shape");
    let (c, plane) = (norm.channels, norm.plane);
    let images = x.len() / (c * plane);
    // Σ g and Σ g x̂ per channel
    let g_of = |ch: usize, x: f32, d: f32| {
        let g = d * norm.slope_at(x * norm.scale[ch] + norm.shift[ch]);
        (g as f64, (g * ((x - norm.mean[ch]) * norm.inv_std[ch])) as f64)
    };
    let sums: Vec<(f64, f64)> = if plane == 1 {
        row_sums(x, dy, c, g_of)
    } else {
        (0..c)
            .into_par_iter()
            .map(|ch| {
                let (mut sg, mut sgx) = (0f64, 0f64);
                for b in 0..images {
                    let at = (b * c + ch) * plane;
                    let (a, ax) = sum_pairs(&x[at..at + plane], &dy[at..at + plane], |x, d| g_of(ch, x, d));
                    sg += a;
                    sgx += ax;
                }
                (sg, sgx)
            })
            .collect()
    };
    let n = (images * plane) as f64;
    // training: dx = s · (g − mean g − x̂ · mean g x̂) = s · g + k1 · x + k0 per channel
    let (k1, k0): (Vec<f32>, Vec<f32>) = (0..c)
        .map(|ch| {
            if !training {
                return (0.0, 0.0);
            }
            let s = norm.scale[ch];
            let k1 = -s * norm.inv_std[ch] * (sums[ch].1 / n) as f32;
            (k1, -s * (sums[ch].0 / n) as f32 - k1 * norm.mean[ch])
        })
        .unzip();
    let dx_of = |ch: usize, x: f32, d: f32| {
        let s = norm.scale[ch];
        s * d * norm.slope_at(x * s + norm.shift[ch]) + k1[ch] * x + k0[ch]
    };
    let fill = |dx: &mut [MaybeUninit<f32>]| {
        if plane == 1 {
            let block = ROWS_PER_TASK * c;
            dx.par_chunks_mut(block).zip(x.par_chunks(block)).zip(dy.par_chunks(block)).for_each(|((dx, x), dy)| {
                for ((dx, x), dy) in dx.chunks_exact_mut(c).zip(x.chunks_exact(c)).zip(dy.chunks_exact(c)) {
                    for (ch, ((dx, &x), &d)) in dx.iter_mut().zip(x).zip(dy).enumerate() {
                        dx.write(dx_of(ch, x, d));
                    }
                }
            });
        } else {
            let planes: Vec<(usize, &[f32])> = norm.planes(x).collect();
            dx.par_chunks_mut(plane).zip(planes).zip(dy.par_chunks(plane)).for_each(|((dx, (ch, x)), dy)| {
                for ((dx, &x), &d) in dx.iter_mut().zip(x).zip(dy) {
                    dx.write(dx_of(ch, x, d));
                }
            });
        }
    };
    // SAFETY: as in `forward`.
    let dx = unsafe { written(x.len(), fill) };
    let dgamma = sums.iter().map(|s| s.1 as f32).collect();
    let dbeta = sums.iter().map(|s| s.0 as f32).collect();
    (dx, dgamma, dbeta)
}

/// The statistics of one call: the batch's in training, else `stats` (`[2, C]`: mean, var).
fn norm_of(x: &FlexTensor, gamma: &[f32], beta: &[f32], stats: &[f32], eps: f64, slope: f32, training: bool) -> Norm {
    let shape = x.layout().shape();
    let &[_, channels, ref rest @ ..] = &shape[..] else { panic!("batch norm of a {shape:?} tensor") };
    let plane = rest.iter().product();
    // `forward` and `backward` write an output element per channel of `gamma` and `beta`
    assert!(
        gamma.len() == channels && beta.len() == channels && stats.len() == 2 * channels,
        "batch norm: {} gammas, {} betas and {} statistics for {channels} channels",
        gamma.len(),
        beta.len(),
        stats.len()
    );
    let (mean, var) = if training {
        moments(&values(x), channels, plane)
    } else {
        (stats[..channels].to_vec(), stats[channels..].to_vec())
    };
    Norm::new(mean, var, gamma, beta, plane, eps, slope)
}

/// The backend operation. Implemented for `flex` and its autodiff wrapper; use
/// [`batch_norm_leaky`], which falls back to Burn's layers elsewhere.
#[backend_extension(Flex, Autodiff)]
pub trait BatchNormBackend: Backend {
    /// `x` `[B, C, H, W]` or `[N, C]`, `gamma`, `beta` `[C]`, `stats` `[2, C]` (mean, variance)
    /// used when not `training`. Returns the output and the statistics used (`[2, C]`; biased
    /// variance).
    fn batch_norm_leaky(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        stats: FloatTensor<Self>,
        eps: f64,
        slope: f64,
        training: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>);
}

/// The forward pass on the flex backend, with the normalisation for the backward pass.
fn flex_forward(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    stats: &FlexTensor,
    eps: f64,
    slope: f64,
    training: bool,
) -> (FlexTensor, FlexTensor, Norm) {
    let norm = norm_of(x, &values(gamma), &values(beta), &values(stats), eps, slope as f32, training);
    let y = FlexTensor::from_data(TensorData::new(forward(&values(x), &norm), x.layout().shape().clone()));
    let used = tensor([&norm.mean[..], &norm.var[..]].concat(), [2, norm.channels]);
    (y, used, norm)
}

impl BatchNormBackend for Flex {
    fn batch_norm_leaky(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        stats: FlexTensor,
        eps: f64,
        slope: f64,
        training: bool,
    ) -> (FlexTensor, FlexTensor) {
        let (y, used, _) = flex_forward(&x, &gamma, &beta, &stats, eps, slope, training);
        (y, used)
    }
}

/// The backward step: `dx`, `dγ`, `dβ`.
#[derive(Debug)]
struct BatchNormGrad;

impl Backward<Flex, 3> for BatchNormGrad {
    /// The input, the normalisation and whether the statistics were the batch's.
    type State = (FlexTensor, Norm, bool);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let dy: FlexTensor = grads.consume::<Flex>(&ops.node);
        let (x, norm, training) = ops.state;
        let (dx, dgamma, dbeta) = backward(&values(&x), &values(&dy), &norm, training);
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dx, x.layout().shape().clone())));
        }
        if let Some(node) = node_gamma {
            grads.register::<Flex>(node.id, tensor(dgamma, [norm.channels]));
        }
        if let Some(node) = node_beta {
            grads.register::<Flex>(node.id, tensor(dbeta, [norm.channels]));
        }
    }
}

impl<C: CheckpointStrategy> BatchNormBackend for Autodiff<Flex, C> {
    fn batch_norm_leaky(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        stats: FloatTensor<Self>,
        eps: f64,
        slope: f64,
        training: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        let (y, used, norm) =
            flex_forward(x.primitive(), gamma.primitive(), beta.primitive(), stats.primitive(), eps, slope, training);
        let used = <Self as AutodiffBackend>::from_inner(used);
        match BatchNormGrad.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => (prep.finish((x.into_primitive(), norm, training), y), used),
            OpsKind::UnTracked(prep) => (prep.finish(y), used),
        }
    }
}

/// `bn` applied to `x` `[B, C, H, W]` or `[N, C]`, then LeakyReLU with `slope` (0: ReLU, 1:
/// none). In training mode (an autodiff device and `bn`'s training flag) it normalises with the
/// batch statistics and updates `bn`'s running statistics as PyTorch does (momentum, unbiased
/// variance); otherwise it uses them. One backend operation on `flex`, Burn's tensor operations
/// on other backends ([`super::chunked::batch_norm_leaky`]).
pub fn batch_norm_leaky<const D: usize>(bn: &BatchNorm, x: Tensor<D>, slope: f64) -> Tensor<D> {
    let device = x.device();
    let training = device.is_autodiff() && bn.training.is_enabled();
    if !is_flex(&device) {
        return super::chunked::batch_norm_leaky(bn, x, slope, training);
    }
    let c = x.dims()[1];
    let n = (x.shape().num_elements() / c) as f64;
    let running = || {
        let (m, v) = if training {
            (bn.running_mean.value_sync(), bn.running_var.value_sync())
        } else {
            (bn.running_mean.value(), bn.running_var.value())
        };
        Tensor::cat(vec![m, v], 0).reshape([2, c]).to_device(&device)
    };
    let (y, used) = <Dispatch as BatchNormBackend>::batch_norm_leaky(
        x.into_dispatch(),
        bn.gamma.val().into_dispatch(),
        bn.beta.val().into_dispatch(),
        running().into_dispatch(),
        bn.epsilon,
        slope,
        training,
    );
    if training {
        let used = Tensor::<2>::from_dispatch(used).detach();
        let mean = used.clone().narrow(0, 0, 1).reshape([c]);
        let var = used.narrow(0, 1, 1).reshape([c]).mul_scalar(n / (n - 1.0).max(1.0));
        let m = bn.momentum;
        let (rm, rv) =
            (bn.running_mean.value_sync().to_device(&device), bn.running_var.value_sync().to_device(&device));
        bn.running_mean.update(rm.mul_scalar(1.0 - m).add(mean.mul_scalar(m)).detach());
        bn.running_var.update(rv.mul_scalar(1.0 - m).add(var.mul_scalar(m)).detach());
    }
    Tensor::from_dispatch(y)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[should_panic(expected = "betas")]
    fn a_beta_of_the_wrong_size_is_refused() {
        // [N = 4, C = 3] rows, 3 gammas and 2 betas: the output's third channel would stay unwritten
        let x = tensor(vec![0.5; 12], [4, 3]);
        norm_of(&x, &[1.0; 3], &[0.0; 2], &[0.0; 6], 1e-5, 1.0, false);
    }

    fn noise(n: usize, seed: u64) -> Vec<f32> {
        let mut r = crate::util::rng::Rng::new(seed);
        (0..n).map(|_| r.unit() as f32 * 4.0 - 1.0).collect()
    }

    /// `Σ dy · y(x)` in float64 from the definition, for finite differences.
    #[allow(clippy::too_many_arguments)]
    fn objective(
        x: &[f32],
        gamma: &[f32],
        beta: &[f32],
        dy: &[f32],
        c: usize,
        plane: usize,
        slope: f64,
        stats: Option<(&[f32], &[f32])>,
    ) -> f64 {
        let images = x.len() / (c * plane);
        let mut total = 0.0;
        for ch in 0..c {
            let vals: Vec<f64> =
                (0..images).flat_map(|b| x[(b * c + ch) * plane..][..plane].iter().map(|&v| v as f64)).collect();
            let (mean, var) = match stats {
                Some((m, v)) => (m[ch] as f64, v[ch] as f64),
                None => {
                    let m = vals.iter().sum::<f64>() / vals.len() as f64;
                    (m, vals.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / vals.len() as f64)
                }
            };
            for (i, v) in vals.iter().enumerate() {
                let z = (v - mean) / (var + 1e-5).sqrt() * gamma[ch] as f64 + beta[ch] as f64;
                let y = if z > 0.0 { z } else { z * slope };
                let (b, k) = (i / plane, i % plane);
                total += y * dy[(b * c + ch) * plane + k] as f64;
            }
        }
        total
    }

    #[test]
    fn gradients_agree_with_finite_differences() {
        let (gamma, beta) = (vec![0.7, -1.3, 2.0], vec![0.1, 0.5, -0.2]);
        let (rm, rv) = (vec![0.2f32, -0.1, 0.3], vec![0.8f32, 1.5, 0.6]);
        // [2, 3, 10] planes and [12, 3] rows (plane 1: channels last)
        for (c, plane, images) in [(3, 10, 2), (3, 1, 12)] {
            let x = noise(images * c * plane, 1);
            let dy = noise(x.len(), 2);
            for training in [true, false] {
                for slope in [0.0, 0.01, 1.0] {
                    let (mean, var) = if training { moments(&x, c, plane) } else { (rm.clone(), rv.clone()) };
                    let norm = Norm::new(mean, var, &gamma, &beta, plane, 1e-5, slope as f32);
                    let stats = (!training).then_some((&rm[..], &rv[..]));
                    let f = |x: &[f32], g: &[f32], b: &[f32]| objective(x, g, b, &dy, c, plane, slope, stats);
                    // the forward pass is the definition
                    let y = forward(&x, &norm);
                    let ones: Vec<f32> = vec![1.0; x.len()];
                    let want: f64 = objective(&x, &gamma, &beta, &ones, c, plane, slope, stats);
                    assert!((y.iter().map(|&v| v as f64).sum::<f64>() - want).abs() < 1e-4 * want.abs().max(1.0));
                    let (dx, dgamma, dbeta) = backward(&x, &dy, &norm, training);
                    let h = 1e-3f32;
                    let fd = |plus: f64, minus: f64| (plus - minus) / (2.0 * h as f64);
                    for i in 0..x.len() {
                        let (mut p, mut m) = (x.clone(), x.clone());
                        p[i] += h;
                        m[i] -= h;
                        let want = fd(f(&p, &gamma, &beta), f(&m, &gamma, &beta));
                        assert!((dx[i] as f64 - want).abs() < 2e-3 * (1.0 + want.abs()), "dx[{i}] {} vs {want}", dx[i]);
                    }
                    for ch in 0..c {
                        let (mut p, mut m) = (gamma.clone(), gamma.clone());
                        p[ch] += h;
                        m[ch] -= h;
                        let want = fd(f(&x, &p, &beta), f(&x, &m, &beta));
                        assert!((dgamma[ch] as f64 - want).abs() < 2e-3 * (1.0 + want.abs()), "dgamma[{ch}]");
                        let (mut p, mut m) = (beta.clone(), beta.clone());
                        p[ch] += h;
                        m[ch] -= h;
                        let want = fd(f(&x, &gamma, &p), f(&x, &gamma, &m));
                        assert!((dbeta[ch] as f64 - want).abs() < 2e-3 * (1.0 + want.abs()), "dbeta[{ch}]");
                    }
                }
            }
        }
    }
}
