//! The encoder's 3 × 3 convolution (stride 1, zero padding along the radius, circular or zero
//! padding along the angle) as one Burn backend operation with its own backward pass, for the
//! CPU (`flex`) backend.
//!
//! Each image is cut into blocks of whole rows. A block's 3 × 3 patches are gathered (row
//! copies; the angle wraps round) into a `[C_in · 9, rows · W]` matrix, and the weights
//! `[C_out, C_in · 9]` multiply it with `gemm`. The backward pass needs no other machinery:
//! the input gradient is the same convolution of the output gradient with the kernel flipped
//! and its channels transposed (the adjoint of a zero-padded or circular correlation is the
//! correlation with the flipped kernel and the same padding), the weight gradient the product of
//! the output gradient with the patches' transpose, the bias gradient a sum.
//!
//! Why not Burn's `conv2d`: padding the input (two concatenations per layer and their
//! gradients), Burn's own patch gathering and its input gradient by a transposed convolution
//! made the convolutions take twice as long. Every product has a fixed order that does not
//! depend on the number of threads, so results are deterministic.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::prelude::*;
use gemm::Parallelism;
use rayon::prelude::*;
use std::cell::RefCell;
use std::mem::MaybeUninit;

use super::{add_in_order, is_flex, matmul, sum_pairs, tensor, values, written, Strided};

/// Target size (floats) of one block's patch matrix in the forward pass: 2 MiB, so that it
/// stays in the core's cache while `gemm` packs it.
const BLOCK_FLOATS: usize = 1 << 19;
/// The same for the weight gradient, whose products run over a block's columns: larger blocks
/// mean fewer passes over the `[C_out, C_in · 9]` accumulator.
const WEIGHT_GRAD_BLOCK_FLOATS: usize = 1 << 22;
/// The weight gradient is summed in this many fixed partial sums (then added in order), so
/// its rounding does not depend on the number of threads.
const WEIGHT_GRAD_PARTS: usize = 4;

/// The shape of one convolution: `[batch, cin, h, w]` in, `[batch, cout, h, w]` out.
#[derive(Clone, Copy, Debug)]
struct Geometry {
    batch: usize,
    cin: usize,
    cout: usize,
    h: usize,
    w: usize,
    /// Circular padding along the angle (`w`) axis; zero padding otherwise.
    circular: bool,
}

impl Geometry {
    fn plane(&self) -> usize {
        self.h * self.w
    }

    /// Blocks of whole rows `(image, first row, end row)` whose patch matrix holds about
    /// `floats` values (at least one row).
    fn blocks(&self, floats: usize) -> Vec<(usize, usize, usize)> {
        let rows = (floats / (9 * self.cin * self.w)).clamp(1, self.h);
        (0..self.batch).flat_map(|b| (0..self.h).step_by(rows).map(move |y| (b, y, (y + rows).min(self.h)))).collect()
    }
}

/// The 3 × 3 patches of rows `y0..y1` of one image `x` (`[C, H, W]`) into `p`
/// (`[C · 9, (y1 - y0) · W]`, row `c · 9 + ky · 3 + kx`: PyTorch's weight order).
fn gather_patches(x: &[f32], g: &Geometry, y0: usize, y1: usize, p: &mut [f32]) {
    let (h, w) = (g.h, g.w);
    let n = (y1 - y0) * w;
    let edge = |s: &[f32], i: usize| if g.circular { s[i] } else { 0.0 };
    for (c, plane) in x.chunks_exact(h * w).enumerate() {
        for k in 0..9 {
            let (ky, kx) = (k / 3, k % 3);
            let row = &mut p[(c * 9 + k) * n..][..n];
            for (y, d) in (y0..y1).zip(row.chunks_exact_mut(w)) {
                // source row y + ky - 1, zero outside the image
                if y + ky == 0 || y + ky > h {
                    d.fill(0.0);
                    continue;
                }
                let s = &plane[(y + ky - 1) * w..][..w];
                match kx {
                    0 => {
                        d[0] = edge(s, w - 1);
                        d[1..].copy_from_slice(&s[..w - 1]);
                    }
                    1 => d.copy_from_slice(s),
                    _ => {
                        d[..w - 1].copy_from_slice(&s[1..]);
                        d[w - 1] = edge(s, 0);
                    }
                }
            }
        }
    }
}

