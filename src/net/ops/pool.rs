//! The encoder's 2 × 2 max-pooling (stride 2, odd trailing rows and columns dropped, as
//! PyTorch's `MaxPool2d(2)`) as one backend operation with its own backward pass, for the CPU
//! (`flex`) backend: the forward pass keeps each window's winner (the first maximum in row-major
//! order, as PyTorch), the backward pass sends each output gradient to it.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::nn::pool::MaxPool2d;
use burn::prelude::*;
use rayon::prelude::*;

use super::{is_flex, tensor, values};

/// `[B, C, H, W]` to `[B, C, H / 2, W / 2]` and each output's winner (0..4: row-major in its
/// window).
fn forward(x: &[f32], [b, c, h, w]: [usize; 4]) -> (Vec<f32>, Vec<u8>) {
    let (ho, wo) = (h / 2, w / 2);
    let mut y = vec![0f32; b * c * ho * wo];
    let mut win = vec![0u8; y.len()];
    y.par_chunks_mut(ho * wo).zip(win.par_chunks_mut(ho * wo)).zip(x.par_chunks(h * w)).for_each(|((y, win), x)| {
        for i in 0..ho {
            let (r0, r1) = (&x[2 * i * w..][..w], &x[(2 * i + 1) * w..][..w]);
            for j in 0..wo {
                let v = [r0[2 * j], r0[2 * j + 1], r1[2 * j], r1[2 * j + 1]];
                let mut k = 0;
                for (n, &vn) in v.iter().enumerate().skip(1) {
                    if vn > v[k] || vn.is_nan() {
                        k = n;
                    }
                }
                y[i * wo + j] = v[k];
                win[i * wo + j] = k as u8;
            }
        }
    });
    (y, win)
}

/// The input gradient `[B, C, H, W]` from the output gradient `dy` and the winners.
fn backward(dy: &[f32], win: &[u8], [b, c, h, w]: [usize; 4]) -> Vec<f32> {
    let (ho, wo) = (h / 2, w / 2);
    let mut dx = vec![0f32; b * c * h * w];
    dx.par_chunks_mut(h * w).zip(dy.par_chunks(ho * wo)).zip(win.par_chunks(ho * wo)).for_each(|((dx, dy), win)| {
        for i in 0..ho {
            for j in 0..wo {
                let k = win[i * wo + j] as usize;
                dx[(2 * i + k / 2) * w + 2 * j + k % 2] = dy[i * wo + j];
            }
        }
    });
    dx
}

fn dims(x: &FlexTensor) -> [usize; 4] {
    let s = x.layout().shape();
    let &[b, c, h, w] = &s[..] else { panic!("2x2 max-pooling of a {s:?} tensor") };
    [b, c, h, w]
}

/// The backend operation. Implemented for `flex` and its autodiff wrapper; use
/// [`max_pool2x2`], which falls back to Burn's layer elsewhere.
#[backend_extension(Flex, Autodiff)]
pub trait MaxPoolBackend: Backend {
    /// `x` `[B, C, H, W]` to `[B, C, H / 2, W / 2]`.
    fn max_pool2x2(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

fn flex_forward(x: &FlexTensor) -> (FlexTensor, Vec<u8>) {
    let d @ [b, c, h, w] = dims(x);
    let (y, win) = forward(&values(x), d);
    (tensor(y, [b, c, h / 2, w / 2]), win)
}

impl MaxPoolBackend for Flex {
    fn max_pool2x2(x: FlexTensor) -> FlexTensor {
        flex_forward(&x).0
    }
}

/// The backward step.
#[derive(Debug)]
struct MaxPoolGrad;

impl Backward<Flex, 1> for MaxPoolGrad {
    /// The input's shape and the winners.
    type State = ([usize; 4], Vec<u8>);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let dy: FlexTensor = grads.consume::<Flex>(&ops.node);
        let (d, win) = ops.state;
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, tensor(backward(&values(&dy), &win, d), d));
        }
    }
}

impl<C: CheckpointStrategy> MaxPoolBackend for Autodiff<Flex, C> {
    fn max_pool2x2(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let (y, win) = flex_forward(x.primitive());
        match MaxPoolGrad.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((dims(x.primitive()), win), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// `pool` (a 2 x 2, stride 2 max-pooling) applied to `x`: one backend operation on `flex`,
/// Burn's layer elsewhere.
pub fn max_pool2x2(pool: &MaxPool2d, x: Tensor<4>) -> Tensor<4> {
    if !is_flex(&x.device()) {
        return pool.forward(x);
    }
    Tensor::from_dispatch(<Dispatch as MaxPoolBackend>::max_pool2x2(x.into_dispatch()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn winners_and_gradients() {
        // one 3 x 5 plane: the last row and column are dropped; ties go to the first maximum
        let x = [1.0, 5.0, 2.0, 2.0, 9.0, 3.0, 4.0, 2.0, 0.0, 9.0, 7.0, 7.0, 7.0, 7.0, 7.0];
        let (y, win) = forward(&x, [1, 1, 3, 5]);
        assert_eq!(y, vec![5.0, 2.0]);
        assert_eq!(win, vec![1, 0]);
        let dx = backward(&[10.0, 20.0], &win, [1, 1, 3, 5]);
        let mut want = vec![0.0; 15];
        want[1] = 10.0;
        want[2] = 20.0;
        assert_eq!(dx, want);
    }
}
