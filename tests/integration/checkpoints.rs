//! Checkpoints in and out: the reference's `torch.save` checkpoint read with burn-store, our
//! networks written as PyTorch checkpoints and safetensors (read back by burn-store and by a
//! second reader without PyTorch, `scripts/read_pytorch.py`), and `export` / `info`.

use crate::train::{fixture, tiny_run};
use crate::util::{fails_with, ok, opal_train, python, root, run, scratch, shared};
use burn::prelude::*;
use opal::net::exchange::{self, config_path, import_reference, load_own, Names};
use opal::net::model::{Opal, OpalConfig};
use opal::net::weights::pytorch::{self, Record};
use opal::net::weights::{self, Format, StateDict};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn checkpoint() -> PathBuf {
    shared("opal-reference/checkpoint/opal_reference_seed0.pth.tar")
}

fn shards() -> PathBuf {
    shared("opal-reference/model_parity")
}

/// `state_dict_keys.tsv`: (shape, used in the forward pass) by key.
fn reference_keys() -> BTreeMap<String, (Vec<usize>, bool)> {
    let tsv = std::fs::read_to_string(shared("opal-reference/model/state_dict_keys.tsv")).unwrap();
    tsv.lines()
        .skip(1)
        .map(|line| {
            let f: Vec<&str> = line.split('\t').collect();
            let shape = if f[1] == "scalar" { vec![] } else { f[1].split('x').map(|x| x.parse().unwrap()).collect() };
            (f[0].to_string(), (shape, f[3] == "1"))
        })
        .collect()
}

/// The map descriptors of two real tiles of the fixture's road database.
fn map_descriptors(model: &Opal, device: &Device) -> Vec<f32> {
    let set = opal::shards::ShardSet::open(&fixture().shards).unwrap();
    let shard = &set.tile_shards("roads00")[0];
    let tiles = set.read_tile_shard(shard, "roads00").unwrap();
    let sampler = opal::net::batch::PolarResampler::new(model.grid(), device);
    opal::net::retrieval::tile_record_descriptors(model, &sampler, &tiles[..2]).values
}

/// Tensors by name, dtype, shape and sha256 as `scripts/read_pytorch.py` reads them.
fn read_with_python(file: &Path) -> serde_json::Value {
    let script = root().join("scripts/read_pytorch.py");
    serde_json::from_str(&ok(run(s(&python()), &[s(&script), s(file), "--json"]))).unwrap()
}

fn sha256(bytes: &[u8]) -> String {
    use sha2::Digest;
    format!("{:x}", sha2::Sha256::digest(bytes))
}

#[test]
fn the_torch_checkpoint_holds_the_shards_tensors_bit_for_bit_and_its_dead_keys_are_skipped() {
    let loaded = weights::read(&checkpoint()).unwrap();
    assert_eq!(loaded.format, Format::Pytorch);
    assert_eq!(loaded.checkpoint.state_dict_key.as_deref(), Some("model_state_dict"));
    assert_eq!(loaded.tensors.len(), 241);
    let sharded = weights::read(&shards()).unwrap();
    assert_eq!(sharded.format, Format::Sharded);
    for (key, t) in &sharded.tensors {
        assert_eq!(loaded.tensors.get(key), Some(t), "{key}: the checkpoint's tensor is not the shard's");
    }
    let i = import_reference(&checkpoint(), &Device::flex()).unwrap();
    assert_eq!((i.used, i.skipped.len()), (221, 20));
    let keys = reference_keys();
    assert!(i.skipped.iter().all(|k| keys.get(k).is_some_and(|(_, used)| !used)), "only dead keys are skipped");
    // the scalars of the checkpoint dict, read by burn-store's pickle reader
    let scalars = pytorch::scalars(&checkpoint()).unwrap();
    assert_eq!(
        scalars,
        vec![("epoch".into(), "0".into()), ("step".into(), "0".into()), ("val_loss".into(), "NaN".into())]
    );
}

