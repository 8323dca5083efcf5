//! Training (spec §9): batches of (scan, training tile) pairs from a shard set, shuffled with a
//! seed, the reference's augmentations (seeded), the circle loss, AdamW, an optional learning-rate
//! schedule and gradient clipping; a checkpoint (model + optimiser) per epoch, resumable, the best
//! one by a validation metric, `metrics.csv` (one row per step) and `epochs.csv` (one per epoch).
//!
//! Every random choice derives from the seed and the (epoch, step, sample) it belongs to, so a run
//! is deterministic on the CPU backend and a resumed run continues as the uninterrupted one would.

use crate::error::{Error, Result};
use crate::eval::{self, Descriptors};
use crate::net::augment::{Augmentation, Pair};
use crate::net::batch::scan_inputs;
use crate::net::batch::PolarResampler;
use crate::net::loss::CircleLossConfig;
use crate::net::model::{Opal, OpalConfig};
use crate::shards::{Set, ShardSet};
use crate::util::progress::Progress;
use crate::util::rng::Rng;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rayon::prelude::*;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The learning-rate schedule.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum Schedule {
    /// `lr` throughout (what the reference effectively does: its StepLR is never stepped).
    Constant,
    /// Cosine annealing from `lr` to 0 over all steps.
    Cosine,
    /// `lr · step_gamma^⌊epoch / step_size⌋` (PyTorch's StepLR, stepped every epoch).
    Step,
}

/// The validation metric that picks the best checkpoint.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum Selection {
    /// Lowest circle loss on the validation set (the reference's choice).
    Loss,
    /// Highest share of validation scans whose own tile is the top-1 result among the set's tiles.
    Top1,
}

/// Training hyper-parameters. Read from a TOML file (every key optional; unknown keys are an
/// error), then overridden by command-line flags.
#[derive(Config, Debug, PartialEq)]
pub struct TrainConfig {
    #[config(default = "OpalConfig::new()")]
    pub model: OpalConfig,
    #[config(default = "CircleLossConfig::new()")]
    pub loss: CircleLossConfig,
    /// `pairs` sets to train on (default: every `pairs` set but the validation set).
    #[config(default = "Vec::new()")]
    pub train_sets: Vec<String>,
    /// A `pairs` set for validation after every epoch (none by default: the reference validated on
    /// its test sequence).
    pub val_set: Option<String>,
    #[config(default = "Selection::Loss")]
    pub select_best_by: Selection,
    #[config(default = 50)]
    pub epochs: usize,
    #[config(default = 16)]
    pub batch_size: usize,
    /// Stop after this many steps in all (for short runs).
    pub max_steps: Option<usize>,
    #[config(default = 1e-3)]
    pub lr: f64,
    /// AdamW weight decay (the reference's effective value is PyTorch's default 0.01).
    #[config(default = 0.01)]
    pub weight_decay: f64,
    #[config(default = "Schedule::Constant")]
    pub schedule: Schedule,
    #[config(default = 10)]
    pub step_size: usize,
    #[config(default = 0.1)]
    pub step_gamma: f64,
    /// Clip the gradients to this global L2 norm (none in the reference).
    pub grad_clip_norm: Option<f64>,
    /// The reference's augmentations (random yaw of the scan, rot90 / flip of the tile).
    #[config(default = true)]
    pub augment: bool,
    /// Drop the last incomplete batch of an epoch (the reference does).
    #[config(default = true)]
    pub drop_last: bool,
    /// Also report the train-set top-1 (own tile first among the training tiles) every epoch.
    #[config(default = false)]
    pub train_top1: bool,
    /// Epoch checkpoints kept (the oldest are removed; `best/` is kept apart). 0 keeps all.
    #[config(default = 3)]
    pub keep_checkpoints: usize,
    #[config(default = 42)]
    pub seed: u64,
}