thread_local! {
    /// Each thread's patch matrix, reused between blocks and calls (every element is written
    /// before it is read).
    static PATCHES: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Run `f` on the thread's patch matrix of `len` floats.
fn with_patches<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    PATCHES.with(|p| {
        let mut p = p.borrow_mut();
        if p.len() < len {
            p.resize(len, 0.0);
        }
        f(&mut p[..len])
    })
}

/// Run `f(task, parallelism)` for every task: the tasks in parallel when there are enough of
/// them to keep every thread busy, otherwise one after the other with `gemm` itself parallel.
fn run_tasks(tasks: usize, f: impl Fn(usize, Parallelism) + Sync) {
    let threads = rayon::current_num_threads();
    if threads > 1 && tasks >= 2 * threads {
        (0..tasks).into_par_iter().for_each(|t| f(t, Parallelism::None));
    } else {
        let par = if threads > 1 { Parallelism::Rayon(threads) } else { Parallelism::None };
        (0..tasks).for_each(|t| f(t, par));
    }
}

/// A pointer that tasks writing disjoint parts of one buffer may share.
#[derive(Clone, Copy)]
struct SharedMut(*mut f32);
// SAFETY: only used by `forward`, whose tasks write disjoint rows of the output.
unsafe impl Send for SharedMut {}
// SAFETY: as for `Send`: no two tasks touch the same element through it.
unsafe impl Sync for SharedMut {}

impl SharedMut {
    fn at(self, offset: usize) -> *mut f32 {
        self.0.wrapping_add(offset)
    }
}

/// The convolution of `x` (`[B, C_in, H, W]`) with `weight` (`[C_out, C_in, 3, 3]`) plus `bias`:
/// `[B, C_out, H, W]`.
fn forward(x: &[f32], g: &Geometry, weight: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let (hw, k) = (g.plane(), 9 * g.cin);
    assert_eq!(x.len(), g.batch * g.cin * hw, "convolution input");
    assert_eq!(weight.len(), g.cout * k, "convolution weight");
    // a bias per output channel: with one missing, its rows would be read before being written
    assert!(bias.is_none_or(|b| b.len() == g.cout), "convolution bias");
    let blocks = g.blocks(BLOCK_FLOATS);
    let fill = |out: &mut [MaybeUninit<f32>]| {
        let dst = SharedMut(out.as_mut_ptr().cast::<f32>());
        run_tasks(blocks.len(), |t, par| {
            let (b, y0, y1) = blocks[t];
            let (n, at) = ((y1 - y0) * g.w, b * g.cout * hw + y0 * g.w);
            if let Some(bias) = bias {
                for (o, &v) in bias.iter().enumerate() {
                    // SAFETY: out[b, o, y0..y1, :] lies inside `out`, and no other task writes it.
                    let row =
                        unsafe { std::slice::from_raw_parts_mut(dst.at(at + o * hw).cast::<MaybeUninit<f32>>(), n) };
                    row.fill(MaybeUninit::new(v));
                }
            }
            with_patches(k * n, |p| {
                gather_patches(&x[b * g.cin * hw..][..g.cin * hw], g, y0, y1, p);
                // SAFETY: out[b, :, y0..y1, :] (C_out rows of n values at stride H·W) lies inside
                // `out`, and no other task writes it; it is read only after the bias is written
                // there; lhs and rhs are read within their lengths.
                unsafe {
                    matmul(
                        Strided(dst.at(at), 1, hw),
                        bias.is_some(),
                        Strided(weight.as_ptr(), 1, k),
                        Strided(p.as_ptr(), 1, n),
                        [g.cout, n, k],
                        par,
                    )
                }
            })
        })
    };
    // SAFETY: the blocks cover every row of every image, and each block's product writes all
    // C_out planes of its rows.
    unsafe { written(g.batch * g.cout * hw, fill) }
}

