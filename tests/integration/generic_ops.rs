//! The path a GPU runs, on the CPU: every wrapper of `opal::net::ops` on Burn's own layers
//! instead of this project's `flex` operations (`with_generic_ops`, the library side of
//! `OPAL_OPS=generic`), held to the same reference fixtures as the `flex` path.

use crate::train::{fixture, read_with_pyarrow, small, tiny_run};
use crate::util::{fails_with, ok, run_with_env, scratch};
use burn::prelude::{Device, Module};
use opal::net::ops::with_generic_ops;
use opal::train::train;

#[test]
fn descriptors_match_the_reference_on_burns_generic_layers() {
    with_generic_ops(crate::model::descriptors_match_the_reference);
}

#[test]
fn gradient_check_holds_on_burns_generic_layers() {
    with_generic_ops(crate::model::gradient_check);
}

/// The first loss is a forward pass of one initialisation: both paths agree to float32
/// summation order, as the reference's own loss does ([`crate::model`]'s `LOSS_TOL`).
const FIRST_LOSS_TOL: f64 = 1e-5;
/// Later losses follow AdamW steps taken from gradients that differ in the last bits; each
/// step's update is normalised by Adam, so the differences stay near float32 rounding over a
/// few steps. A layer computed wrongly moves the loss by far more than this.
const STEP_LOSS_TOL: f64 = 1e-3;
/// Descriptor entries of one network on both paths: the reference parity's bound for the LiDAR
/// branch ([`crate::model`]'s `PC_DESC_MAX_ABS`).
const DESC_MAX_ABS: f64 = 1e-5;

#[test]
fn training_steps_on_burns_generic_layers_follow_the_flex_operations() {
    let cfg = small().with_epochs(3);
    let run = |name: &str| train(&fixture().shards, &cfg, &scratch(name), false, &Device::flex(), false);
    let flex = run("generic-ops-flex").unwrap();
    let generic = with_generic_ops(|| run("generic-ops-generic")).unwrap();
    assert_eq!(flex.losses.len(), generic.losses.len());
    for (step, (f, g)) in flex.losses.iter().zip(&generic.losses).enumerate() {
        let rel = (f - g).abs() / f.abs();
        eprintln!("step {}: loss {f:.7} (flex) vs {g:.7} (generic), rel {rel:.1e}", step + 1);
        let tol = if step == 0 { FIRST_LOSS_TOL } else { STEP_LOSS_TOL };
        assert!(rel <= tol, "step {}: {f} vs {g}", step + 1);
    }
}

#[test]
fn opal_ops_generic_switches_the_command_line_and_a_wrong_value_is_refused() {
    let f = fixture();
    let file = scratch("generic-ops-embed").join("desc.parquet");
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let (model, shards, out) = (s(tiny_run()), s(&f.shards), s(&file));
    let a = ["embed", "--model", &model, "--shards", &shards, "--set", "eval-00-roads00", "--out", &out, "-q"];
    let exe = env!("CARGO_BIN_EXE_opal-train");
    ok(run_with_env(exe, &[("OPAL_OPS", "generic")], &a));
    // row 0 is scan 0's descriptor, on Burn's layers as the library computes it with flex's ops
    let device = Device::flex();
    let (_, model) = opal::train::load_model(&tiny_run().join("best"), &device).unwrap();
    let set = opal::shards::ShardSet::open(&f.shards).unwrap();
    let scans: Vec<_> = (0..3).map(|k| set.scan("00", k).unwrap()).collect();
    let flex = opal::eval::retrieval::scan_descriptors(&model.valid(), &scans, 0, &device);
    let v = read_with_pyarrow(&file);
    let first: Vec<f64> = v["first"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    let max = first.iter().zip(flex.row(0)).map(|(a, &b)| (a - b as f64).abs()).fold(0.0, f64::max);
    assert!(max <= DESC_MAX_ABS, "generic against flex: max abs {max}");
    fails_with(run_with_env(exe, &[("OPAL_OPS", "fast")], &a), &["OPAL_OPS=fast", "expected generic or flex"]);
}