/// Merge `over` into `base` (both JSON objects), rejecting keys that `base` does not have.
fn merge(base: &mut serde_json::Value, over: serde_json::Value, at: &str) -> std::result::Result<(), String> {
    match (base, over) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                let key = if at.is_empty() { k.clone() } else { format!("{at}.{k}") };
                match b.get_mut(&k) {
                    Some(slot) if slot.is_object() && v.is_object() => merge(slot, v, &key)?,
                    Some(slot) => *slot = v,
                    None => return Err(format!("unknown key {key:?}")),
                }
            }
            Ok(())
        }
        (b, o) => {
            *b = o;
            Ok(())
        }
    }
}

impl TrainConfig {
    /// The defaults overridden by a TOML text (`path` names it in errors).
    pub fn from_toml(text: &str, path: &Path) -> Result<TrainConfig> {
        let bad = |msg: String| Error::Invalid { path: path.into(), msg };
        let over: serde_json::Value = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        TrainConfig::new().overridden(over).map_err(bad)
    }

    /// This configuration with the values of `over` (a JSON object of the same shape).
    pub fn overridden(&self, over: serde_json::Value) -> std::result::Result<TrainConfig, String> {
        let mut v = serde_json::to_value(self).map_err(|e| e.to_string())?;
        merge(&mut v, over, "")?;
        let cfg: TrainConfig = serde_json::from_value(v).map_err(|e| e.to_string())?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> std::result::Result<(), String> {
        self.model.validate()?;
        if self.batch_size < 2 {
            return Err("batch_size must be at least 2 (the other pairs of a batch are the negatives)".into());
        }
        if !(self.lr > 0.0 && self.lr <= 1.0) {
            return Err(format!("lr {} is not in (0, 1]", self.lr));
        }
        if self.epochs == 0 || self.step_size == 0 {
            return Err("epochs and step_size must be positive".into());
        }
        Ok(())
    }

    /// The learning rate of a step.
    pub fn lr_at(&self, epoch: usize, step: usize, total_steps: usize) -> f64 {
        match self.schedule {
            Schedule::Constant => self.lr,
            Schedule::Step => self.lr * self.step_gamma.powi((epoch / self.step_size) as i32),
            Schedule::Cosine => {
                let t = step as f64 / total_steps.max(1) as f64;
                0.5 * self.lr * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
            }
        }
    }
}

/// `mi_option_purge_delay` of mimalloc's `mi_option_e`.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Tell mimalloc (the trainer's global allocator) never to return freed memory to the kernel.
/// Training allocates and frees the same large tensors every step; with glibc each went back to
/// the kernel and every step paid for zeroing fresh pages again (a third of the small
/// configuration's step time). Call it first thing in `main`, with mimalloc as the allocator.
pub fn keep_freed_memory() {
    // SAFETY: sets one process-wide option of the allocator; mimalloc reads options atomically.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
}

/// The compute device: Burn's `flex` CPU backend; built with the `wgpu` feature, the default
/// GPU when `OPAL_DEVICE=wgpu` is set.
pub fn compute_device() -> Device {
    #[cfg(feature = "wgpu")]
    if std::env::var("OPAL_DEVICE").as_deref() == Ok("wgpu") {
        return Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
    }
    Device::flex()
}

/// One training pair of a set.
fn load_pair(shards: &ShardSet, set: &Set, frame: i32) -> Result<Pair> {
    let scan = shards.scan(&set.seq, frame)?;
    let (raster, first_ring) = shards.train_tile(&set.tiles, &set.seq, frame)?;
    Ok(Pair { scan, raster, first_ring })
}

/// Descriptors of the tiles and scans of `frames` of a `pairs` set (streamed in chunks).
pub fn pair_descriptors(
    model: &Opal,
    shards: &ShardSet,
    set: &Set,
    frames: &[i32],
    device: &Device,
) -> Result<(Descriptors, Descriptors)> {
    let sampler = PolarResampler::new(model.grid(), device);
    let (mut tiles, mut scans) = (Descriptors { dim: 0, values: vec![] }, Descriptors { dim: 0, values: vec![] });
    for chunk in frames.chunks(eval::TILES_PER_BATCH) {
        let pairs: Vec<Pair> = chunk.par_iter().map(|&f| load_pair(shards, set, f)).collect::<Result<_>>()?;
        let t: Vec<(&[u8], [u16; 360])> = pairs.iter().map(|p| (&p.raster[..], p.first_ring)).collect();
        let d = eval::tile_descriptors(model, &sampler, &t);
        tiles.dim = d.dim;
        tiles.values.extend(d.values);
        let s: Vec<_> = pairs.into_iter().map(|p| p.scan).collect();
        let d = eval::scan_descriptors(model, &s, 0, device);
        scans.dim = d.dim;
        scans.values.extend(d.values);
    }
    Ok((tiles, scans))
}

/// Share of scans whose own tile (same index) is the top-1 tile.
pub fn own_tile_top1(tiles: &Descriptors, scans: &Descriptors, device: &Device) -> f64 {
    let top = eval::top_k(scans, tiles, 1, device);
    top.iter().enumerate().filter(|(i, t)| t[0].0 == *i).count() as f64 / top.len().max(1) as f64
}

/// The circle loss over consecutive batches of precomputed descriptors (the last batch may be
/// smaller; batches of one pair have no negatives and are skipped).
pub fn batched_loss(cfg: &TrainConfig, tiles: &Descriptors, scans: &Descriptors, device: &Device) -> Option<f64> {
    let (n, d) = (tiles.len(), tiles.dim);
    let mut losses = Vec::new();
    for start in (0..n).step_by(cfg.batch_size) {
        let m = (n - start).min(cfg.batch_size);
        if m < 2 {
            continue;
        }
        let t = |x: &Descriptors| {
            Tensor::<2>::from_data(TensorData::new(x.values[start * d..(start + m) * d].to_vec(), [m, d]), device)
        };
        losses.push(cfg.loss.forward(t(tiles), t(scans)).into_scalar::<f32>() as f64);
    }
    (!losses.is_empty()).then(|| losses.iter().sum::<f64>() / losses.len() as f64)
}

/// What one epoch measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpochStats {
    pub epoch: usize,
    /// Steps done after this epoch, in all.
    pub step: usize,
    pub train_loss: f64,
    pub val_loss: Option<f64>,
    pub val_top1: Option<f64>,
    pub train_top1: Option<f64>,
    pub seconds: f64,
}

