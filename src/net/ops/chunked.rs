//! The generic path (Burn's own layers, what a GPU runs) with no reduction over more than
//! [`MAX_REDUCED`] elements. Burn 0.22.1's wgpu backend gets long reductions wrong (on lavapipe:
//! a contiguous axis beyond 2^18, a strided one from 65 535, a convolution's weight gradient over
//! 32 760 positions; docs/upstream/burn-wgpu-long-reductions.md), and a layer's backward pass sums its
//! gradient over every position a parameter was broadcast to in one reduction: a bias or a
//! BatchNorm scale over batch × rows × columns, a convolution's weight over its output positions,
//! a linear layer's over its rows. So here each layer runs on pieces of its input with at most
//! `MAX_REDUCED` positions per channel ([`pieces`], [`map_pieces`]), and per-channel statistics
//! are summed piece by piece and axis by axis ([`channel_sums`]). The flex path does not use it.

use burn::nn::{BatchNorm, Embedding, Linear};
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;

/// The most elements one reduction of the generic path covers. Measured on lavapipe (Mesa
/// 22.3.6, Burn 0.22.1; `tests/integration/gpu.rs`): a sum along the rows of `[N, 4]` is right
/// at 32 768 rows and wrong from 65 535, one along a contiguous axis wrong beyond 2^18; Burn's
/// `conv2d` weight gradient is right over 16 200 output positions and wrong over 32 760.
pub const MAX_REDUCED: usize = 1 << 14;

/// A piece of a `[B, C, ...]` tensor: samples `b0..b0 + bn` and, for a tensor of 3 or more
/// dimensions, rows (dimension 2) `r0..r0 + rn`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Piece {
    pub b0: usize,
    pub bn: usize,
    pub r0: usize,
    pub rn: usize,
}

/// The pieces of a tensor of shape `dims` (`[B, C]` or `[B, C, H, ...]`) with at most `limit`
/// positions (everything but the channel) each: whole samples where one fits, else rows of one
/// sample. In order: by sample, then by row. Panics where one row of one sample is more than
/// `limit` positions (no layer of this network comes near).
pub fn pieces(dims: &[usize], limit: usize) -> Vec<Piece> {
    let b = dims[0];
    let (h, inner) = match dims.len() {
        2 => (1, 1),
        _ => (dims[2], dims[3..].iter().product::<usize>()),
    };
    assert!(inner <= limit, "one row of {inner} positions is more than a reduction may cover ({limit})");
    let per_sample = h * inner;
    if per_sample <= limit {
        let step = (limit / per_sample.max(1)).max(1);
        return (0..b).step_by(step).map(|b0| Piece { b0, bn: step.min(b - b0), r0: 0, rn: h }).collect();
    }
    let rows = limit / inner;
    (0..b).flat_map(|b0| (0..h).step_by(rows).map(move |r0| Piece { b0, bn: 1, r0, rn: rows.min(h - r0) })).collect()
}

/// `x`'s piece `p`.
fn take<const D: usize>(x: &Tensor<D>, p: Piece) -> Tensor<D> {
    let x = x.clone().narrow(0, p.b0, p.bn);
    if D > 2 {
        x.narrow(2, p.r0, p.rn)
    } else {
        x
    }
}

/// The outputs of `pieces` (of [`pieces`], each output covering its piece's samples and rows)
/// put back together.
fn assemble<const D: usize>(pieces: &[Piece], outputs: Vec<Tensor<D>>) -> Tensor<D> {
    let mut samples: Vec<Tensor<D>> = Vec::new();
    let mut rows: Vec<Tensor<D>> = Vec::new();
    for (i, (p, y)) in pieces.iter().zip(outputs).enumerate() {
        rows.push(y);
        if pieces.get(i + 1).is_none_or(|q| q.b0 != p.b0) {
            let r = std::mem::take(&mut rows);
            samples.push(if r.len() == 1 { r.into_iter().next().expect("one piece") } else { Tensor::cat(r, 2) });
        }
    }
    if samples.len() == 1 {
        samples.pop().expect("one piece")
    } else {
        Tensor::cat(samples, 0)
    }
}