#[test]
fn a_reference_export_round_trips_under_the_reference_names_in_both_formats() {
    let device = Device::flex();
    device.seed(7);
    let model = OpalConfig::new().init(&device).unwrap();
    let want = map_descriptors(&model, &device);
    let dir = scratch("checkpoints-reference");
    let record = Record { epoch: 3, step: 120, val_loss: 1.5 };
    let keys = reference_keys();
    let used: BTreeMap<&String, &Vec<usize>> = keys.iter().filter(|(_, (_, u))| *u).map(|(k, (s, _))| (k, s)).collect();
    for (format, name) in [(Format::Pytorch, "opal.pth.tar"), (Format::Safetensors, "opal.safetensors")] {
        let file = dir.join(name);
        let e = exchange::export(&model, &OpalConfig::new(), format, &file, record).unwrap();
        assert_eq!((e.names, e.tensors, e.config.is_some()), (Names::Reference, 221, false));
        // the names and shapes are the reference's used keys
        let read = weights::read(&file).unwrap();
        let got: BTreeMap<&String, &Vec<usize>> = read.tensors.iter().map(|(k, t)| (k, &t.shape)).collect();
        assert_eq!(got, used, "{name}: names and shapes");
        // imported again: the same weights, the same descriptors to the bit
        let i = import_reference(&file, &device).unwrap();
        assert_eq!((i.used, i.skipped.len()), (221, 0));
        assert_eq!(i.model.to_reference().unwrap(), model.to_reference().unwrap());
        assert_eq!(map_descriptors(&i.model, &device), want, "{name}: descriptors after the round trip");
    }
    // a second reader, without PyTorch: the same tensors, the checkpoint dict's scalars
    let file = dir.join("opal.pth.tar");
    let py = read_with_python(&file);
    let ours = weights::read(&file).unwrap().tensors;
    let tensors = py["tensors"].as_object().unwrap();
    assert_eq!(tensors.len(), 221);
    for (key, t) in &ours {
        let p = &tensors[key];
        assert_eq!(p["shape"], serde_json::json!(t.shape), "{key}");
        assert_eq!(p["sha256"].as_str().unwrap(), sha256(&t.bytes), "{key}: the bytes python reads");
    }
    assert_eq!(py["scalars"], serde_json::json!({"epoch": 3, "step": 120, "val_loss": 1.5}));
}

#[test]
fn another_configuration_round_trips_under_its_own_names_with_its_config_beside() {
    let device = Device::flex();
    device.seed(3);
    let cfg = OpalConfig::small();
    let model = cfg.init(&device).unwrap();
    let want = map_descriptors(&model, &device);
    let dir = scratch("checkpoints-own");
    let record = Record { epoch: 1, step: 2, val_loss: f64::NAN };
    for (format, name) in [(Format::Pytorch, "small.pth"), (Format::Safetensors, "small.safetensors")] {
        let file = dir.join(name);
        let e = exchange::export(&model, &cfg, format, &file, record).unwrap();
        assert_eq!(e.names, Names::Own);
        assert_eq!(e.config.as_deref(), Some(config_path(&file).as_path()));
        let (c, back) = load_own(&file, &device).unwrap();
        assert_eq!(c, cfg);
        assert_eq!(map_descriptors(&back, &device), want, "{name}: descriptors after the round trip");
        // a network of another architecture is refused as reference weights, not a panic
        let e = import_reference(&file, &device).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains("another architecture"), "{e}");
    }
    // PyTorch's layout for the Linear layers: [out, in]
    let t = &weights::read(&dir.join("small.pth")).unwrap().tensors;
    let fc = t.keys().find(|k| k.ends_with("arf.fc.weight")).expect("the ARF's linear map");
    assert_eq!(t[fc].shape, vec![4, 15], "{fc}");
}

/// The reference state dict with one change.
fn changed(f: impl FnOnce(&mut StateDict)) -> PathBuf {
    let mut w = weights::read(&shards()).unwrap().tensors;
    f(&mut w);
    let file = scratch("checkpoints-bad")
        .join(format!("{}.pth", w.len() * 7 + w.values().map(|t| t.shape.len()).sum::<usize>()));
    pytorch::write(&file, &w, Record { epoch: 0, step: 0, val_loss: 0.0 }).unwrap();
    file
}

#[test]
fn a_missing_key_or_a_shape_mismatch_names_the_key_and_both_shapes() {
    let device = Device::flex();
    let key = "map_encoder.BEV_model.boaq.fc.weight";
    let missing = changed(|w| {
        w.remove(key);
    });
    let e = import_reference(&missing, &device).unwrap_err().to_string();
    assert!(e.contains(key) && e.contains("missing (expected shape [4, 30])"), "{e}");
    let reshaped = changed(|w| {
        let t = w.get_mut(key).unwrap();
        t.shape = vec![3, 40];
    });
    let e = import_reference(&reshaped, &device).unwrap_err().to_string();
    assert!(e.contains(key) && e.contains("expected shape [4, 30], found [3, 40]"), "{e}");
    // DataParallel's prefix is removed
    let parallel = changed(|w| *w = std::mem::take(w).into_iter().map(|(k, t)| (format!("module.{k}"), t)).collect());
    let i = import_reference(&parallel, &device).unwrap();
    assert!(i.checkpoint.data_parallel && i.used == 221);
}