/// `state.json` of a checkpoint.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CheckpointState {
    pub stats: EpochStats,
    /// The best epoch so far and its metric value (lower is better: a top-1 share is negated).
    pub best: Option<(usize, f64)>,
}

/// What a training run did.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    pub epochs: Vec<EpochStats>,
    /// Loss of every step, in order (of this invocation; a resumed run starts after the checkpoint).
    pub losses: Vec<f64>,
    pub best: Option<(usize, f64)>,
    pub pairs: usize,
    pub run_dir: PathBuf,
}

/// The training sets, their pairs (set index, frame) and the validation set with its frames.
struct Sets {
    train: Vec<Set>,
    pairs: Vec<(usize, i32)>,
    val: Option<(Set, Vec<i32>)>,
}

/// The pairs (set index, frame) of the training sets and the validation set.
fn resolve_sets(shards: &ShardSet, cfg: &TrainConfig) -> Result<Sets> {
    let pairs_set = |name: &str| -> Result<Set> {
        let s = shards.set(name)?.clone();
        if s.kind != "pairs" {
            return Err(Error::Invalid {
                path: shards.dir.join("manifest.json"),
                msg: format!("set {name:?} is an {} set, training needs pairs sets", s.kind),
            });
        }
        Ok(s)
    };
    let names: Vec<String> = if cfg.train_sets.is_empty() {
        shards
            .manifest
            .sets
            .iter()
            .filter(|s| s.kind == "pairs" && Some(&s.name) != cfg.val_set.as_ref())
            .map(|s| s.name.clone())
            .collect()
    } else {
        cfg.train_sets.clone()
    };
    let sets: Vec<Set> = names.iter().map(|n| pairs_set(n)).collect::<Result<_>>()?;
    let pairs: Vec<(usize, i32)> =
        sets.iter().enumerate().flat_map(|(i, s)| shards.pair_frames(s).into_iter().map(move |f| (i, f))).collect();
    if pairs.len() < 2 || (cfg.drop_last && pairs.len() < cfg.batch_size) {
        return Err(Error::Invalid {
            path: shards.dir.join("manifest.json"),
            msg: format!(
                "the training sets [{}] hold {} pairs; training needs at least 2 and, with drop_last, a whole batch \
                 of {}",
                names.join(", "),
                pairs.len(),
                cfg.batch_size
            ),
        });
    }
    let val = match &cfg.val_set {
        Some(n) => {
            let s = pairs_set(n)?;
            let f = shards.pair_frames(&s);
            if f.is_empty() {
                return Err(Error::Invalid {
                    path: shards.dir.join("manifest.json"),
                    msg: format!("the validation set {n:?} has no pairs"),
                });
            }
            Some((s, f))
        }
        None => None,
    };
    Ok(Sets { train: sets, pairs, val })
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::io(path, e)
}

