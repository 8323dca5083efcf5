//! A linear layer over rows, `[N, in] · [in, out] + bias`, as one backend operation with its
//! own backward pass, for the CPU (`flex`) backend: the LiDAR branch's per-point layers, whose
//! `N` is every point of the batch (about 245 000 at batch 2).
//!
//! Each of the three products is one `gemm` call over the whole matrices; the weight gradient
//! `xᵀ · dy` sums over the rows in `WEIGHT_GRAD_PARTS` fixed blocks (added in order), so its
//! rounding does not depend on the number of threads. Burn's layer allocates (and copies) its
//! output twice and adds the bias in a pass of its own; for the reference configuration's
//! training step this op saved about 0.1 s of 4 (`scripts/bench-train`, noisy).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::NodeId;
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::nn::Linear;
use burn::prelude::*;
use gemm::Parallelism;
use rayon::prelude::*;

use super::{add_in_order, is_flex, matmul, tensor, values, written, Strided};

/// The weight and bias gradients are summed over this many fixed blocks of rows.
const WEIGHT_GRAD_PARTS: usize = 4;

/// `dst (+)= a · b` for row-major `dst` `m × n`; `a` is `m × k` (`a_t`: stored `k × m`), `b`
/// is `k × n` (`b_t`: stored `n × k`).
#[allow(clippy::too_many_arguments)]
fn product(
    dst: &mut [f32],
    accumulate: bool,
    a: &[f32],
    a_t: bool,
    b: &[f32],
    b_t: bool,
    [m, n, k]: [usize; 3],
    par: Parallelism,
) {
    assert!(dst.len() == m * n && a.len() == m * k && b.len() == k * n, "linear: product sizes");
    // (column stride, row stride) of each operand
    let (a_cs, a_rs) = if a_t { (m, 1) } else { (1, k) };
    let (b_cs, b_rs) = if b_t { (k, 1) } else { (1, n) };
    // SAFETY: every index (i, j, l) < (m, n, k) reached through these strides lies inside the
    // slice whose length was checked above.
    unsafe {
        matmul(
            Strided(dst.as_mut_ptr(), 1, n),
            accumulate,
            Strided(a.as_ptr(), a_cs, a_rs),
            Strided(b.as_ptr(), b_cs, b_rs),
            [m, n, k],
            par,
        )
    }
}

fn parallelism() -> Parallelism {
    match rayon::current_num_threads() {
        1 => Parallelism::None,
        t => Parallelism::Rayon(t),
    }
}

/// `x · weight + bias`: `[N, out]`.
///
/// # Panics
/// If the sizes of `x` (`N × in`), `weight` (`in × out`) or `bias` (`out`) disagree.
fn forward(x: &[f32], weight: &[f32], bias: &[f32], [rows, din, dout]: [usize; 3]) -> Vec<f32> {
    assert!(
        x.len() == rows * din && weight.len() == din * dout && bias.len() == dout,
        "linear layer: {} inputs, {} weights and {} biases for [{rows}, {din}] x [{din}, {dout}]",
        x.len(),
        weight.len(),
        bias.len()
    );
    // SAFETY: the rows of `dout` values cover the buffer, each written with one of the `dout`
    // biases (checked above), before the product accumulates into it.
    let mut y = unsafe {
        written(rows * dout, |y| {
            y.par_chunks_mut(dout).for_each(|r| r.iter_mut().zip(bias).for_each(|(y, &b)| _ = y.write(b)))
        })
    };
    product(&mut y, true, x, false, weight, false, [rows, dout, din], parallelism());
    y
}

/// `(dx, dweight, dbias)` from the input, the weight and the output gradient.
fn backward(x: &[f32], weight: &[f32], dy: &[f32], [rows, din, dout]: [usize; 3]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut dx = vec![0f32; rows * din];
    product(&mut dx, false, dy, false, weight, true, [rows, din, dout], parallelism());
    let per_part = rows.div_ceil(WEIGHT_GRAD_PARTS).max(1);
    let (dws, dbs): (Vec<Vec<f32>>, Vec<Vec<f64>>) = (0..rows.div_ceil(per_part))
        .into_par_iter()
        .map(|p| {
            let (r0, r1) = (p * per_part, ((p + 1) * per_part).min(rows));
            let mut dw = vec![0f32; din * dout];
            let (x, dy) = (&x[r0 * din..r1 * din], &dy[r0 * dout..r1 * dout]);
            product(&mut dw, false, x, true, dy, false, [din, dout, r1 - r0], Parallelism::None);
            let mut db = vec![0f64; dout];
            for r in dy.chunks_exact(dout) {
                db.iter_mut().zip(r).for_each(|(s, &v)| *s += v as f64);
            }
            (dw, db)
        })
        .unzip();
    (dx, add_in_order(dws), add_in_order(dbs).into_iter().map(|v| v as f32).collect())
}