/// The gradient of [`forward`] with respect to its input, from the output gradient `dy`: the
/// convolution of `dy` with `weight` flipped in both axes and its channel axes swapped.
fn input_grad(dy: &[f32], g: &Geometry, weight: &[f32]) -> Vec<f32> {
    let mut flipped = vec![0.0; weight.len()];
    for o in 0..g.cout {
        for c in 0..g.cin {
            for k in 0..9 {
                flipped[(c * g.cout + o) * 9 + 8 - k] = weight[(o * g.cin + c) * 9 + k];
            }
        }
    }
    let adjoint = Geometry { cin: g.cout, cout: g.cin, ..*g };
    forward(dy, &adjoint, &flipped, None)
}

/// The gradient of [`forward`] with respect to its weight, `[C_out, C_in · 9]`: the sum over
/// blocks of `dy[block] · patches[block]ᵀ`, in [`WEIGHT_GRAD_PARTS`] fixed partial sums.
fn weight_grad(x: &[f32], g: &Geometry, dy: &[f32]) -> Vec<f32> {
    let (hw, k) = (g.plane(), 9 * g.cin);
    let blocks = g.blocks(WEIGHT_GRAD_BLOCK_FLOATS);
    let parts = WEIGHT_GRAD_PARTS.min(blocks.len());
    let per_part = blocks.len().div_ceil(parts);
    let part_sum = |part: usize, par: Parallelism| {
        let mut acc = vec![0.0f32; g.cout * k];
        for (i, &(b, y0, y1)) in blocks.iter().enumerate().skip(part * per_part).take(per_part) {
            let n = (y1 - y0) * g.w;
            with_patches(k * n, |p| {
                gather_patches(&x[b * g.cin * hw..][..g.cin * hw], g, y0, y1, p);
                let dy = &dy[b * g.cout * hw + y0 * g.w..];
                // SAFETY: acc is [C_out, k]; dy's rows (n values at stride H·W) and the
                // patches' transpose (n × k, column stride n) are read within their lengths.
                unsafe {
                    matmul(
                        Strided(acc.as_mut_ptr(), 1, k),
                        i > part * per_part,
                        Strided(dy.as_ptr(), 1, hw),
                        Strided(p.as_ptr(), n, 1),
                        [g.cout, k, n],
                        par,
                    )
                }
            });
        }
        acc
    };
    let threads = rayon::current_num_threads();
    let sums: Vec<Vec<f32>> = if threads > 1 && parts >= threads {
        (0..parts).into_par_iter().map(|i| part_sum(i, Parallelism::None)).collect()
    } else {
        (0..parts).map(|i| part_sum(i, Parallelism::Rayon(threads))).collect()
    };
    add_in_order(sums)
}

/// The gradient of [`forward`] with respect to its bias: `dy` summed over images and cells.
fn bias_grad(dy: &[f32], g: &Geometry) -> Vec<f32> {
    let hw = g.plane();
    (0..g.cout)
        .into_par_iter()
        .map(|o| {
            let plane = |b: usize| &dy[(b * g.cout + o) * hw..][..hw];
            (0..g.batch).map(|b| sum_pairs(plane(b), plane(b), |v, _| (v as f64, 0.0)).0).sum::<f64>() as f32
        })
        .collect()
}

fn geometry(x: &FlexTensor, weight: &FlexTensor, circular: bool) -> Geometry {
    let (xs, ws) = (x.layout().shape(), weight.layout().shape());
    let (&[batch, cin, h, w], &[cout, wcin, 3, 3]) = (&xs[..], &ws[..]) else {
        panic!("3x3 convolution of {xs:?} with {ws:?}")
    };
    assert_eq!(cin, wcin, "3x3 convolution: input channels");
    Geometry { batch, cin, cout, h, w, circular }
}

/// The backend operation. Implemented for `flex` and its autodiff wrapper; calling it on
/// another backend panics, so use [`conv3x3`], which falls back to Burn's convolution.
#[backend_extension(Flex, Autodiff)]
pub trait Conv3x3Backend: Backend {
    /// `x` `[B, C_in, H, W]`, `weight` `[C_out, C_in, 3, 3]`, `bias` `[C_out]`.
    fn padded_conv3x3(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        circular: bool,
    ) -> FloatTensor<Self>;
}