/// `f` applied to `x` piece by piece (pieces of at most `limit` positions), the results put back
/// together: for `f` that maps each position on its own (an affine map, an activation, a linear
/// layer over rows).
pub fn map_pieces<const D: usize>(x: Tensor<D>, limit: usize, f: impl Fn(Tensor<D>) -> Tensor<D>) -> Tensor<D> {
    let ps = pieces(&x.dims(), limit);
    if ps.len() == 1 {
        return f(x);
    }
    let outputs = ps.iter().map(|&p| f(take(&x, p))).collect();
    assemble(&ps, outputs)
}

/// The per-channel sums of `f(piece)` over the pieces of `x` `[B, C, ...]` (at most `limit`
/// positions each), each piece summed one axis at a time: `[C]`.
pub fn channel_sums<const D: usize>(x: &Tensor<D>, limit: usize, f: impl Fn(Tensor<D>) -> Tensor<D>) -> Tensor<1> {
    let c = x.dims()[1];
    let sum_axes = |mut t: Tensor<D>| {
        for axis in (0..D).filter(|&a| a != 1) {
            t = t.sum_dim(axis);
        }
        t.reshape([c])
    };
    pieces(&x.dims(), limit)
        .into_iter()
        .map(|p| sum_axes(f(take(x, p))))
        .reduce(|a, b| a + b)
        .expect("a tensor has at least one piece")
}

/// A `[C]` per-channel vector shaped to broadcast over `[B, C, ...]` of `D` dimensions.
fn per_channel<const D: usize>(v: Tensor<1>) -> Tensor<D> {
    let mut shape = [1usize; D];
    shape[1] = v.dims()[0];
    v.reshape(shape)
}

/// `bn` and LeakyReLU (`slope`; 1: none) on `x` `[B, C, H, W]` or `[N, C]`, with the batch
/// statistics when `training` (the running ones updated as PyTorch does: momentum, unbiased
/// variance) and the running ones otherwise: the generic path of
/// [`super::batch_norm::batch_norm_leaky`].
pub fn batch_norm_leaky<const D: usize>(bn: &BatchNorm, x: Tensor<D>, slope: f64, training: bool) -> Tensor<D> {
    let device = x.device();
    let c = x.dims()[1];
    let n = (x.shape().num_elements() / c) as f64;
    let (mean, var) = if training {
        let mean = channel_sums(&x, MAX_REDUCED, |p| p).div_scalar(n);
        let centre: Tensor<D> = per_channel(mean.clone());
        let var = channel_sums(&x, MAX_REDUCED, |p| (p - centre.clone()).powi_scalar(2)).div_scalar(n);
        let m = bn.momentum;
        let (rm, rv) =
            (bn.running_mean.value_sync().to_device(&device), bn.running_var.value_sync().to_device(&device));
        let unbiased = var.clone().detach().mul_scalar(n / (n - 1.0).max(1.0));
        bn.running_mean.update(rm.mul_scalar(1.0 - m).add(mean.clone().detach().mul_scalar(m)).detach());
        bn.running_var.update(rv.mul_scalar(1.0 - m).add(unbiased.mul_scalar(m)).detach());
        (mean, var)
    } else {
        (bn.running_mean.value().to_device(&device), bn.running_var.value().to_device(&device))
    };
    let scale = bn.gamma.val() * var.add_scalar(bn.epsilon).sqrt().recip();
    let shift = bn.beta.val() - mean * scale.clone();
    let (scale, shift): (Tensor<D>, Tensor<D>) = (per_channel(scale), per_channel(shift));
    map_pieces(x, MAX_REDUCED, |p| {
        let z = p * scale.clone() + shift.clone();
        if slope == 1.0 {
            z
        } else {
            leaky_relu(z, slope)
        }
    })
}

