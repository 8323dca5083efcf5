//! Checkpoint folders: `config.json` (the [`TrainConfig`]), `model.bpk`, `optimizer.bpk` and
//! `state.json`, written atomically (a temporary folder, renamed when complete); the latest one
//! of a run, the best one, and a network loaded from one.

use super::config::TrainConfig;
use crate::error::{Error, Result};
use crate::net::model::Opal;
use burn::optim::ModuleOptimizer;
use burn::prelude::*;
use std::path::{Path, PathBuf};

/// What one epoch measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpochStats {
    pub epoch: usize,
    /// Steps done after this epoch, in all.
    pub step: usize,
    pub train_loss: f64,
    pub val_loss: Option<f64>,
    pub val_top1: Option<f64>,
    /// Top-1 recall @5 m on the validation road databases.
    pub val_recall: Option<f64>,
    pub train_top1: Option<f64>,
    pub seconds: f64,
    /// CPU time of the run after this epoch, s: the process's since this invocation began, plus what
    /// the invocations before a resume had spent (by the checkpoint resumed from: work after it
    /// that was lost is not counted).
    pub cpu_seconds: Option<f64>,
}

/// `state.json` of a checkpoint.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CheckpointState {
    pub stats: EpochStats,
    /// The best epoch so far and its metric value (lower is better: a top-1 share is negated).
    pub best: Option<(usize, f64)>,
}

pub(super) fn io(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::io(path, e)
}

pub(super) fn record_err(path: &Path) -> impl Fn(burn::store::RecordError) -> Error + '_ {
    move |e| Error::Invalid { path: path.into(), msg: format!("checkpoint: {e}") }
}

/// The checkpoint folder of an epoch.
pub fn checkpoint_dir(run: &Path, epoch: usize) -> PathBuf {
    run.join("checkpoints").join(format!("epoch-{epoch:04}"))
}

/// The latest complete checkpoint of a run (its `state.json` is written last).
pub fn latest_checkpoint(run: &Path) -> Option<(PathBuf, CheckpointState)> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(run.join("checkpoints"))
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("epoch-")))
        .collect();
    dirs.sort();
    dirs.into_iter().rev().find_map(|d| {
        let state = serde_json::from_slice(&std::fs::read(d.join("state.json")).ok()?).ok()?;
        Some((d, state))
    })
}

/// Read `config.json` of a checkpoint or run folder.
pub fn read_config(dir: &Path) -> Result<TrainConfig> {
    let path = dir.join("config.json");
    let bytes = std::fs::read(&path).map_err(io(&path))?;
    let bad = |msg: String| Error::Invalid { path: path.clone(), msg };
    let v: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| bad(e.to_string()))?;
    TrainConfig::new().overridden(v).map_err(|e| e.in_file(&path))
}

/// Load the network of a checkpoint folder (`config.json` + `model.bpk`) onto `device`.
pub fn load_model(dir: &Path, device: &Device) -> Result<(TrainConfig, Opal)> {
    let cfg = read_config(dir)?;
    let path = dir.join("model.bpk");
    if !path.exists() {
        return Err(Error::Invalid { path, msg: "no such checkpoint file".into() });
    }
    let model = cfg.model.init(device).map_err(|e| e.in_file(&dir.join("config.json")))?;
    let model = model.try_load_file(&path).map_err(|e| Error::Invalid {
        path: path.clone(),
        msg: format!("does not fit the configuration in config.json: {e}"),
    })?;
    Ok((cfg, model))
}

/// Write a checkpoint folder atomically (a temporary folder, renamed when complete).
pub(super) fn save_checkpoint(
    dir: &Path,
    cfg: &TrainConfig,
    model: &Opal,
    opt: Option<&ModuleOptimizer>,
    state: &CheckpointState,
) -> Result<()> {
    let parent = dir.parent().expect("checkpoint parent");
    std::fs::create_dir_all(parent).map_err(io(parent))?;
    crate::util::output::remove_stale_temporaries(parent)?;
    let name = dir.file_name().expect("name").to_string_lossy().into_owned();
    let tmp = crate::util::output::temp_name(dir);
    let _ = std::fs::remove_dir_all(&tmp);
    let written = (|| -> Result<()> {
        std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
        model.clone().save_file(tmp.join("model.bpk")).map_err(record_err(&tmp))?;
        if let Some(o) = opt {
            o.save(tmp.join("optimizer.bpk")).map_err(record_err(&tmp))?;
        }
        std::fs::write(tmp.join("config.json"), to_json(cfg)).map_err(io(&tmp))?;
        std::fs::write(tmp.join("state.json"), to_json(state)).map_err(io(&tmp))
    })();
    if written.is_err() {
        // a full disk leaves no half-written checkpoint folder behind
        let _ = std::fs::remove_dir_all(&tmp);
    }
    written?;
    if dir.exists() {
        let old = parent.join(format!(".{name}.old-{}", std::process::id()));
        std::fs::rename(dir, &old).map_err(io(dir))?;
        std::fs::rename(&tmp, dir).map_err(io(dir))?;
        let _ = std::fs::remove_dir_all(old);
    } else {
        std::fs::rename(&tmp, dir).map_err(io(dir))?;
    }
    Ok(())
}

/// Pretty JSON of a serialisable value.
pub(super) fn to_json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string_pretty(v).expect("serialisable") + "\n"
}

/// Whether `path` is a checkpoint folder or a run folder of this project (not, say, a folder of
/// reference weight shards).
pub fn is_own(path: &Path) -> bool {
    path.join("model.bpk").is_file() || path.join("best/model.bpk").is_file()
}

/// A checkpoint folder: `path` itself, or `path/best` for a run folder.
pub fn checkpoint_of(path: &Path) -> PathBuf {
    if path.join("model.bpk").exists() || !path.join("best").exists() {
        path.into()
    } else {
        path.join("best")
    }
}