impl Conv3x3Backend for Flex {
    fn padded_conv3x3(x: FlexTensor, weight: FlexTensor, bias: FlexTensor, circular: bool) -> FlexTensor {
        let g = geometry(&x, &weight, circular);
        tensor(forward(&values(&x), &g, &values(&weight), Some(&values(&bias))), [g.batch, g.cout, g.h, g.w])
    }
}

/// The backward step: the three gradients of [`forward`].
#[derive(Debug)]
struct Conv3x3Grad;

impl Backward<Flex, 3> for Conv3x3Grad {
    type State = (burn::backend::autodiff::NodeId, burn::backend::autodiff::NodeId, bool);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let dy: FlexTensor = grads.consume::<Flex>(&ops.node);
        let (x_id, w_id, circular) = ops.state;
        let x: FlexTensor = checkpointer.retrieve_node_output(x_id);
        let weight: FlexTensor = checkpointer.retrieve_node_output(w_id);
        let g = geometry(&x, &weight, circular);
        let dy = values(&dy);
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, tensor(input_grad(&dy, &g, &values(&weight)), [g.batch, g.cin, g.h, g.w]));
        }
        if let Some(node) = node_w {
            grads.register::<Flex>(node.id, tensor(weight_grad(&values(&x), &g, &dy), [g.cout, g.cin, 3, 3]));
        }
        if let Some(node) = node_b {
            grads.register::<Flex>(node.id, tensor(bias_grad(&dy, &g), [g.cout]));
        }
    }
}

impl<C: CheckpointStrategy> Conv3x3Backend for Autodiff<Flex, C> {
    fn padded_conv3x3(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        circular: bool,
    ) -> FloatTensor<Self> {
        match Conv3x3Grad.prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let state = (prep.checkpoint(&x), prep.checkpoint(&weight), circular);
                let out =
                    Flex::padded_conv3x3(x.into_primitive(), weight.into_primitive(), bias.into_primitive(), circular);
                prep.finish(state, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::padded_conv3x3(
                x.into_primitive(),
                weight.into_primitive(),
                bias.into_primitive(),
                circular,
            )),
        }
    }
}

/// The 3 × 3 convolution of `x` `[B, C_in, H, W]` with `weight` `[C_out, C_in, 3, 3]` and
/// `bias`, zero-padded along H and circularly (`circular`) or zero-padded along W, to
/// `[B, C_out, H, W]`. On `flex` (with or without autodiff) the operation of this module; on
/// other backends Burn's `conv2d` of the explicitly padded input, in pieces where its gradients
/// would reduce over too many positions ([`super::chunked::conv3x3`]).
pub fn conv3x3(x: Tensor<4>, weight: Tensor<4>, bias: Tensor<1>, circular: bool) -> Tensor<4> {
    if is_flex(&x.device()) {
        let out = <Dispatch as Conv3x3Backend>::padded_conv3x3(
            x.into_dispatch(),
            weight.into_dispatch(),
            bias.into_dispatch(),
            circular,
        );
        return Tensor::from_dispatch(out);
    }
    let x = if circular { circular_pad(x) } else { pad_cols(x) };
    super::chunked::conv3x3(x, weight, bias, super::chunked::MAX_REDUCED)
}

/// Pad the angle axis (the last) by one column on each side, circularly.
fn circular_pad(x: Tensor<4>) -> Tensor<4> {
    let w = x.dims()[3];
    Tensor::cat(vec![x.clone().narrow(3, w - 1, 1), x.clone(), x.narrow(3, 0, 1)], 3)
}

