//! The wgpu backend (`--features wgpu`, `OPAL_DEVICE=wgpu`): the checks of the flex path on
//! the default wgpu adapter, where every wrapper of `opal::net::ops` takes Burn's own layers.
//! `make test-gpu` runs them on Mesa's software Vulkan (lavapipe) when no GPU is present.
//!
//! The tolerances are those of the flex path: they bound another float32 implementation of the
//! same layers (the reference's PyTorch against ours; flex's operations against Burn's generic
//! layers), which is what a Vulkan device is too. Its reductions run in other orders and other
//! tile sizes, never in another precision.
//!
//! On lavapipe (Mesa 22.3.6, Burn 0.22.1) the last three tests fail, for one cause: a sum or mean
//! along an axis of more than 2^18 elements keeps only the first 2^18, so a convolution's weight
//! gradient over more output positions than that (the reference grid from a batch of 2) is
//! wrong. They are the checks a hardware Vulkan driver is to pass.

use crate::generic_ops::{embed_matches_flex, losses_follow};
use crate::train::{copy_dir, fixture, small, tiny_run};
use crate::util::scratch;
use burn::prelude::Device;

fn wgpu() -> Device {
    Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)
}

#[test]
fn descriptors_match_the_reference_on_wgpu() {
    crate::model::descriptors_match_the_reference(&wgpu());
}

/// The reference's batch loss with BatchNorm on running statistics (as evaluation runs) and on
/// batch statistics (as training runs), on wgpu against flex.
#[test]
fn batch_loss_in_both_batchnorm_modes_on_wgpu_against_flex() {
    let mut bad = Vec::new();
    for bn_training in [false, true] {
        let loss = |d: &Device| crate::model::reference_batch_loss(d, bn_training).1.into_scalar::<f32>() as f64;
        let (f, g) = (loss(&Device::flex()), loss(&wgpu()));
        let rel = ((f - g) / f).abs();
        eprintln!("batch loss, BatchNorm training {bn_training}: flex {f:.7}, wgpu {g:.7}, rel {rel:.1e}");
        if rel > crate::generic_ops::FIRST_LOSS_TOL {
            bad.push((bn_training, f, g));
        }
    }
    assert!(bad.is_empty(), "{bad:?}");
}

/// Two more steps of the tiny run (the small configuration on the 3 demo pairs, one batch an
/// epoch) on `device`, resumed from its last checkpoint: the same weights and optimiser state
/// on every device (a random initialisation is not: each backend has its own generator).
fn resumed_steps(name: &str, device: &Device) -> Vec<f64> {
    let run = scratch(&format!("resumed-{name}"));
    copy_dir(tiny_run(), &run);
    let cfg = small().with_epochs(4).with_train_sets(vec!["train-00".into()]).with_val_set(Some("train-00".into()));
    opal::train::train(&fixture().shards, &cfg, &run, true, device, false).unwrap().losses
}

/// Two steps from the same checkpoint: the first loss is one forward pass, the second follows
/// one AdamW update.
#[test]
fn a_training_step_on_wgpu_follows_flex() {
    losses_follow(&resumed_steps("flex", &Device::flex()), &resumed_steps("wgpu", &wgpu()), "wgpu");
}

#[test]
fn opal_train_embed_runs_on_wgpu() {
    embed_matches_flex("wgpu-embed", &[("OPAL_DEVICE", "wgpu")], "wgpu");
}

#[test]
fn gradient_check_holds_on_wgpu() {
    crate::model::gradient_check(&wgpu());
}

/// Burn's `conv2d` weight gradient on wgpu against flex, for the first convolution of each
/// encoder (33 input channels in the LiDAR branch, 48 in the map branch) and a width of 32, on
/// inputs drawn on the host (the same values on both devices).
#[test]
fn conv2d_weight_gradient_on_wgpu_against_flex() {
    use burn::tensor::{Tensor, TensorData};
    let grad = |c_in: usize, (h, w): (usize, usize), device: &Device| -> Vec<f32> {
        let device = device.clone().autodiff();
        let mut rng = opal::util::rng::Rng::derive(7, c_in as u64);
        let mut draw = |n: usize| (0..n).map(|_| rng.unit() as f32 - 0.5).collect::<Vec<f32>>();
        let x = Tensor::<4>::from_data(TensorData::new(draw(2 * c_in * h * w), [2, c_in, h, w]), &device);
        let wt = Tensor::<4>::from_data(TensorData::new(draw(32 * c_in * 9), [32, c_in, 3, 3]), &device).require_grad();
        let g = Tensor::<4>::from_data(TensorData::new(draw(2 * 32 * h * (w - 2)), [2, 32, h, w - 2]), &device);
        let options = burn::tensor::ops::ConvOptions::new([1, 1], [1, 0], [1, 1], 1);
        let y = burn::tensor::module::conv2d(x, wt.clone(), None, options);
        let grads = (y * g).sum().backward();
        wt.grad(&grads).unwrap().into_data().try_to_vec().unwrap()
    };
    let mut bad = Vec::new();
    for c_in in [32, 33, 48] {
        for size in [(24, 20), (480, 362)] {
            let (f, gp) = (grad(c_in, size, &Device::flex()), grad(c_in, size, &wgpu()));
            let norm = |v: &[f32]| v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
            let diff: Vec<f32> = f.iter().zip(&gp).map(|(a, b)| a - b).collect();
            let rel = norm(&diff) / norm(&f);
            eprintln!("conv2d weight gradient, {c_in} input channels, {size:?}: relative L2 difference {rel:.1e}");
            if rel > 1e-5 {
                bad.push((c_in, size, rel));
            }
        }
    }
    assert!(bad.is_empty(), "{bad:?}");
}

/// Sums and means over one long axis (as BatchNorm's batch statistics and a convolution's
/// weight gradient reduce over batch × rows × columns) on wgpu against flex.
#[test]
fn long_reductions_on_wgpu_against_flex() {
    use burn::tensor::{Tensor, TensorData};
    let mut bad = Vec::new();
    for n in [1_000usize, 10_000, 50_000, 100_000, 345_600] {
        let mut rng = opal::util::rng::Rng::derive(3, n as u64);
        let v: Vec<f32> = (0..4 * n).map(|_| rng.unit() as f32).collect();
        let reduce = |device: &Device| -> Vec<f32> {
            let t = Tensor::<2>::from_data(TensorData::new(v.clone(), [4, n]), device);
            let s: Vec<f32> = t.clone().sum_dim(1).into_data().try_to_vec().unwrap();
            let m: Vec<f32> = t.mean_dim(1).into_data().try_to_vec().unwrap();
            s.into_iter().chain(m).collect()
        };
        let (f, g) = (reduce(&Device::flex()), reduce(&wgpu()));
        let rel = f.iter().zip(&g).map(|(a, b)| ((a - b) / a).abs()).fold(0.0f32, f32::max);
        let head: f64 = v[..n.min(1 << 18)].iter().map(|&x| x as f64).sum();
        eprintln!(
            "sum and mean over {n}: flex {:?}, wgpu {:?}, largest relative difference {rel:.1e} \
             (the sum of the first 2^18 values: {head:.1})",
            &f[..1],
            &g[..1]
        );
        if rel > 1e-4 {
            bad.push((n, rel));
        }
    }
    assert!(bad.is_empty(), "{bad:?}");
}
