//! Networks from files and folders, and the commands `export` and `info`.

use crate::args::{ExportArgs, InfoArgs};
use anyhow::{Context, Result};
use burn::module::Module;
use burn::prelude::Device;
use opal::net::exchange::{self, Names};
use opal::net::model::{Opal, OpalConfig};
use opal::net::weights::pytorch::{self, Record};
use opal::net::weights::{self, Format};
use opal::train::{checkpoint_of, load_model, CheckpointState};
use std::path::{Path, PathBuf};

/// The network of `--model`: a checkpoint or run folder, or a file exported under own names;
/// with its configuration, the path it came from and its checkpoint's state if it has one.
fn load_model_path(path: &Path, device: &Device) -> Result<(OpalConfig, Opal, PathBuf, Option<CheckpointState>)> {
    if path.is_file() {
        let (cfg, model) = exchange::load_own(path, device)?;
        return Ok((cfg, model, path.into(), None));
    }
    let ckpt = checkpoint_of(path);
    let (cfg, model) = load_model(&ckpt, device)?;
    let state = std::fs::read_to_string(ckpt.join("state.json")).ok().and_then(|t| serde_json::from_str(&t).ok());
    Ok((cfg.model, model, ckpt, state))
}

/// `--model`'s network and the path it came from.
pub(crate) fn load(path: &Path, device: &Device) -> Result<(Opal, PathBuf)> {
    let (_, model, source, _) = load_model_path(path, device)?;
    Ok((model, source))
}

/// `--reference-weights`' network, saying what it read unless `quiet`.
pub(crate) fn reference(path: &Path, device: &Device, verbose: bool) -> Result<Opal> {
    let i = exchange::import_reference(path, device)?;
    if verbose {
        let from = match (&i.checkpoint.state_dict_key, i.checkpoint.data_parallel) {
            (Some(k), dp) => format!(", {k}{}", if dp { ", DataParallel's module. prefix removed" } else { "" }),
            (None, true) => ", DataParallel's module. prefix removed".into(),
            (None, false) => String::new(),
        };
        eprintln!(
            "read {} tensors of the reference from {} ({}{from}); skipped {} the network does not use",
            i.used,
            path.display(),
            i.format.name(),
            i.skipped.len()
        );
    }
    Ok(i.model)
}

pub(crate) fn run_export(a: ExportArgs) -> Result<()> {
    let device = Device::flex();
    let (config, model, record) = match (&a.network.model, &a.network.reference_weights) {
        (Some(m), _) => {
            let (cfg, model, _, state) = load_model_path(m, &device)?;
            let record = state.map_or(Record { epoch: 0, step: 0, val_loss: f64::NAN }, |s| Record {
                epoch: s.stats.epoch as i64,
                step: s.stats.step as i64,
                val_loss: s.stats.val_loss.unwrap_or(f64::NAN),
            });
            (cfg, model, record)
        }
        (None, Some(p)) => {
            let record = Record { epoch: 0, step: 0, val_loss: f64::NAN };
            (OpalConfig::new(), reference(p, &device, !a.quiet)?, record)
        }
        (None, None) => anyhow::bail!("export needs --model or --reference-weights"),
    };
    let e = exchange::export(&model, &config, a.format, &a.out, record)?;
    if !a.quiet {
        let names = match e.names {
            Names::Reference => "the reference's state-dict names".to_string(),
            Names::Own => format!("this project's names, the configuration in {}", e.config.expect("own").display()),
        };
        eprintln!(
            "wrote {} ({}: {} tensors, {} float32 values) under {names}",
            a.out.display(),
            a.format.name(),
            e.tensors,
            e.values
        );
    }
    Ok(())
}

/// One line of the network's configuration.
fn describe(c: &OpalConfig) -> String {
    format!(
        "{} x {} grid, widths {:?}, {:?} head, {}-D descriptor, visibility {}, {} points per scan{}",
        c.rings,
        c.sectors,
        c.widths,
        c.aggregator,
        c.descriptor(),
        if c.visibility { "on" } else { "off" },
        c.points_per_scan.map_or("all".to_string(), |n| n.to_string()),
        if c.is_reference() { " (the reference's architecture)" } else { "" }
    )
}

pub(crate) fn run_info(a: InfoArgs) -> Result<()> {
    let p = &a.path;
    let device = Device::flex();
    let is_weights = p.is_file() || (p.is_dir() && weights::shard_index(p).is_ok());
    if p.is_dir() && !is_weights {
        let (cfg, model, ckpt, state) = load_model_path(p, &device).with_context(|| {
            format!("{}: neither a checkpoint or run folder nor a folder of safetensors shards", p.display())
        })?;
        println!("{}: opal-rs checkpoint folder {} (Burn record)", p.display(), ckpt.display());
        println!("configuration: {}", describe(&cfg));
        println!("values: {} (parameters and BatchNorm statistics)", model.num_params());
        if let Some(s) = state {
            let opt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
            println!(
                "training record: epoch {}, step {}, train loss {:.4}, validation loss {}, validation top-1 {}",
                s.stats.epoch,
                s.stats.step,
                s.stats.train_loss,
                opt(s.stats.val_loss),
                opt(s.stats.val_top1)
            );
        }
        let epochs = p.join("epochs.csv");
        if let Ok(text) = std::fs::read_to_string(&epochs) {
            println!("run: {} epochs in {}", text.lines().count().saturating_sub(1), epochs.display());
        }
        return Ok(());
    }
    let loaded = weights::read(p)?;
    let tensors = &loaded.tensors;
    let floats: usize = tensors.values().filter(|t| t.dtype == "F32").map(|t| t.elements()).sum();
    println!("{}: {}, {} tensors, {floats} float32 values", p.display(), loaded.format.name(), tensors.len());
    if loaded.format == Format::Pytorch {
        let s = pytorch::scalars(p)?;
        let key = loaded.checkpoint.state_dict_key.as_deref().unwrap_or("none: a bare state dict");
        let s: Vec<String> = s.iter().map(|(k, v)| format!("{k} {v}")).collect();
        println!(
            "checkpoint dict: tensors under {key}; {}",
            if s.is_empty() { "no scalars".into() } else { s.join(", ") }
        );
    }
    match exchange::import_reference(p, &device) {
        Ok(i) => {
            println!("configuration: {}", describe(&OpalConfig::new()));
            println!(
                "values: {} of the network (parameters and BatchNorm statistics) in {} tensors; {} tensors skipped",
                i.model.num_params(),
                i.used,
                i.skipped.len()
            );
        }
        Err(reference_error) => match exchange::load_own(p, &device) {
            Ok((cfg, model)) => {
                println!("configuration ({}): {}", exchange::config_path(p).display(), describe(&cfg));
                println!("values: {} (parameters and BatchNorm statistics; this project's names)", model.num_params());
            }
            Err(_) => println!("not a network this project loads: {reference_error}"),
        },
    }
    Ok(())
}