/// Pad the last axis by one zero column on each side.
fn pad_cols(x: Tensor<4>) -> Tensor<4> {
    let [b, c, h, _] = x.dims();
    let z = Tensor::<4>::zeros([b, c, h, 1], &x.device());
    Tensor::cat(vec![z.clone(), x, z], 3)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The convolution by its definition, in float64.
    fn direct(x: &[f32], g: &Geometry, weight: &[f32], bias: &[f32]) -> Vec<f64> {
        let (h, w) = (g.h as isize, g.w as isize);
        let mut out = vec![0.0; g.batch * g.cout * g.plane()];
        for b in 0..g.batch {
            for o in 0..g.cout {
                for y in 0..h {
                    for xx in 0..w {
                        let mut s = bias[o] as f64;
                        for c in 0..g.cin {
                            for k in 0..9 {
                                let (yy, mut xs) = (y + k as isize / 3 - 1, xx + k as isize % 3 - 1);
                                if g.circular {
                                    xs = xs.rem_euclid(w);
                                }
                                if yy < 0 || yy >= h || xs < 0 || xs >= w {
                                    continue;
                                }
                                let xi = ((b * g.cin + c) as isize * h + yy) * w + xs;
                                s += weight[(o * g.cin + c) * 9 + k] as f64 * x[xi as usize] as f64;
                            }
                        }
                        out[((b * g.cout + o) * g.h + y as usize) * g.w + xx as usize] = s;
                    }
                }
            }
        }
        out
    }

    fn noise(n: usize, seed: u64) -> Vec<f32> {
        let mut r = crate::util::rng::Rng::new(seed);
        (0..n).map(|_| r.unit() as f32 * 2.0 - 1.0).collect()
    }

    fn close(a: &[f32], b: &[f64], tol: f64) {
        assert_eq!(a.len(), b.len());
        for (i, (&a, &b)) in a.iter().zip(b).enumerate() {
            assert!((a as f64 - b).abs() <= tol * (1.0 + b.abs()), "element {i}: {a} vs {b}");
        }
    }

    #[test]
    fn forward_and_gradients_match_the_definition() {
        for (circular, h, w) in [(true, 7, 5), (false, 4, 6), (true, 3, 1)] {
            let g = Geometry { batch: 2, cin: 3, cout: 4, h, w, circular };
            let x = noise(g.batch * g.cin * g.plane(), 1);
            let weight = noise(g.cout * g.cin * 9, 2);
            let bias = noise(g.cout, 3);
            close(&forward(&x, &g, &weight, Some(&bias)), &direct(&x, &g, &weight, &bias), 1e-5);
            // <dy, conv(x)> is linear in x, weight and bias: each gradient is the adjoint
            let dy = noise(g.batch * g.cout * g.plane(), 4);
            let dot = |x: &[f32], weight: &[f32], bias: &[f32]| -> f64 {
                direct(x, &g, weight, bias).iter().zip(&dy).map(|(a, &b)| a * b as f64).sum()
            };
            let zero_b = vec![0.0; g.cout];
            let dx = input_grad(&dy, &g, &weight);
            let dw = weight_grad(&x, &g, &dy);
            let db = bias_grad(&dy, &g);
            for i in 0..x.len() {
                let mut e = vec![0.0; x.len()];
                e[i] = 1.0;
                close(&dx[i..=i], &[dot(&e, &weight, &zero_b)], 1e-5);
            }
            for i in 0..weight.len() {
                let mut e = vec![0.0; weight.len()];
                e[i] = 1.0;
                close(&dw[i..=i], &[dot(&x, &e, &zero_b)], 1e-5);
            }
            for i in 0..g.cout {
                let mut e = vec![0.0; g.cout];
                e[i] = 1.0;
                close(&db[i..=i], &[dot(&vec![0.0; x.len()], &weight, &e)], 1e-5);
            }
        }
    }

    #[test]
    fn blocks_cover_every_row_once() {
        let g = Geometry { batch: 2, cin: 512, cout: 512, h: 30, w: 22, circular: true };
        for floats in [1, BLOCK_FLOATS, WEIGHT_GRAD_BLOCK_FLOATS, usize::MAX / 2] {
            let blocks = g.blocks(floats);
            for b in 0..2 {
                let rows: Vec<usize> = blocks.iter().filter(|t| t.0 == b).flat_map(|&(_, y0, y1)| y0..y1).collect();
                assert_eq!(rows, (0..30).collect::<Vec<_>>());
            }
        }
    }
}
