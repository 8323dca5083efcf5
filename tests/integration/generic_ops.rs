//! The path a GPU runs, on the CPU: every wrapper of `opal::net::ops` on Burn's own layers
//! instead of this project's `flex` operations (`with_generic_ops`, the library side of
//! `OPAL_OPS=generic`), held to the same reference fixtures as the `flex` path.

use crate::evaluate::read_with_pyarrow;
use crate::train::{copy_dir, fixture, small, tiny_run};
use crate::util::{fails_with, ok, run_with_env, scratch};
use burn::prelude::{Device, Module};
use opal::net::ops::with_generic_ops;

#[test]
fn descriptors_match_the_reference_on_burns_generic_layers() {
    with_generic_ops(|| crate::model::descriptors_match_the_reference(&Device::flex()));
}

#[test]
fn gradient_check_holds_on_burns_generic_layers() {
    with_generic_ops(|| crate::model::gradient_check(&Device::flex()));
}

/// The first loss is a forward pass of one initialisation: both paths agree to float32
/// summation order, as the reference's own loss does ([`crate::model`]'s `LOSS_TOL`).
pub(crate) const FIRST_LOSS_TOL: f64 = 1e-5;
/// Later losses follow AdamW steps taken from gradients that differ in the last bits; each
/// step's update is normalised by Adam, so the differences stay near float32 rounding over a
/// few steps. A layer computed wrongly moves the loss by far more than this.
const STEP_LOSS_TOL: f64 = 1e-3;
/// Descriptor entries of one network on both paths: the reference parity's bound for the LiDAR
/// branch ([`crate::model`]'s `PC_DESC_MAX_ABS`).
const DESC_MAX_ABS: f64 = 1e-5;

/// Two more steps of the tiny run (the small configuration on the 3 demo pairs, one batch an
/// epoch) on `device`, resumed from its last checkpoint: the same weights and optimiser state
/// on every device (a random initialisation is not: each backend has its own generator).
pub(crate) fn resumed_steps(name: &str, device: &Device) -> Vec<f64> {
    let run = scratch(&format!("resumed-{name}"));
    copy_dir(tiny_run(), &run);
    let cfg = small().with_epochs(4).with_train_sets(vec!["train-00".into()]).with_val_set(Some("train-00".into()));
    opal::train::train(&fixture().shards, &cfg, &run, true, device, false).unwrap().losses
}

/// From one checkpoint, not a seeded initialisation: the seed draws from the device's generator,
/// which tests running beside this one draw from too.
#[test]
fn training_steps_on_burns_generic_layers_follow_the_flex_operations() {
    let flex = resumed_steps("generic-ops-flex", &Device::flex());
    losses_follow(&flex, &with_generic_ops(|| resumed_steps("generic-ops-generic", &Device::flex())), "generic");
}

/// Two AdamW steps of the reference configuration at the reference grid, where the generic path
/// runs every layer in pieces ([`opal::net::ops::chunked`]).
#[test]
fn reference_training_steps_on_burns_generic_layers_follow_the_flex_operations() {
    let losses = crate::model::reference_training_losses;
    let flex = losses(&Device::flex());
    losses_follow(&flex, &with_generic_ops(|| losses(&Device::flex())), "generic");
}

/// The losses `other` of a path under test against the flex operations' own, step by step.
pub(crate) fn losses_follow(flex: &[f64], other: &[f64], name: &str) {
    assert_eq!(flex.len(), other.len());
    for (step, (f, g)) in flex.iter().zip(other).enumerate() {
        let rel = (f - g).abs() / f.abs();
        eprintln!("step {}: loss {f:.7} (flex) vs {g:.7} ({name}), rel {rel:.1e}", step + 1);
        let tol = if step == 0 { FIRST_LOSS_TOL } else { STEP_LOSS_TOL };
        assert!(rel <= tol, "step {}: {f} vs {g}", step + 1);
    }
}

#[test]
fn opal_ops_generic_switches_the_command_line_and_a_wrong_value_is_refused() {
    embed_matches_flex("generic-ops-embed", &[("OPAL_OPS", "generic")], "flex, Burn's generic layers");
    // both variables are checked before the command's own work
    let exe = env!("CARGO_BIN_EXE_opal-train");
    let refused = run_with_env(exe, &[("OPAL_OPS", "fast")], &["info", "model.pth"]);
    fails_with(refused, &["OPAL_OPS=fast", "expected generic or flex"]);
    let embed = ["embed", "--method", "building2", "--shards", "shards", "--set", "x", "--out", "x.parquet"];
    fails_with(run_with_env(exe, &[("OPAL_DEVICE", "gpu")], &embed), &["OPAL_DEVICE=gpu: expected flex, wgpu or cuda"]);
    #[cfg(not(feature = "wgpu"))]
    fails_with(
        run_with_env(exe, &[("OPAL_DEVICE", "wgpu")], &embed),
        &["OPAL_DEVICE=wgpu: this build has no wgpu feature"],
    );
    #[cfg(not(feature = "cuda"))]
    fails_with(
        run_with_env(exe, &[("OPAL_DEVICE", "cuda")], &embed),
        &["OPAL_DEVICE=cuda: this build has no cuda feature"],
    );
}

/// `opal-train embed` of the demo's evaluation set under the environment `env`, which its summary
/// names as running `on`: scan 0's descriptor (row 0, read back by pyarrow) against the
/// library's on flex's operations.
pub(crate) fn embed_matches_flex(name: &str, env: &[(&str, &str)], on: &str) {
    let f = fixture();
    let file = scratch(name).join("desc.parquet");
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let (model, shards, out) = (s(tiny_run()), s(&f.shards), s(&file));
    let a = ["embed", "--model", &model, "--shards", &shards, "--set", "eval-00-roads00", "--out", &out];
    let ran = run_with_env(env!("CARGO_BIN_EXE_opal-train"), env, &a);
    let summary = ran.stderr_text();
    assert!(summary.contains(&format!("s on {on}\n")), "{}", ran.context());
    ok(ran);
    let device = Device::flex();
    let (_, model) = opal::train::load_model(&tiny_run().join("best"), &device).unwrap();
    let set = opal::shards::ShardSet::open(&f.shards).unwrap();
    let scans: Vec<_> = (0..3).map(|k| set.scan("00", k).unwrap()).collect();
    let flex = opal::net::retrieval::scan_descriptors(&model.valid(), &scans, 0, &device);
    let v = read_with_pyarrow(&file);
    let first: Vec<f64> = v["first"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    let max = first.iter().zip(flex.row(0)).map(|(a, &b)| (a - b as f64).abs()).fold(0.0, f64::max);
    eprintln!("{env:?} embed against flex: max abs {max:.1e}");
    assert!(max <= DESC_MAX_ABS, "{env:?} against flex: max abs {max}");
}
