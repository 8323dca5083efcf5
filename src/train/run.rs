//! The training loop: seeded shuffles and augmentations, AdamW steps, per-step and per-epoch logs,
//! validation, and a checkpoint per epoch (resumable) with the best one kept apart.

use super::batches::epoch_batches;
use super::checkpoint::{
    checkpoint_dir, io, latest_checkpoint, read_config, record_err, save_checkpoint, to_json, CheckpointState,
    EpochStats,
};
use super::config::{Selection, TrainConfig};
use super::positives::{training_scans, Scans, TrainScan};
use super::validation::{batched_loss, own_tile_top1, pair_descriptors, road_recall};
use crate::error::{Error, Result};
use crate::net::augment::{Augmentation, Pair};
use crate::net::batch::{scan_inputs, PolarResampler};
use crate::net::model::Opal;
use crate::net::retrieval::Descriptors;
use crate::shards::{Set, SetKind, ShardSet};
use crate::util::progress::Progress;
use crate::util::rng::Rng;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rayon::prelude::*;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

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

/// The training sets, their scans and the validation set with its frames.
struct Sets {
    train: Vec<Set>,
    pairs: Vec<TrainScan>,
    val: Option<(Set, Vec<i32>)>,
}

/// The set `name` of `shards`, which must be of `kind`.
fn set_of_kind(shards: &ShardSet, name: &str, kind: SetKind, role: &str) -> Result<Set> {
    let s = shards.set(name)?.clone();
    if s.kind != kind {
        return Err(Error::Invalid {
            path: shards.dir.join("manifest.json"),
            msg: format!("set {name:?} is a {} set, {role} needs {kind} sets", s.kind),
        });
    }
    Ok(s)
}