fn dims(x: &FlexTensor, weight: &FlexTensor) -> [usize; 3] {
    let (xs, ws) = (x.layout().shape(), weight.layout().shape());
    let (&[rows, din], &[win, dout]) = (&xs[..], &ws[..]) else { panic!("linear layer of {xs:?} with {ws:?}") };
    assert_eq!(din, win, "linear layer: input features");
    [rows, din, dout]
}

/// The backend operation. Implemented for `flex` and its autodiff wrapper; use [`linear`],
/// which falls back to Burn's layer elsewhere.
#[backend_extension(Flex, Autodiff)]
pub trait LinearBackend: Backend {
    /// `x` `[N, in]`, `weight` `[in, out]` (Burn's layout), `bias` `[out]`.
    fn linear_rows(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self>;
}

impl LinearBackend for Flex {
    fn linear_rows(x: FlexTensor, weight: FlexTensor, bias: FlexTensor) -> FlexTensor {
        let d @ [rows, _, dout] = dims(&x, &weight);
        tensor(forward(&values(&x), &values(&weight), &values(&bias), d), [rows, dout])
    }
}

/// The backward step: the three gradients of [`forward`].
#[derive(Debug)]
struct LinearGrad;

impl Backward<Flex, 3> for LinearGrad {
    type State = (NodeId, NodeId);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let dy: FlexTensor = grads.consume::<Flex>(&ops.node);
        let (x_id, w_id) = ops.state;
        let x: FlexTensor = checkpointer.retrieve_node_output(x_id);
        let weight: FlexTensor = checkpointer.retrieve_node_output(w_id);
        let d @ [rows, din, dout] = dims(&x, &weight);
        let (dx, dw, db) = backward(&values(&x), &values(&weight), &values(&dy), d);
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, tensor(dx, [rows, din]));
        }
        if let Some(node) = node_w {
            grads.register::<Flex>(node.id, tensor(dw, [din, dout]));
        }
        if let Some(node) = node_b {
            grads.register::<Flex>(node.id, tensor(db, [dout]));
        }
    }
}

impl<C: CheckpointStrategy> LinearBackend for Autodiff<Flex, C> {
    fn linear_rows(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        match LinearGrad.prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let state = (prep.checkpoint(&x), prep.checkpoint(&weight));
                prep.finish(
                    state,
                    Flex::linear_rows(x.into_primitive(), weight.into_primitive(), bias.into_primitive()),
                )
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(Flex::linear_rows(x.into_primitive(), weight.into_primitive(), bias.into_primitive()))
            }
        }
    }
}

/// `layer` applied to the rows of `x` `[N, in]`: one backend operation on `flex`, Burn's layer
/// elsewhere (and for a layer without bias), on pieces of rows ([`super::chunked::linear`]).
pub fn linear(layer: &Linear, x: Tensor<2>) -> Tensor<2> {
    let Some(bias) = layer.bias.as_ref().filter(|_| is_flex(&x.device())) else {
        return super::chunked::linear(layer, x);
    };
    Tensor::from_dispatch(<Dispatch as LinearBackend>::linear_rows(
        x.into_dispatch(),
        layer.weight.val().into_dispatch(),
        bias.val().into_dispatch(),
    ))
}

#[cfg(test)]
mod tests {
    #[test]
    #[should_panic(expected = "biases")]
    fn a_bias_of_the_wrong_size_is_refused() {
        // 2 rows, 3 inputs, 4 outputs, and only 3 biases
        forward(&[0.0; 6], &[0.0; 12], &[0.0; 3], [2, 3, 4]);
    }

    use super::*;

    #[test]
    fn forward_and_gradients_match_the_definition() {
        let [rows, din, dout] = [9, 3, 2];
        let v = |n: usize, s: f32| (0..n).map(|i| ((i * 7 + 3) % 11) as f32 * s - 1.0).collect::<Vec<f32>>();
        let (x, w, b, dy) = (v(rows * din, 0.3), v(din * dout, 0.2), v(dout, 0.5), v(rows * dout, 0.1));
        let y = forward(&x, &w, &b, [rows, din, dout]);
        let (dx, dw, db) = backward(&x, &w, &dy, [rows, din, dout]);
        for r in 0..rows {
            for o in 0..dout {
                let want: f32 = b[o] + (0..din).map(|i| x[r * din + i] * w[i * dout + o]).sum::<f32>();
                assert!((y[r * dout + o] - want).abs() < 1e-5);
            }
            for i in 0..din {
                let want: f32 = (0..dout).map(|o| dy[r * dout + o] * w[i * dout + o]).sum();
                assert!((dx[r * din + i] - want).abs() < 1e-5);
            }
        }
        for i in 0..din {
            for o in 0..dout {
                let want: f32 = (0..rows).map(|r| x[r * din + i] * dy[r * dout + o]).sum();
                assert!((dw[i * dout + o] - want).abs() < 1e-5);
            }
        }
        for o in 0..dout {
            let want: f32 = (0..rows).map(|r| dy[r * dout + o]).sum();
            assert!((db[o] - want).abs() < 1e-5);
        }
    }
}