#[test]
fn export_and_info_on_the_command_line() {
    let dir = scratch("checkpoints-cli");
    let out = dir.join("tiny.pth");
    let said = ok(opal_train(&["export", "--model", s(tiny_run()), "--format", "pytorch", "--out", s(&out)]));
    assert!(out.exists() && config_path(&out).exists(), "{said}");
    let info = ok(opal_train(&["info", s(&out)]));
    assert!(info.contains("PyTorch checkpoint") && info.contains("120 x 90 grid"), "{info}");
    let info = ok(opal_train(&["info", s(tiny_run())]));
    assert!(info.contains("checkpoint folder") && info.contains("training record: epoch"), "{info}");
    let info = ok(opal_train(&["info", s(&checkpoint())]));
    assert!(info.contains("241 tensors") && info.contains("221 tensors; 20 tensors skipped"), "{info}");
    assert!(info.contains("the reference's architecture") && info.contains("epoch 0"), "{info}");
    // our small network is not the reference's
    fails_with(
        opal_train(&[
            "embed",
            "--reference-weights",
            s(&out),
            "--shards",
            s(&fixture().shards),
            "--set",
            "train-00",
            "--out",
            s(&dir.join("x.parquet")),
        ]),
        &["tiny.pth", "another architecture"],
    );
    fails_with(opal_train(&["info", s(&dir)]), &["neither a checkpoint"]);
    fails_with(opal_train(&["info", s(&dir.join("absent.pth"))]), &["absent.pth", "No such file"]);
}

#[test]
fn training_starts_from_the_reference_checkpoint() {
    let dir = scratch("checkpoints-init");
    let run = dir.join("run");
    let ckpt = checkpoint();
    let common = ["train", "--shards", s(&fixture().shards), "--init-from", s(&ckpt)];
    // a learning rate too small to move a weight: the step leaves the imported weights as they are
    let flags =
        ["--batch-size", "2", "--max-steps", "1", "--epochs", "1", "--lr", "1e-30", "--points-per-scan", "4096"];
    ok(opal_train(
        &[&common[..], &flags, &["--train-set", "train-00", "--no-augment", "-q", "--out", s(&run)]].concat(),
    ));
    let (last, _) = opal::train::checkpoint::latest_checkpoint(&run).expect("a checkpoint");
    let (cfg, model) = opal::train::load_model(&last, &Device::flex()).unwrap();
    assert_eq!(cfg.init_from.as_deref(), Some(ckpt.as_path()));
    let trained = model.to_reference().unwrap();
    let reference = weights::read(&shards()).unwrap().tensors;
    for key in ["pc_encoder.BEV_model.inc.conv.1.conv1.0.weight", "map_encoder.BEV_model.down4.mpconv.1.conv2.0.weight"]
    {
        assert_eq!(trained[key], reference[key], "{key}: not the checkpoint's weight");
    }
    // the small network cannot start from the reference's weights
    fails_with(
        opal_train(&[&common[..], &["--small", "--out", s(&dir.join("small"))]].concat()),
        &["init_from", "reference's architecture"],
    );
}

#[test]
fn training_warm_starts_from_a_run_of_its_own() {
    let dir = scratch("checkpoints-warm");
    let device = Device::flex();
    let source = tiny_run();
    // a learning rate too small to move a weight: the step leaves the source's weights as they are
    let cfg = crate::train::small()
        .with_epochs(1)
        .with_max_steps(Some(1))
        .with_lr(1e-30)
        .with_augment(false)
        .with_train_sets(vec!["train-00".into()])
        .with_init_from(Some(source.clone()));
    let summary = opal::train::train(&fixture().shards, &cfg, &dir.join("run"), false, &device, false).unwrap();
    assert_eq!(summary.losses.len(), 1, "a warm start begins at step 0");
    assert_eq!(summary.epochs[0].step, 1, "a warm start begins at step 0");
    let (last, _) = opal::train::checkpoint::latest_checkpoint(&dir.join("run")).expect("a checkpoint");
    let (_, warm) = opal::train::load_model(&last, &device).unwrap();
    let (source_cfg, best) = opal::train::load_model(&source.join("best"), &device).unwrap();
    // the learned tensors are the source's (the step's forward pass moves BatchNorm's running statistics)
    let tensors = |model: &Opal, name: &str| {
        let file = dir.join(name);
        let record = Record { epoch: 0, step: 0, val_loss: f64::NAN };
        exchange::export(model, &source_cfg.model, Format::Safetensors, &file, record).unwrap();
        weights::read(&file).unwrap().tensors
    };
    let (warm, best) = (tensors(&warm, "warm.safetensors"), tensors(&best, "best.safetensors"));
    let learned: Vec<_> = best.keys().filter(|k| !k.contains("running") && !k.contains("num_batches")).collect();
    assert!(learned.len() > 20 && learned.iter().any(|k| k.contains("conv")), "{learned:?}");
    for key in learned {
        assert_eq!(warm[key], best[key], "{key}: not the source run's best weight");
    }
    // a network of another configuration is refused, naming its configuration file
    let other = cfg.clone().with_model(cfg.model.clone().with_widths(vec![8, 16, 32, 64]));
    let err = opal::train::train(&fixture().shards, &other, &dir.join("other"), false, &device, false).unwrap_err();
    assert!(err.to_string().contains("config.json") && err.to_string().contains("another configuration"), "{err}");
}
