//! A GPU backend (`--features wgpu` with `OPAL_DEVICE=wgpu`, the default, or `--features cuda`
//! with `OPAL_DEVICE=cuda`): the checks of the flex path on it, where every wrapper of
//! `opal::net::ops` takes Burn's own layers. `make test-gpu` runs them on the default wgpu
//! adapter, Mesa's software Vulkan (lavapipe) when no GPU is present; `scripts/gpu-check --cuda`
//! on CUDA.
//!
//! The tolerances are those of the flex path: they bound another float32 implementation of the
//! same layers (the reference's PyTorch against ours; flex's operations against Burn's generic
//! layers), which is what a Vulkan device is too. Its reductions run in other orders and other
//! tile sizes, never in another precision.
//!
//! On lavapipe (Mesa 22.3.6, Burn 0.22.1) long reductions and scatters are wrong: a sum along a
//! strided axis (the rows of `[N, 4]`, as a bias gradient takes it) from N = 65 535, one along
//! a contiguous axis at 65 535 and from 262 143 elements, `conv2d`'s weight gradient over 32 760
//! positions, an embedding's gradient from about 65 535 ids, a `select_assign` of 80 000 rows
//! and a `select`'s backward of 80 000 indices (`cargo run --example burn-long-sum` shows the
//! sums). The generic path therefore never reduces or scatters over more than 2^14 positions at
//! once (`opal::net::ops::chunked`); the tests after the model's check each of these against
//! flex and print what Burn's operations in one call give beside them.

use crate::generic_ops::{embed_matches_flex, losses_follow, resumed_steps};
use burn::prelude::Device;

/// The device under test and its name: `OPAL_DEVICE`'s, `wgpu` (the default in a build with
/// that feature) or `cuda`.
fn gpu_named() -> (Device, &'static str) {
    match std::env::var("OPAL_DEVICE").as_deref() {
        #[cfg(feature = "cuda")]
        Ok("cuda") => (Device::cuda(0), "cuda"),
        #[cfg(feature = "wgpu")]
        Ok("wgpu") | Err(_) => (Device::wgpu(burn::tensor::DeviceKind::DefaultDevice), "wgpu"),
        other => panic!("OPAL_DEVICE={other:?}: this build tests wgpu (--features wgpu) or cuda (--features cuda)"),
    }
}

fn gpu() -> Device {
    gpu_named().0
}

#[test]
fn descriptors_match_the_reference_on_the_gpu() {
    crate::model::descriptors_match_the_reference(&gpu());
}

/// The reference's batch loss with BatchNorm on running statistics (as evaluation runs) and on
/// batch statistics (as training runs), on the GPU against flex.
#[test]
fn batch_loss_in_both_batchnorm_modes_on_the_gpu_against_flex() {
    let mut bad = Vec::new();
    for bn_training in [false, true] {
        // batch statistics need an autodiff device (elsewhere BatchNorm takes the running ones)
        let loss = |d: &Device| {
            crate::model::reference_batch_loss(&d.clone().autodiff(), bn_training).1.into_scalar::<f32>() as f64
        };
        let (f, g) = (loss(&Device::flex()), loss(&gpu()));
        let rel = ((f - g) / f).abs();
        eprintln!("batch loss, BatchNorm training {bn_training}: flex {f:.7}, GPU {g:.7}, rel {rel:.1e}");
        if rel > crate::generic_ops::FIRST_LOSS_TOL {
            bad.push((bn_training, f, g));
        }
    }
    assert!(bad.is_empty(), "{bad:?}");
}

/// Two steps from the same checkpoint: the first loss is one forward pass, the second follows
/// one AdamW update.
#[test]
fn a_training_step_on_the_gpu_follows_flex() {
    losses_follow(&resumed_steps("flex", &Device::flex()), &resumed_steps("gpu", &gpu()), gpu_named().1);
}

/// Two AdamW steps of the reference configuration (480 x 360, full widths, BatchNorm on batch
/// statistics) on the GPU against flex: the gradient of every layer at the reference grid.
#[test]
fn two_training_steps_of_the_reference_configuration_on_the_gpu_follow_flex() {
    let losses = crate::model::reference_training_losses;
    losses_follow(&losses(&Device::flex()), &losses(&gpu()), gpu_named().1);
}