/// The scans of the training sets and the validation set.
fn resolve_sets(shards: &ShardSet, cfg: &TrainConfig, verbose: bool) -> Result<Sets> {
    let pairs_set = |name: &str| set_of_kind(shards, name, SetKind::Pairs, "validation");
    let names: Vec<String> = if cfg.train_sets.is_empty() {
        shards
            .manifest
            .sets
            .iter()
            .filter(|s| s.kind == SetKind::Pairs && Some(&s.name) != cfg.val_set.as_ref())
            .map(|s| s.name.clone())
            .collect()
    } else {
        cfg.train_sets.clone()
    };
    let sets: Vec<Set> = names.iter().map(|n| shards.set(n).cloned()).collect::<Result<_>>()?;
    let Scans { scans: pairs, without_positive } = training_scans(shards, &sets, cfg)?;
    if verbose && without_positive > 0 {
        eprintln!(
            "{without_positive} scans of the road-database sets have no tile within {} m and are left out",
            cfg.positive_radius_m
        );
    }
    for n in &cfg.val_road_sets {
        set_of_kind(shards, n, SetKind::Eval, "road validation")?;
    }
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

/// The network of a run or checkpoint folder of this project, which must have `cfg`'s network
/// configuration: a warm start (the optimiser and the step count start afresh).
fn warm_start(path: &Path, cfg: &TrainConfig, device: &Device) -> Result<crate::net::model::Opal> {
    let dir = super::checkpoint::checkpoint_of(path);
    let (old, model) = super::checkpoint::load_model(&dir, device)?;
    same_network(&dir, &old, cfg, "init_from: a network of another configuration")?;
    Ok(model)
}

/// Refuse a checkpoint (`dir`, of configuration `old`) whose network is not `cfg`'s; `what` says
/// what it is then.
fn same_network(dir: &Path, old: &TrainConfig, cfg: &TrainConfig, what: &str) -> Result<()> {
    if old.model == cfg.model {
        return Ok(());
    }
    Err(Error::Invalid {
        path: dir.join("config.json"),
        msg: format!("{what} ({:?}), not the requested one ({:?})", old.model, cfg.model),
    })
}

/// The kill tests' fault-injection point: stop the run at once ([`Error::Interrupted`]), as a
/// kill would, after this many steps in all.
pub const ABORT_VAR: &str = "OPAL_ABORT_AFTER_STEPS";

/// Train on the shard set `shards_dir` into `run_dir` on `device` (the steps run on its autodiff
/// wrapper); `resume`: continue from the latest checkpoint, which must have the same network
/// configuration.
pub fn train(
    shards_dir: &Path,
    cfg: &TrainConfig,
    run_dir: &Path,
    resume: bool,
    device: &Device,
    verbose: bool,
) -> Result<TrainSummary> {
    let cpu_at_start = crate::util::cpu::cpu_seconds().unwrap_or(0.0);
    cfg.validate()?;
    if let Some(p) = cfg.init_from.as_ref().filter(|p| !super::checkpoint::is_own(p) && !cfg.model.is_reference()) {
        return Err(Error::Config(format!(
            "init_from {} holds the reference's weights: the network must have the reference's architecture",
            p.display()
        )));
    }
    let inputs: Vec<&Path> = std::iter::once(shards_dir).chain(cfg.init_from.as_deref()).collect();
    let _claim = crate::util::job::claim(&crate::util::job::TRAINING_RUN, run_dir, &inputs)?;
    // the parameters with their gradients and AdamW's moments, and one first-stage activation
    // of each branch per pair: a lower bound of what training takes
    let m = &cfg.model;
    let activations = (cfg.batch_size as u64 * 2 * 4).saturating_mul((m.widths[0] * m.rings * m.sectors) as u64);
    m.check_memory(16, activations, "training the network")?;
    let shards = ShardSet::open(shards_dir)?;
    shards.verify()?;
    let sets = resolve_sets(&shards, cfg, verbose)?;
    let autodiff = device.clone().autodiff();
    autodiff.seed(cfg.seed);
    let mut model = initial_model(cfg, resume, &autodiff)?;
    let mut opt: ModuleOptimizer = AdamWConfig::new()
        .with_epsilon(1e-8)
        .with_weight_decay(cfg.weight_decay as f32)
        .with_grad_clipping(cfg.grad_clip_norm.map(|n| GradientClippingConfig::Norm(n as f32)))
        .init();
    let run = Run {
        cfg,
        run_dir,
        shards: &shards,
        sets: &sets,
        plain: device,
        sampler: PolarResampler::new(model.grid(), &autodiff),
        device: autodiff,
        metrics: run_dir.join("metrics.csv"),
        epochs_csv: run_dir.join("epochs.csv"),
        verbose,
    };
    let (Start { epoch: start_epoch, mut step, mut best, cpu_before }, resumed) = run.start(model, opt, resume)?;
    (model, opt) = resumed;
    std::fs::write(run_dir.join("config.json"), to_json(cfg)).map_err(io(run_dir))?;
    let total = run.total_steps();
    let abort_after: Option<usize> = std::env::var(ABORT_VAR).ok().and_then(|v| v.parse().ok());
    let progress = if verbose { Progress::new("train", (total - step.min(total)) as u64) } else { Progress::hidden() };
    let (mut summary_epochs, mut losses) = (Vec::new(), Vec::new());
    let t_run = Instant::now();
    for epoch in start_epoch + 1..=cfg.epochs {
        if step >= total {
            break;
        }
        let t0 = Instant::now();
        let mut epoch_losses = Vec::new();
        let alike = if cfg.mine_batches {
            let described = super::mining::describe(&model.valid(), &shards, &sets.train, &sets.pairs, device)?;
            if verbose {
                let (n, secs) = (sets.pairs.len(), t0.elapsed().as_secs_f64());
                eprintln!("epoch {epoch}: described the {n} training scans for batches of look-alikes in {secs:.1} s");
            }
            Some(described)
        } else {
            None
        };
        for (b, batch) in epoch_batches(&sets.pairs, cfg, epoch, alike.as_ref()).iter().enumerate() {
            if step >= total {
                break;
            }
            let lr = cfg.lr_at(epoch - 1, step, total);
            let value;
            (model, value) = run.step(model, &mut opt, StepAt { epoch, batch: b, step }, batch, lr)?;
            step += 1;
            epoch_losses.push(value);
            losses.push(value);
            let line = format!("{step},{epoch},{value:.6},{lr:e},{:.3}", t_run.elapsed().as_secs_f64());
            append(&run.metrics, "step,epoch,loss,lr,seconds", &line)?;
            progress.inc(1);
            crate::util::job::abort_point(abort_after, step, "steps")?;
        }
        let cpu_offset = cpu_before - cpu_at_start;
        let done = EpochDone { epoch, step, losses: &epoch_losses, seconds: t0.elapsed().as_secs_f64(), cpu_offset };
        summary_epochs.push(run.finish_epoch(&model, &opt, done, &mut best, &progress)?);
    }
    progress.finish();
    Ok(TrainSummary { epochs: summary_epochs, losses, best, pairs: sets.pairs.len(), run_dir: run_dir.into() })
}

/// The network a run starts from: a warm start from a run of this project or the reference's
/// weights (`init_from`, unless resuming: the checkpoint's weights replace them), or new.
fn initial_model(cfg: &TrainConfig, resume: bool, device: &Device) -> Result<Opal> {
    Ok(match &cfg.init_from {
        Some(path) if !resume && super::checkpoint::is_own(path) => warm_start(path, cfg, device)?,
        Some(path) if !resume => {
            let net = crate::net::exchange::import_reference(path, device)?.model;
            Opal {
                points_per_scan: cfg.model.points_per_scan,
                max_points_per_voxel: cfg.model.max_points_per_voxel,
                ..net
            }
        }
        _ => cfg.model.init(device)?,
    })
}

/// What every step and epoch of a run reads.
struct Run<'a> {
    cfg: &'a TrainConfig,
    run_dir: &'a Path,
    shards: &'a ShardSet,
    sets: &'a Sets,
    /// The device without autodiff (validation), and with it (the steps).
    plain: &'a Device,
    device: Device,
    sampler: PolarResampler,
    /// The per-step and per-epoch logs.
    metrics: PathBuf,
    epochs_csv: PathBuf,
    verbose: bool,
}