/// `layer` on the rows of `x` `[N, in]`, at most [`MAX_REDUCED`] rows at a time.
pub fn linear(layer: &Linear, x: Tensor<2>) -> Tensor<2> {
    map_pieces(x, MAX_REDUCED, |p| layer.forward(p))
}

/// The rows of `table` for `ids` `[N, 1]`: `[N, dim]`, as the product of the ids' one-hot rows
/// and the table, in pieces of at most [`MAX_REDUCED`] ids, so that the table's gradient is a
/// sum of products over at most that many. Burn's embedding scatters the gradient of every id
/// in one call, wrong on lavapipe from about 65 535 ids.
pub fn embedding(table: &Embedding, ids: Tensor<2, Int>) -> Tensor<2> {
    let [n, _] = ids.dims();
    let rows = table.weight.dims()[0];
    let classes = Tensor::<1, Int>::arange(0..rows as i64, &ids.device()).reshape([1, rows]).repeat_dim(0, n);
    let one_hot = ids.repeat_dim(1, rows).equal(classes).float();
    map_pieces(one_hot, MAX_REDUCED, |p| p.matmul(table.weight.val()))
}

/// `x.select(0, idx)` in pieces of at most `limit` indices, so that the backward pass scatters
/// at most that many at once (Burn's scatter of a long index list is wrong on lavapipe).
pub fn select(x: Tensor<1>, idx: &[i64], limit: usize) -> Tensor<1> {
    let device = x.device();
    let parts: Vec<Tensor<1>> = idx
        .chunks(limit.max(1))
        .map(|part| {
            let i = Tensor::<1, Int>::from_data(TensorData::new(part.to_vec(), [part.len()]), &device);
            x.clone().select(0, i)
        })
        .collect();
    Tensor::cat(parts, 0)
}

/// `rows` `[N, C]` written into `dest` `[M, C]` at the rows `idx` (distinct), in pieces of at
/// most `limit` rows: Burn's `select_assign` scatters every row in one call, wrong on lavapipe
/// from about 65 535 rows.
pub fn assign_rows(mut dest: Tensor<2>, idx: &[i64], rows: Tensor<2>, limit: usize) -> Tensor<2> {
    use burn::tensor::IndexingUpdateOp;
    let device = dest.device();
    for (k, part) in idx.chunks(limit.max(1)).enumerate() {
        let i = Tensor::<1, Int>::from_data(TensorData::new(part.to_vec(), [part.len()]), &device);
        let values = rows.clone().narrow(0, k * limit.max(1), part.len());
        dest = dest.select_assign(0, i, values, IndexingUpdateOp::Assign);
    }
    dest
}

