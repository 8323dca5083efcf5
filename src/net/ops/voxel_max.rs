//! The LiDAR branch's max-pooling of point features per voxel (polar cell) as one backend
//! operation with its own backward pass, for the CPU (`flex`) backend: the forward pass keeps,
//! per voxel and channel, the winning point (the first maximum in point order), the backward
//! pass sends each output gradient to it. Burn's scatter-max backward is wrong for repeated
//! indices, and the fallback of [`voxel_max`] on other backends (winners found on the host, then
//! gathered) copies the point features twice and builds an index per output value.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::prelude::*;
use rayon::prelude::*;

use super::{is_flex, tensor, values};

/// `values` `[N, C]` to `[voxels, C]` and each output's winning point. The points are first
/// ordered by voxel (a stable counting sort, so each voxel sees its points in their order), then
/// each voxel reads its points' rows once.
fn forward(values: &[f32], c: usize, voxel_of_point: &[usize], voxels: usize) -> (Vec<f32>, Vec<u32>) {
    assert_eq!(values.len(), voxel_of_point.len() * c, "voxel max: one voxel per point");
    assert!(voxel_of_point.len() <= u32::MAX as usize, "voxel max: too many points");
    let mut start = vec![0usize; voxels + 1];
    for &v in voxel_of_point {
        start[v + 1] += 1;
    }
    for v in 0..voxels {
        start[v + 1] += start[v];
    }
    let mut next = start.clone();
    let mut order = vec![0u32; voxel_of_point.len()];
    for (p, &v) in voxel_of_point.iter().enumerate() {
        order[next[v]] = p as u32;
        next[v] += 1;
    }
    let (mut y, mut winners) = (vec![0f32; voxels * c], vec![0u32; voxels * c]);
    y.par_chunks_mut(c).zip(winners.par_chunks_mut(c)).enumerate().with_min_len(64).for_each(|(v, (best, win))| {
        let points = &order[start[v]..start[v + 1]];
        let (&first, rest) = points.split_first().unwrap_or_else(|| panic!("voxel max: voxel {v} has no point"));
        best.copy_from_slice(&values[first as usize * c..][..c]);
        win.fill(first);
        for &p in rest {
            // without branches: whether a point wins is data, not control flow
            for ((&x, b), w) in values[p as usize * c..][..c].iter().zip(best.iter_mut()).zip(win.iter_mut()) {
                let take = x > *b;
                *b = if take { x } else { *b };
                *w = if take { p } else { *w };
            }
        }
    });
    (y, winners)
}

/// The input gradient `[N, C]` from the output gradient `dy` `[voxels, C]` and the winners.
fn backward(dy: &[f32], winners: &[u32], c: usize, points: usize) -> Vec<f32> {
    let mut dx = vec![0f32; points * c];
    for (i, (&g, &p)) in dy.iter().zip(winners).enumerate() {
        dx[p as usize * c + i % c] = g;
    }
    dx
}

fn dims(x: &FlexTensor) -> [usize; 2] {
    let s = x.layout().shape();
    let &[n, c] = &s[..] else { panic!("voxel max of a {s:?} tensor") };
    [n, c]
}

/// The backend operation. Implemented for `flex` and its autodiff wrapper; use
/// [`voxel_max`], which falls back to Burn's operations elsewhere.
#[backend_extension(Flex, Autodiff)]
pub trait VoxelMaxBackend: Backend {
    /// `values` `[N, C]` to `[voxels, C]`: per voxel and channel, the maximum over the points
    /// `p` with `voxel_of_point[p]` equal to it.
    fn voxel_max(values: FloatTensor<Self>, voxel_of_point: &[usize], voxels: usize) -> FloatTensor<Self>;
}

fn flex_forward(x: &FlexTensor, voxel_of_point: &[usize], voxels: usize) -> (FlexTensor, Vec<u32>) {
    let [_, c] = dims(x);
    let (y, winners) = forward(&values(x), c, voxel_of_point, voxels);
    (tensor(y, [voxels, c]), winners)
}

impl VoxelMaxBackend for Flex {
    fn voxel_max(values: FlexTensor, voxel_of_point: &[usize], voxels: usize) -> FlexTensor {
        flex_forward(&values, voxel_of_point, voxels).0
    }
}

/// The backward step.
#[derive(Debug)]
struct VoxelMaxGrad;

impl Backward<Flex, 1> for VoxelMaxGrad {
    /// The input's shape and the winners.
    type State = ([usize; 2], Vec<u32>);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let dy: FlexTensor = grads.consume::<Flex>(&ops.node);
        let ([n, c], winners) = ops.state;
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, tensor(backward(&values(&dy), &winners, c, n), [n, c]));
        }
    }
}

impl<C: CheckpointStrategy> VoxelMaxBackend for Autodiff<Flex, C> {
    fn voxel_max(values: FloatTensor<Self>, voxel_of_point: &[usize], voxels: usize) -> FloatTensor<Self> {
        let (y, winners) = flex_forward(values.primitive(), voxel_of_point, voxels);
        match VoxelMaxGrad.prepare::<C>([values.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((dims(values.primitive()), winners), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// Max over the points of each voxel, per channel, with gradients only to the winning point
/// (the first one on ties, as `scatter_max` gives one argmax): one backend operation on `flex`
/// ([`VoxelMaxBackend`]). Elsewhere the winners are found on the host from the detached
/// values and gathered on the device, so the backward pass is a plain scatter of unique indices
/// (Burn's scatter-max backward is wrong for repeated indices), in pieces of at most
/// [`super::chunked::MAX_REDUCED`] ([`super::chunked::select`]).
pub fn voxel_max(values: Tensor<2>, voxel_of_point: &[usize], voxels: usize) -> Tensor<2> {
    if is_flex(&values.device()) {
        return Tensor::from_dispatch(<Dispatch as VoxelMaxBackend>::voxel_max(
            values.into_dispatch(),
            voxel_of_point,
            voxels,
        ));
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
    super::chunked::select(values.reshape([n * c]), &idx, super::chunked::MAX_REDUCED).reshape([voxels, c])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn winners_and_gradients() {
        // 4 points of 2 channels in voxels 1, 0, 1, 1; ties go to the first point
        let x = [1.0, 5.0, 2.0, -1.0, 3.0, 5.0, 0.0, 5.0];
        let (y, win) = forward(&x, 2, &[1, 0, 1, 1], 2);
        assert_eq!(y, vec![2.0, -1.0, 3.0, 5.0]);
        assert_eq!(win, vec![1, 1, 2, 0]);
        let dx = backward(&[10.0, 20.0, 30.0, 40.0], &win, 2, 4);
        assert_eq!(dx, vec![0.0, 40.0, 10.0, 20.0, 30.0, 0.0, 0.0, 0.0]);
    }
}