#[test]
fn opal_train_embed_runs_on_the_gpu() {
    let name = gpu_named().1;
    embed_matches_flex(&format!("{name}-embed"), &[("OPAL_DEVICE", name)], name);
}

#[test]
fn gradient_check_holds_on_the_gpu() {
    crate::model::gradient_check(&gpu());
}

/// Values in [-0.5, 0.5) drawn on the host, so that both devices get the same.
fn draws(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = opal::util::rng::Rng::new(seed);
    (0..n).map(|_| rng.unit() as f32 - 0.5).collect()
}

/// The relative L2 difference of `b` from `a`.
fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    let norm = |v: &mut dyn Iterator<Item = f64>| v.map(|x| x * x).sum::<f64>().sqrt();
    norm(&mut a.iter().zip(b).map(|(x, y)| (x - y) as f64)) / norm(&mut a.iter().map(|&x| x as f64))
}

fn host(t: burn::tensor::Tensor<4>) -> Vec<f32> {
    t.into_data().try_to_vec().unwrap()
}

/// The 3 × 3 convolution of the generic path (`opal::net::ops::chunked::conv3x3`) on the GPU
/// against flex, with its input, weight and bias gradients, for the first convolution of each
/// encoder (33 input channels in the LiDAR branch, 48 in the map branch) and a width of 32, on
/// the reference grid (480 x 360 from 362 padded columns; a batch of 2 is 345 600 output
/// positions, more than 2^18) and a small one. Burn's own `conv2d` weight gradient of the whole
/// batch is printed beside it: on lavapipe it is wrong at the reference grid.
#[test]
fn conv3x3_and_its_gradients_on_the_gpu_against_flex() {
    use burn::tensor::{Tensor, TensorData};
    use opal::net::ops::chunked::{conv3x3, MAX_REDUCED};
    let run = |c_in: usize, (h, w): (usize, usize), limit: usize, device: &Device| -> [Vec<f32>; 4] {
        let device = device.clone().autodiff();
        let x = Tensor::<4>::from_data(TensorData::new(draws(2 * c_in * h * w, 1), [2, c_in, h, w]), &device)
            .require_grad();
        let wt =
            Tensor::<4>::from_data(TensorData::new(draws(32 * c_in * 9, 2), [32, c_in, 3, 3]), &device).require_grad();
        let b = Tensor::<1>::from_data(TensorData::new(draws(32, 3), [32]), &device).require_grad();
        let g = Tensor::<4>::from_data(TensorData::new(draws(2 * 32 * h * (w - 2), 4), [2, 32, h, w - 2]), &device);
        let y = conv3x3(x.clone(), wt.clone(), b.clone(), limit);
        let grads = (y.clone() * g).sum().backward();
        let bias: Vec<f32> = b.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
        [host(y.inner()), host(x.grad(&grads).unwrap()), host(wt.grad(&grads).unwrap()), bias]
    };
    let mut bad = Vec::new();
    for c_in in [33, 48] {
        for size in [(24, 20), (480, 362)] {
            let f = run(c_in, size, usize::MAX, &Device::flex());
            let ours = run(c_in, size, MAX_REDUCED, &gpu());
            let whole = run(c_in, size, usize::MAX, &gpu());
            for (k, what) in ["output", "input gradient", "weight gradient", "bias gradient"].iter().enumerate() {
                let rel = rel_l2(&f[k], &ours[k]);
                eprintln!(
                    "conv 3x3, {c_in} input channels, {size:?}, {what}: relative L2 difference {rel:.1e} \
                     (Burn's conv2d of the whole batch: {:.1e})",
                    rel_l2(&f[k], &whole[k])
                );
                if rel > 1e-5 {
                    bad.push((c_in, size, *what, rel));
                }
            }
        }
    }
    assert!(bad.is_empty(), "{bad:?}");
}