fn record_err(path: &Path) -> impl Fn(burn::store::RecordError) -> Error + '_ {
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
    TrainConfig::new().overridden(v).map_err(bad)
}

/// Load the network of a checkpoint folder (`config.json` + `model.bpk`) onto `device`.
pub fn load_model(dir: &Path, device: &Device) -> Result<(TrainConfig, Opal)> {
    let cfg = read_config(dir)?;
    let path = dir.join("model.bpk");
    if !path.exists() {
        return Err(Error::Invalid { path, msg: "no such checkpoint file".into() });
    }
    let model = cfg.model.init(device).map_err(|msg| Error::Invalid { path: dir.join("config.json"), msg })?;
    let model = model.try_load_file(&path).map_err(|e| Error::Invalid {
        path: path.clone(),
        msg: format!("does not fit the configuration in config.json: {e}"),
    })?;
    Ok((cfg, model))
}

/// Write a checkpoint folder atomically (a temporary folder, renamed when complete).
fn save_checkpoint(
    dir: &Path,
    cfg: &TrainConfig,
    model: &Opal,
    opt: Option<&ModuleOptimizer>,
    state: &CheckpointState,
) -> Result<()> {
    let parent = dir.parent().expect("checkpoint parent");
    std::fs::create_dir_all(parent).map_err(io(parent))?;
    let name = dir.file_name().expect("name").to_string_lossy().into_owned();
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    model.clone().save_file(tmp.join("model.bpk")).map_err(record_err(&tmp))?;
    if let Some(o) = opt {
        o.save(tmp.join("optimizer.bpk")).map_err(record_err(&tmp))?;
    }
    std::fs::write(tmp.join("config.json"), to_json(cfg)).map_err(io(&tmp))?;
    std::fs::write(tmp.join("state.json"), to_json(state)).map_err(io(&tmp))?;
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
fn to_json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string_pretty(v).expect("serialisable") + "\n"
}

/// Keep the lines of a CSV log whose first field (a number) is at most `max`.
fn truncate_log(path: &Path, max: usize) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let kept: String = text
        .lines()
        .enumerate()
        .filter(|(i, l)| *i == 0 || l.split(',').next().and_then(|v| v.parse::<usize>().ok()).is_some_and(|v| v <= max))
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    crate::util::output::write_atomic(path, |w| w.write_all(kept.as_bytes()))
}