/// Where a run starts: after `epoch` epochs and `step` steps, with the best epoch so far and
/// its selection metric, and the CPU time the invocations before this one spent.
struct Start {
    epoch: usize,
    step: usize,
    best: Option<(usize, f64)>,
    cpu_before: f64,
}

/// Which step: its epoch (from 1), its batch in the epoch and the steps done before it.
#[derive(Clone, Copy)]
struct StepAt {
    epoch: usize,
    batch: usize,
    step: usize,
}

/// An epoch whose steps are done: the steps done in all after it, its losses and its time, and
/// what turns the process's CPU time into the run's (the invocations before this one, less
/// what the process had spent before this invocation).
struct EpochDone<'a> {
    epoch: usize,
    step: usize,
    losses: &'a [f64],
    seconds: f64,
    cpu_offset: f64,
}

impl Run<'_> {
    /// The steps of the run: whole epochs of batches, or `max_steps`.
    fn total_steps(&self) -> usize {
        let (n, batch) = (self.sets.pairs.len(), self.cfg.batch_size);
        let per_epoch = if self.cfg.drop_last { n / batch } else { n.div_ceil(batch) }.max(1);
        self.cfg.max_steps.map_or(per_epoch * self.cfg.epochs, |m| m.min(per_epoch * self.cfg.epochs))
    }

    /// Resume from the latest checkpoint (its weights and optimizer state replacing `model`'s
    /// and `opt`'s, the logs cut back to it), or start afresh in a folder that holds no run.
    fn start(&self, model: Opal, opt: ModuleOptimizer, resume: bool) -> Result<(Start, (Opal, ModuleOptimizer))> {
        let run_dir = self.run_dir;
        if !resume {
            if latest_checkpoint(run_dir).is_some() {
                return Err(Error::Invalid {
                    path: run_dir.into(),
                    msg: "the folder already holds a run: resume it, or train into another folder".into(),
                });
            }
            for f in [&self.metrics, &self.epochs_csv] {
                let _ = std::fs::remove_file(f);
            }
            return Ok((Start { epoch: 0, step: 0, best: None, cpu_before: 0.0 }, (model, opt)));
        }
        let (dir, state) = latest_checkpoint(run_dir).ok_or_else(|| Error::Invalid {
            path: run_dir.join("checkpoints"),
            msg: "no complete checkpoint to resume from".into(),
        })?;
        same_network(&dir, &read_config(&dir)?, self.cfg, "the checkpoint is of another network configuration")?;
        let model = model.try_load_file(dir.join("model.bpk")).map_err(record_err(&dir))?;
        let opt = opt.load(dir.join("optimizer.bpk")).map_err(record_err(&dir))?;
        let start = Start {
            epoch: state.stats.epoch,
            step: state.stats.step,
            best: state.best,
            cpu_before: state.stats.cpu_seconds.unwrap_or(0.0),
        };
        truncate_log(&self.metrics, start.step)?;
        truncate_log(&self.epochs_csv, start.epoch)?;
        if self.verbose {
            eprintln!("resuming after epoch {} (step {}) from {}", start.epoch, start.step, dir.display());
        }
        Ok((start, (model, opt)))
    }

    /// One AdamW step on the pairs `batch` (indices into the training scans), augmented as the
    /// seed says: the model after it and the step's loss.
    fn step(
        &self,
        model: Opal,
        opt: &mut ModuleOptimizer,
        at: StepAt,
        batch: &[usize],
        lr: f64,
    ) -> Result<(Opal, f64)> {
        let (cfg, pairs) = (self.cfg, &self.sets.pairs);
        let batch_pairs: Vec<Pair> = batch
            .par_iter()
            .enumerate()
            .map(|(i, &k)| {
                let p = pairs[k].load(self.shards, &self.sets.train, cfg.seed, at.epoch, k)?;
                let stream = ((at.epoch as u64) << 40) ^ ((at.batch as u64) << 16) ^ i as u64;
                let a = if cfg.augment {
                    Augmentation::draw(&mut Rng::derive(cfg.seed, stream))
                } else {
                    Augmentation::NONE
                };
                Ok(p.augment(a))
            })
            .collect::<Result<_>>()?;
        let rasters: Vec<&[u8]> = batch_pairs.iter().map(|p| &p.raster[..]).collect();
        let rings: Vec<[u16; 360]> = batch_pairs.iter().map(|p| p.first_ring).collect();
        let scans = scan_inputs(batch_pairs.iter().map(|p| &p.scan));
        let osm = model.map_descriptors(&self.sampler, &rasters, &rings);
        let seed = Rng::derive(cfg.seed, !(at.step as u64)).next_u64();
        let pc = model.lidar_descriptors(&scans, seed, &self.device);
        let loss = cfg.loss.forward(osm, pc);
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !value.is_finite() {
            return Err(Error::Training(format!(
                "step {} (epoch {}, batch {}): the loss is {value}; stopping (try a lower lr or a gradient clip)",
                at.step + 1,
                at.epoch,
                at.batch + 1
            )));
        }
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        Ok((opt.step(lr, model, grads), value))
    }

    /// The end of an epoch: its validation, its checkpoint (and the best one's, when it is the
    /// best by the selection metric), its row of `epochs.csv` and the curves' picture.
    fn finish_epoch(
        &self,
        model: &Opal,
        opt: &ModuleOptimizer,
        done: EpochDone,
        best: &mut Option<(usize, f64)>,
        progress: &Progress,
    ) -> Result<EpochStats> {
        let (cfg, run_dir, plain, EpochDone { epoch, step, losses, seconds, cpu_offset }) =
            (self.cfg, self.run_dir, self.plain, done);
        let valid = model.valid();
        let (val_loss, val_top1) = match &self.sets.val {
            Some((s, frames)) => {
                let (t, sc) = pair_descriptors(&valid, self.shards, s, frames, plain)?;
                (batched_loss(cfg, &t, &sc, plain), Some(own_tile_top1(&t, &sc, plain)))
            }
            None => (None, None),
        };
        let val_recall = (!cfg.val_road_sets.is_empty())
            .then(|| road_recall(&valid, self.shards, &cfg.val_road_sets, plain))
            .transpose()?;
        let train_top1 = if cfg.train_top1 {
            let (mut t, mut sc) = (Descriptors::new(), Descriptors::new());
            for (i, s) in self.sets.train.iter().enumerate().filter(|(_, s)| s.kind == SetKind::Pairs) {
                let frames: Vec<i32> = self.sets.pairs.iter().filter(|p| p.set == i).map(|p| p.frame).collect();
                let (a, b) = pair_descriptors(&valid, self.shards, s, &frames, plain)?;
                t.append(a);
                sc.append(b);
            }
            Some(own_tile_top1(&t, &sc, plain))
        } else {
            None
        };
        let train_loss = losses.iter().sum::<f64>() / losses.len().max(1) as f64;
        let cpu_seconds = crate::util::cpu::cpu_seconds().map(|c| c + cpu_offset);
        let stats =
            EpochStats { epoch, step, train_loss, val_loss, val_top1, val_recall, train_top1, seconds, cpu_seconds };
        let metric = match (cfg.select_best_by, val_loss, val_top1, val_recall) {
            (Selection::Loss, Some(l), _, _) => Some(l),
            (Selection::Top1, _, Some(t), _) => Some(-t),
            (Selection::Recall, _, _, Some(r)) => Some(-r),
            _ if self.sets.val.is_none() && val_recall.is_none() => Some(train_loss),
            _ => None,
        };
        let improved = metric.is_some_and(|m| best.is_none_or(|(_, b)| m < b));
        if improved {
            *best = metric.map(|m| (epoch, m));
        }
        let state = CheckpointState { stats: stats.clone(), best: *best };
        save_checkpoint(&checkpoint_dir(run_dir, epoch), cfg, model, Some(opt), &state)?;
        if cfg.keep_checkpoints > 0 && epoch > cfg.keep_checkpoints {
            let _ = std::fs::remove_dir_all(checkpoint_dir(run_dir, epoch - cfg.keep_checkpoints));
        }
        if improved {
            save_checkpoint(&run_dir.join("best"), cfg, model, None, &state)?;
        }
        append(
            &self.epochs_csv,
            "epoch,step,train_loss,val_loss,val_top1,val_recall,train_top1,seconds,cpu_seconds",
            &format!(
                "{epoch},{step},{train_loss:.6},{},{},{},{},{:.3},{}",
                opt_csv(val_loss),
                opt_csv(val_top1),
                opt_csv(val_recall),
                opt_csv(train_top1),
                stats.seconds,
                opt_csv(cpu_seconds)
            ),
        )?;
        super::curves::write_picture(&[super::curves::read(run_dir, "")?], &run_dir.join("training.png"))?;
        if self.verbose {
            progress.suspend(|| {
                eprintln!(
                    "epoch {epoch}/{}: {} steps, train loss {train_loss:.4}{}{}{}{}, {:.1} s{}",
                    cfg.epochs,
                    losses.len(),
                    val_loss.map(|v| format!(", val loss {v:.4}")).unwrap_or_default(),
                    val_top1.map(|v| format!(", val top-1 {:.1} %", v * 100.0)).unwrap_or_default(),
                    val_recall.map(|v| format!(", val recall@5m {:.1} %", v * 100.0)).unwrap_or_default(),
                    train_top1.map(|v| format!(", train top-1 {:.1} %", v * 100.0)).unwrap_or_default(),
                    stats.seconds,
                    if improved { " (best)" } else { "" }
                )
            });
        }
        Ok(stats)
    }
}