/// Per-channel sums over one long axis, as BatchNorm's batch statistics take them
/// (`opal::net::ops::chunked::channel_sums`), on the GPU against flex, at lengths around 2^18 and
/// 2^20; Burn's own `sum_dim` of the whole axis is printed beside them (on lavapipe it keeps only
/// the first 2^18 values).
#[test]
fn long_reductions_on_the_gpu_against_flex() {
    use burn::tensor::{Tensor, TensorData};
    use opal::net::ops::chunked::{channel_sums, MAX_REDUCED};
    let mut bad = Vec::new();
    for n in
        [1_000usize, 1 << 15, 65_535, 65_536, 65_537, 100_000, (1 << 18) - 1, 1 << 18, (1 << 18) + 1, 345_600, 1 << 20]
    {
        let v = draws(4 * n, n as u64);
        let sums = |device: &Device| -> (Vec<f32>, Vec<f32>) {
            // [N, 4]: four channels of N values
            let t = Tensor::<2>::from_data(TensorData::new(v.clone(), [n, 4]), device);
            let ours = channel_sums(&t, MAX_REDUCED, |p| p).into_data().try_to_vec().unwrap();
            (ours, t.sum_dim(0).into_data().try_to_vec().unwrap())
        };
        let ((f, _), (ours, whole)) = (sums(&Device::flex()), sums(&gpu()));
        let rel = |a: &[f32]| f.iter().zip(a).map(|(x, y)| ((x - y) / x).abs()).fold(0.0f32, f32::max);
        eprintln!(
            "sums over {n}: relative difference {:.1e} (Burn's sum_dim of the whole axis: {:.1e})",
            rel(&ours),
            rel(&whole)
        );
        if rel(&ours) > 1e-4 {
            bad.push((n, rel(&ours)));
        }
    }
    assert!(bad.is_empty(), "{bad:?}");
}

/// BatchNorm with batch statistics and LeakyReLU (the generic path), and a linear layer, over
/// more positions than 2^18 (the LiDAR branch's points of a batch: `[N, C]`; an encoder stage:
/// `[B, C, H, W]`), with their gradients, on the GPU against flex's generic path.
#[test]
fn batch_norm_and_linear_over_long_batches_on_the_gpu_against_flex() {
    use burn::module::Param;
    use burn::nn::{BatchNormConfig, LinearConfig};
    use burn::tensor::{Tensor, TensorData};
    use opal::net::ops::chunked::{batch_norm_leaky, linear};
    let mut bad = Vec::new();
    let mut check = |what: &str, f: &[Vec<f32>], g: &[Vec<f32>]| {
        for (k, (a, b)) in f.iter().zip(g).enumerate() {
            let rel = rel_l2(a, b);
            eprintln!("{what}, output/gradient {k}: relative L2 difference {rel:.1e}");
            if rel > 1e-4 {
                bad.push((what.to_string(), k, rel));
            }
        }
    };
    let bn4 = |device: &Device| -> Vec<Vec<f32>> {
        let device = device.clone().autodiff();
        let dims = [2, 8, 480, 360];
        let n = dims.iter().product();
        let bn = BatchNormConfig::new(8).init(&device);
        let x = Tensor::<4>::from_data(TensorData::new(draws(n, 5), dims), &device).require_grad();
        let g = Tensor::<4>::from_data(TensorData::new(draws(n, 6), dims), &device);
        let y = batch_norm_leaky(&bn, x.clone(), 0.01, true);
        let grads = (y.clone() * g).sum().backward();
        let gamma: Vec<f32> = bn.gamma.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
        let beta: Vec<f32> = bn.beta.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
        let mean: Vec<f32> = bn.running_mean.value_sync().into_data().try_to_vec().unwrap();
        vec![host(y.inner()), host(x.grad(&grads).unwrap()), gamma, beta, mean]
    };
    check("BatchNorm [2, 8, 480, 360]", &bn4(&Device::flex()), &bn4(&gpu()));
    let points = |device: &Device| -> Vec<Vec<f32>> {
        let device = device.clone().autodiff();
        let n = (1 << 20) + 3;
        let bn = BatchNormConfig::new(8).init(&device);
        // the weights from the host: each backend draws its own initial ones
        let mut fc = LinearConfig::new(8, 16).init(&device);
        fc.weight = Param::from_tensor(Tensor::from_data(TensorData::new(draws(8 * 16, 9), [8, 16]), &device));
        fc.bias = Some(Param::from_tensor(Tensor::from_data(TensorData::new(draws(16, 10), [16]), &device)));
        let x = Tensor::<2>::from_data(TensorData::new(draws(8 * n, 7), [n, 8]), &device).require_grad();
        let g = Tensor::<2>::from_data(TensorData::new(draws(16 * n, 8), [n, 16]), &device);
        let y = linear(&fc, batch_norm_leaky(&bn, x.clone(), 0.0, true));
        let grads = (y.clone() * g).sum().backward();
        let v = |t: Tensor<2>| -> Vec<f32> { t.into_data().try_to_vec().unwrap() };
        let b: Vec<f32> = fc.bias.as_ref().unwrap().grad(&grads).unwrap().into_data().try_to_vec().unwrap();
        vec![v(y.inner()), v(x.grad(&grads).unwrap()), v(fc.weight.grad(&grads).unwrap()), b]
    };
    check("BatchNorm + linear over 2^20 + 3 points", &points(&Device::flex()), &points(&gpu()));
    assert!(bad.is_empty(), "{bad:?}");
}