fn append(path: &Path, header: &str, line: &str) -> Result<()> {
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(io(path))?;
    if new {
        writeln!(f, "{header}").map_err(io(path))?;
    }
    writeln!(f, "{line}").map_err(io(path))
}

fn opt_csv(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.6}")).unwrap_or_default()
}

/// Train on the shard set `shards_dir` into `run_dir` (`resume`: continue from its latest
/// checkpoint, which must have the same network configuration).
pub fn train(
    shards_dir: &Path,
    cfg: &TrainConfig,
    run_dir: &Path,
    resume: bool,
    verbose: bool,
) -> Result<TrainSummary> {
    cfg.validate().map_err(Error::Usage)?;
    let shards = ShardSet::open(shards_dir)?;
    shards.verify()?;
    let Sets { train: sets, pairs, val } = resolve_sets(&shards, cfg)?;
    std::fs::create_dir_all(run_dir).map_err(io(run_dir))?;
    let device = compute_device().autodiff();
    device.seed(cfg.seed);
    let mut model = cfg.model.init(&device).map_err(Error::Usage)?;
    let mut opt = AdamWConfig::new()
        .with_epsilon(1e-8)
        .with_weight_decay(cfg.weight_decay as f32)
        .with_grad_clipping(cfg.grad_clip_norm.map(|n| GradientClippingConfig::Norm(n as f32)))
        .init();
    let (mut start_epoch, mut step, mut best) = (0usize, 0usize, None::<(usize, f64)>);
    let (metrics, epochs_csv) = (run_dir.join("metrics.csv"), run_dir.join("epochs.csv"));
    if resume {
        let (dir, state) = latest_checkpoint(run_dir).ok_or_else(|| Error::Invalid {
            path: run_dir.join("checkpoints"),
            msg: "--resume: no complete checkpoint to resume from".into(),
        })?;
        let old = read_config(&dir)?;
        if old.model != cfg.model {
            return Err(Error::Invalid {
                path: dir.join("config.json"),
                msg: format!(
                    "the checkpoint is of another network configuration ({:?}), not the requested one ({:?})",
                    old.model, cfg.model
                ),
            });
        }
        model = model.try_load_file(dir.join("model.bpk")).map_err(record_err(&dir))?;
        opt = opt.load(dir.join("optimizer.bpk")).map_err(record_err(&dir))?;
        start_epoch = state.stats.epoch;
        step = state.stats.step;
        best = state.best;
        truncate_log(&metrics, step)?;
        truncate_log(&epochs_csv, start_epoch)?;
        if verbose {
            eprintln!("resuming after epoch {start_epoch} (step {step}) from {}", dir.display());
        }
    } else if latest_checkpoint(run_dir).is_some() {
        return Err(Error::Invalid {
            path: run_dir.into(),
            msg: "the folder already holds a run: continue it with --resume, or train into another folder".into(),
        });
    } else {
        for f in [&metrics, &epochs_csv] {
            let _ = std::fs::remove_file(f);
        }
    }
    std::fs::write(run_dir.join("config.json"), to_json(cfg)).map_err(io(run_dir))?;
    let per_epoch =
        if cfg.drop_last { pairs.len() / cfg.batch_size } else { pairs.len().div_ceil(cfg.batch_size) }.max(1);
    let total = cfg.max_steps.map_or(per_epoch * cfg.epochs, |m| m.min(per_epoch * cfg.epochs));
    let sampler = PolarResampler::new(model.grid(), &device);
    let plain = compute_device();
    let progress = if verbose { Progress::new("train", (total - step.min(total)) as u64) } else { Progress::hidden() };
    let (mut summary_epochs, mut losses) = (Vec::new(), Vec::new());
    let t_run = Instant::now();
    for epoch in start_epoch + 1..=cfg.epochs {
        if step >= total {
            break;
        }
        let t0 = Instant::now();
        let mut order = pairs.clone();
        Rng::derive(cfg.seed, epoch as u64).shuffle(&mut order);
        let batches: Vec<&[(usize, i32)]> = order
            .chunks(cfg.batch_size)
            .filter(|c| c.len() == cfg.batch_size || (!cfg.drop_last && c.len() >= 2))
            .collect();
        let mut epoch_losses = Vec::new();
        for (b, batch) in batches.iter().enumerate() {
            if step >= total {
                break;
            }
            let batch_pairs: Vec<Pair> = batch
                .par_iter()
                .enumerate()
                .map(|(i, &(s, f))| {
                    let p = load_pair(&shards, &sets[s], f)?;
                    let stream = ((epoch as u64) << 40) ^ ((b as u64) << 16) ^ i as u64;
                    let a = if cfg.augment {
                        Augmentation::draw(&mut Rng::derive(cfg.seed, stream))
                    } else {
                        Augmentation::NONE
                    };
                    Ok(p.augment(a))
                })
                .collect::<Result<_>>()?;
            let lr = cfg.lr_at(epoch - 1, step, total);
            let rasters: Vec<&[u8]> = batch_pairs.iter().map(|p| &p.raster[..]).collect();
            let rings: Vec<[u16; 360]> = batch_pairs.iter().map(|p| p.first_ring).collect();
            let scans = scan_inputs(batch_pairs.iter().map(|p| &p.scan));
            let osm = model.map_descriptors(&sampler, &rasters, &rings);
            let pc = model.lidar_descriptors(&scans, Rng::derive(cfg.seed, !(step as u64)).next_u64(), &device);
            let loss = cfg.loss.forward(osm, pc);
            let value = loss.clone().into_scalar::<f32>() as f64;
            step += 1;
            if !value.is_finite() {
                return Err(Error::Training(format!(
                    "step {step} (epoch {epoch}, batch {}): the loss is {value}; stopping (try a lower lr or \
                     --grad-clip-norm)",
                    b + 1
                )));
            }
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = opt.step(lr, model, grads);
            epoch_losses.push(value);
            losses.push(value);
            append(
                &metrics,
                "step,epoch,loss,lr,seconds",
                &format!("{step},{epoch},{value:.6},{lr:e},{:.3}", t_run.elapsed().as_secs_f64()),
            )?;
            progress.inc(1);
        }
        // validation and the epoch's checkpoint
        let valid = model.valid();
        let (val_loss, val_top1) = match &val {
            Some((s, frames)) => {
                let (t, sc) = pair_descriptors(&valid, &shards, s, frames, &plain)?;
                (batched_loss(cfg, &t, &sc, &plain), Some(own_tile_top1(&t, &sc, &plain)))
            }
            None => (None, None),
        };
        let train_top1 = if cfg.train_top1 {
            let mut t = Descriptors { dim: 0, values: vec![] };
            let mut sc = t.clone();
            for (i, s) in sets.iter().enumerate() {
                let frames: Vec<i32> = pairs.iter().filter(|p| p.0 == i).map(|p| p.1).collect();
                let (a, b) = pair_descriptors(&valid, &shards, s, &frames, &plain)?;
                (t.dim, sc.dim) = (a.dim, b.dim);
                t.values.extend(a.values);
                sc.values.extend(b.values);
            }
            Some(own_tile_top1(&t, &sc, &plain))
        } else {
            None
        };
        let train_loss = epoch_losses.iter().sum::<f64>() / epoch_losses.len().max(1) as f64;
        let stats =
            EpochStats { epoch, step, train_loss, val_loss, val_top1, train_top1, seconds: t0.elapsed().as_secs_f64() };
        let metric = match (cfg.select_best_by, val_loss, val_top1) {
            (Selection::Loss, Some(l), _) => Some(l),
            (Selection::Top1, _, Some(t)) => Some(-t),
            _ if val.is_none() => Some(train_loss),
            _ => None,
        };
        let improved = metric.is_some_and(|m| best.is_none_or(|(_, b)| m < b));
        if improved {
            best = metric.map(|m| (epoch, m));
        }
        let state = CheckpointState { stats: stats.clone(), best };
        save_checkpoint(&checkpoint_dir(run_dir, epoch), cfg, &model, Some(&opt), &state)?;
        if cfg.keep_checkpoints > 0 && epoch > cfg.keep_checkpoints {
            let _ = std::fs::remove_dir_all(checkpoint_dir(run_dir, epoch - cfg.keep_checkpoints));
        }
        if improved {
            save_checkpoint(&run_dir.join("best"), cfg, &model, None, &state)?;
        }
        append(
            &epochs_csv,
            "epoch,step,train_loss,val_loss,val_top1,train_top1,seconds",
            &format!(
                "{epoch},{step},{train_loss:.6},{},{},{},{:.3}",
                opt_csv(val_loss),
                opt_csv(val_top1),
                opt_csv(train_top1),
                stats.seconds
            ),
        )?;
        if verbose {
            progress.suspend(|| {
                eprintln!(
                    "epoch {epoch}/{}: {} steps, train loss {train_loss:.4}{}{}{}, {:.1} s{}",
                    cfg.epochs,
                    epoch_losses.len(),
                    val_loss.map(|v| format!(", val loss {v:.4}")).unwrap_or_default(),
                    val_top1.map(|v| format!(", val top-1 {:.1} %", v * 100.0)).unwrap_or_default(),
                    train_top1.map(|v| format!(", train top-1 {:.1} %", v * 100.0)).unwrap_or_default(),
                    stats.seconds,
                    if improved { " (best)" } else { "" }
                )
            });
        }
        summary_epochs.push(stats);
    }
    progress.finish();
    Ok(TrainSummary { epochs: summary_epochs, losses, best, pairs: pairs.len(), run_dir: run_dir.into() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_overrides_the_defaults_and_rejects_unknown_keys() {
        let p = Path::new("run.toml");
        let cfg = TrainConfig::from_toml(
            "epochs = 3\nbatch_size = 4\nschedule = \"Cosine\"\n[model]\nrings = 120\nsectors = 90\n\
             widths = [16, 32, 64, 128]\nproposals = 15\nheads = 4\n",
            p,
        )
        .unwrap();
        assert_eq!((cfg.epochs, cfg.batch_size, cfg.schedule), (3, 4, Schedule::Cosine));
        assert_eq!(cfg.model.rings, 120);
        assert_eq!(cfg.lr, 1e-3, "unset keys keep their defaults");
        assert_eq!(cfg.model.descriptor(), 512);
        let e = TrainConfig::from_toml("epoch = 3\n", p).unwrap_err().to_string();
        assert!(e.contains("run.toml") && e.contains("unknown key \"epoch\""), "{e}");
        let e = TrainConfig::from_toml("[model]\nrings = 100\n", p).unwrap_err().to_string();
        assert!(e.contains("does not divide"), "{e}");
        let e = TrainConfig::from_toml("[model]\nrings = 240\n", p).unwrap_err().to_string();
        assert!(e.contains("proposals must be 15"), "{e}");
    }

    #[test]
    fn schedules() {
        let c = TrainConfig::new();
        assert_eq!(c.lr_at(7, 100, 1000), 1e-3);
        let s = TrainConfig::new().with_schedule(Schedule::Step).with_step_size(2);
        assert!((s.lr_at(5, 0, 10) - 1e-5).abs() < 1e-12);
        let cos = TrainConfig::new().with_schedule(Schedule::Cosine);
        assert_eq!(cos.lr_at(0, 0, 10), 1e-3);
        assert!((cos.lr_at(0, 5, 10) - 5e-4).abs() < 1e-12);
        assert!(cos.lr_at(0, 10, 10).abs() < 1e-12);
    }
}