/// Burn's `conv2d` with a 3 × 3 kernel of `x` `[B, C_in, H, W + 2]` (its columns already
/// padded), its rows zero-padded by one: `[B, C_out, H, W]`, at most `limit` output positions
/// per call (each piece of rows takes the input rows around it).
pub fn conv3x3(x: Tensor<4>, weight: Tensor<4>, bias: Tensor<1>, limit: usize) -> Tensor<4> {
    use burn::tensor::ops::ConvOptions;
    let [b, c_in, h, w] = x.dims();
    let out = [b, weight.dims()[0], h, w - 2];
    let ps = pieces(&out, limit);
    if ps.len() == 1 {
        return burn::tensor::module::conv2d(x, weight, Some(bias), ConvOptions::new([1, 1], [1, 0], [1, 1], 1));
    }
    let zero_row = Tensor::<4>::zeros([b, c_in, 1, w], &x.device());
    let x = Tensor::cat(vec![zero_row.clone(), x, zero_row], 2);
    let outputs = ps
        .iter()
        .map(|p| {
            let rows = x.clone().narrow(0, p.b0, p.bn).narrow(2, p.r0, p.rn + 2);
            let options = ConvOptions::new([1, 1], [0, 0], [1, 1], 1);
            burn::tensor::module::conv2d(rows, weight.clone(), Some(bias.clone()), options)
        })
        .collect();
    assemble(&ps, outputs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn noise(dims: [usize; 4], seed: u64, device: &Device) -> Tensor<4> {
        let mut rng = crate::util::rng::Rng::new(seed);
        let v: Vec<f32> = (0..dims.iter().product()).map(|_| rng.unit() as f32 - 0.5).collect();
        Tensor::from_data(TensorData::new(v, dims), device)
    }

    fn close(a: Tensor<4>, b: Tensor<4>, what: &str) {
        let (a, b): (Vec<f32>, Vec<f32>) = (a.into_data().try_to_vec().unwrap(), b.into_data().try_to_vec().unwrap());
        assert_eq!(a.len(), b.len(), "{what}");
        // float32 sums in another order: within a few units of the last place of the largest
        let scale = b.iter().fold(1f32, |m, v| m.max(v.abs()));
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(worst <= 1e-6 * scale, "{what}: {worst} of {scale}");
    }

    #[test]
    fn pieces_cover_every_position_once_within_the_limit() {
        for (dims, limit) in
            [(vec![5, 3, 4, 6], 50), (vec![5, 3, 4, 6], 24), (vec![5, 3, 4, 6], 7), (vec![1000, 8], 64)]
        {
            let ps = pieces(&dims, limit);
            let (h, inner) = if dims.len() == 2 { (1, 1) } else { (dims[2], dims[3]) };
            let mut seen = vec![0u8; dims[0] * h];
            for p in &ps {
                assert!(p.bn * p.rn * inner <= limit, "{dims:?} {limit}: {p:?}");
                for b in p.b0..p.b0 + p.bn {
                    for r in p.r0..p.r0 + p.rn {
                        seen[b * h + r] += 1;
                    }
                }
            }
            assert!(seen.iter().all(|&s| s == 1), "{dims:?} {limit}: {ps:?}");
        }
        // whole samples where they fit: 2 of 24 positions in 50
        assert_eq!(pieces(&[5, 3, 4, 6], 50).len(), 3);
    }

    #[test]
    fn pieces_give_what_the_whole_gives_with_its_gradients() {
        let device = Device::flex().autodiff();
        let x = noise([3, 2, 5, 6], 1, &device).require_grad();
        let w = noise([4, 2, 3, 3], 2, &device).require_grad();
        let bias = Tensor::<1>::from_data(TensorData::new(vec![0.1f32, -0.2, 0.3, 0.0], [4]), &device).require_grad();
        let g = noise([3, 4, 5, 6], 3, &device);
        let grads = |limit: usize| {
            let padded = Tensor::cat(vec![x.clone().narrow(3, 5, 1), x.clone(), x.clone().narrow(3, 0, 1)], 3);
            let y = conv3x3(padded, w.clone(), bias.clone(), limit);
            let s = channel_sums(&y, limit, |p| p.powi_scalar(2));
            let y2 = map_pieces(y, limit, |p| p.mul_scalar(2.0).tanh());
            let loss = (y2 * g.clone()).sum() + s.sum();
            let grads = loss.backward();
            (x.grad(&grads).unwrap(), w.grad(&grads).unwrap(), bias.grad(&grads).unwrap())
        };
        let whole = grads(1 << 20);
        // 5 rows of 6: pieces of whole samples (60), of rows (12) and of single rows (6)
        for limit in [60, 12, 6] {
            let part = grads(limit);
            close(part.0.clone(), whole.0.clone(), &format!("input gradient, limit {limit}"));
            close(part.1.clone(), whole.1.clone(), &format!("weight gradient, limit {limit}"));
            close(part.2.clone().reshape([1, 4, 1, 1]), whole.2.clone().reshape([1, 4, 1, 1]), "bias gradient");
        }
    }
}