/// The LiDAR branch's point operations over as many points as the reference's batch of two
/// scans: the max over each voxel's points (`opal::net::ops::voxel_max`, whose generic path
/// gathers the winners, so its backward pass scatters into every point) and the semantic
/// embedding of the labels (its weights' gradient adds up the points of each class), with their
/// gradients, on the GPU against flex.
#[test]
fn voxel_max_and_embedding_gradients_over_a_batch_of_points_on_the_gpu_against_flex() {
    use burn::module::Param;
    use burn::nn::EmbeddingConfig;
    use burn::tensor::{Int, Tensor, TensorData};
    let mut bad = Vec::new();
    // up to the points of two reference scans (about 120 000 each), a voxel per 8 points
    for n in [10_000usize, 40_000, 70_000, 250_000] {
        let (c, voxels) = (64usize, n / 8);
        let mut rng = opal::util::rng::Rng::new(12);
        let voxel_of_point: Vec<usize> =
            (0..n).map(|i| if i < voxels { i } else { rng.below(voxels as u64) as usize }).collect();
        let labels: Vec<i64> = (0..n).map(|_| rng.below(20) as i64).collect();
        let run = |device: &Device| -> Vec<Vec<f32>> {
            let device = device.clone().autodiff();
            let v = |t: Tensor<2>| -> Vec<f32> { t.into_data().try_to_vec().unwrap() };
            let x = Tensor::<2>::from_data(TensorData::new(draws(n * c, 13), [n, c]), &device).require_grad();
            let g = Tensor::<2>::from_data(TensorData::new(draws(voxels * c, 14), [voxels, c]), &device);
            let y = opal::net::ops::voxel_max::voxel_max(x.clone(), &voxel_of_point, voxels);
            let dx = (y.clone() * g).sum().backward();
            let mut emb = EmbeddingConfig::new(32, 16).init(&device);
            emb.weight = Param::from_tensor(Tensor::from_data(TensorData::new(draws(32 * 16, 15), [32, 16]), &device));
            let ids = Tensor::<2, Int>::from_data(TensorData::new(labels.clone(), [n, 1]), &device);
            let ge = Tensor::<3>::from_data(TensorData::new(draws(n * 16, 16), [n, 1, 16]), &device);
            let de = (opal::net::ops::embedding(&emb, ids.clone()) * ge.clone()).sum().backward();
            // Burn's embedding in one call, for comparison
            let whole = (emb.forward(ids) * ge).sum().backward();
            let grad = |g| v(emb.weight.grad(g).unwrap());
            vec![v(y.inner()), v(x.grad(&dx).unwrap()), grad(&de), grad(&whole)]
        };
        let (f, ours) = (run(&Device::flex()), run(&gpu()));
        let whole = rel_l2(&f[3], &ours[3]);
        for (k, what) in ["voxel max", "its input gradient", "the embedding's weight gradient"].iter().enumerate() {
            let rel = rel_l2(&f[k], &ours[k]);
            let beside = if k == 2 { format!(" (Burn's embedding in one call: {whole:.1e})") } else { String::new() };
            eprintln!("{n} points: {what}: relative L2 difference {rel:.1e}{beside}");
            if rel > 1e-5 {
                bad.push((n, *what, rel));
            }
        }
    }
    assert!(bad.is_empty(), "{bad:?}");
}

/// The map branch's class embeddings as it computes them (`MapEmbedding::polar`): a table
/// `[16, rows]` times each tile's class weights `[rows, cells]` on the reference grid, whose
/// gradient of the table sums over every cell of the batch in one product, on the GPU against
/// flex.
#[test]
fn the_map_tables_product_and_its_gradient_on_the_gpu_against_flex() {
    use burn::tensor::{Tensor, TensorData};
    let (rows, cells) = (12usize, 480 * 360);
    let mut bad = Vec::new();
    for b in [1usize, 2, 4] {
        let run = |device: &Device| -> [Vec<f32>; 2] {
            let device = device.clone().autodiff();
            let t = Tensor::<2>::from_data(TensorData::new(draws(rows * 16, 17), [rows, 16]), &device).require_grad();
            let a = Tensor::<3>::from_data(TensorData::new(draws(b * rows * cells, 18), [b, rows, cells]), &device);
            let g = Tensor::<3>::from_data(TensorData::new(draws(b * 16 * cells, 19), [b, 16, cells]), &device);
            let y = t.clone().transpose().unsqueeze_dim::<3>(0).matmul(a);
            let grads = (y.clone() * g).sum().backward();
            let v = |t: Tensor<3>| -> Vec<f32> { t.into_data().try_to_vec().unwrap() };
            [v(y.inner()), t.grad(&grads).unwrap().into_data().try_to_vec().unwrap()]
        };
        let (f, ours) = (run(&Device::flex()), run(&gpu()));
        for (k, what) in ["product", "table gradient"].iter().enumerate() {
            let rel = rel_l2(&f[k], &ours[k]);
            eprintln!("map table product, batch {b} ({} cells): {what}: relative L2 difference {rel:.1e}", b * cells);
            // float32 sums of up to 700 000 products in another order: about 1e-5 apart
            if rel > 1e-4 {
                bad.push((b, *what, rel));
            }
        }
    }
    assert!(bad.is_empty(), "{bad:?}");
}

/// The LiDAR branch's scatter of its voxel features into the dense grid
/// (`LidarInput::forward`: one row per voxel, `opal::net::ops::assign_rows`), for as many
/// voxels as batches of 2 and 4 scans give, with the gradient of the features, on the GPU against flex.
#[test]
fn the_voxels_scatter_into_the_grid_on_the_gpu_against_flex() {
    use burn::tensor::{IndexingUpdateOp, Int, Tensor, TensorData};
    let mut bad = Vec::new();
    for batch in [2usize, 4] {
        let (cells, c) = (batch * 480 * 360, 32usize);
        let voxels = batch * 20_000;
        // distinct cells, spread over the grid
        let idx: Vec<i64> = (0..voxels).map(|i| ((i * 7919) % cells) as i64).collect();
        let run = |device: &Device| -> [Vec<f32>; 3] {
            let device = device.clone().autodiff();
            let v = Tensor::<2>::from_data(TensorData::new(draws(voxels * c, 20), [voxels, c]), &device).require_grad();
            let g = Tensor::<2>::from_data(TensorData::new(draws(cells * c, 21), [cells, c]), &device);
            let zeros = || Tensor::<2>::zeros([cells, c], &device);
            let dense = opal::net::ops::assign_rows(zeros(), &idx, v.clone());
            let grads = (dense.clone() * g).sum().backward();
            let h = |t: Tensor<2>| -> Vec<f32> { t.into_data().try_to_vec().unwrap() };
            // Burn's select_assign in one call, for comparison
            let i = Tensor::<1, Int>::from_data(TensorData::new(idx.clone(), [voxels]), &device);
            let whole = zeros().select_assign(0, i, v.clone(), IndexingUpdateOp::Assign);
            [h(dense.inner()), h(v.grad(&grads).unwrap()), h(whole.inner())]
        };
        let (f, ours) = (run(&Device::flex()), run(&gpu()));
        let whole = rel_l2(&f[0], &ours[2]);
        for (k, what) in ["grid", "features' gradient"].iter().enumerate() {
            let rel = rel_l2(&f[k], &ours[k]);
            let beside =
                if k == 0 { format!(" (Burn's select_assign in one call: {whole:.1e})") } else { String::new() };
            eprintln!(
                "{voxels} voxels into the grid of {batch} scans: {what}: relative L2 difference {rel:.1e}{beside}"
            );
            if rel > 1e-6 {
                bad.push((batch, *what, rel));
            }
        }
    }
    assert!(bad.is_empty(), "{bad:?}");
}
