//! `opal-train`: train and evaluate the OPAL network on shards of `opal-build shards`.

use anyhow::{Context, Result};
use burn::prelude::Device;
use clap::{Args, Parser, Subcommand};
use opal::eval::baseline::building::{Building, Key};
use opal::eval::baseline::scan_context::ScanContext;
use opal::eval::baseline::{Baseline, BaselineConfig};
use opal::eval::{compare, embed, evaluate, EvalJob, Method};
use opal::net::model::{Aggregator, Opal, OpalConfig};
use opal::train::{checkpoint_of, load_model, train, Schedule, TrainConfig};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[path = "common/alloc.rs"]
mod alloc;

#[derive(Parser)]
#[command(name = "opal-train", version, about = "Train and evaluate the OPAL network on Parquet shards")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train on the `pairs` sets of a shard set: circle loss, AdamW, a checkpoint per epoch.
    ///
    /// The configuration is the reference's unless --config (a TOML file, every key optional)
    /// or the flags below change it; flags override the file.
    Train(Box<TrainArgs>),
    /// Evaluate a checkpoint or a baseline on a set: Recall@1/5/10 m of the top-1, top-5 and
    /// top-1 % results, their upper bounds, the recall@N curve, a per-query table and pictures.
    ///
    /// --methods evaluates several on the set, each into OUT/METHOD/, and writes one table
    /// (OUT/comparison.csv) and one picture of their recall curves (OUT/comparison.png).
    Eval(Box<EvalArgs>),
    /// Write a method's descriptors of a set's scans and tiles to a Parquet file.
    Embed(Box<EmbedArgs>),
    /// Draw the curves of finished runs or evaluations in one picture.
    ///
    /// Training runs (folders with epochs.csv) give the loss and validation curves; evaluations
    /// (folders with metrics.json, of one set) give the recall@N curves at 1, 5 and 10 m.
    Plot(PlotArgs),
}

#[derive(Args)]
struct PlotArgs {
    /// Run or evaluation folders, all of one kind, each labelled with its folder's name or LABEL.
    #[arg(required = true, value_name = "[LABEL=]DIR")]
    dirs: Vec<String>,
    /// Output picture (PNG).
    #[arg(long, value_name = "FILE.png")]
    out: PathBuf,
    /// Print nothing but errors.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(Args)]
struct TrainArgs {
    /// Shard set folder (from `opal-build shards`).
    #[arg(long, value_name = "DIR")]
    shards: PathBuf,
    /// Training configuration (TOML; see the README for the keys).
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    /// Run folder: config.json, metrics.csv, epochs.csv, checkpoints/, best/.
    #[arg(long, value_name = "RUN_DIR")]
    out: PathBuf,
    /// Continue from the run folder's latest checkpoint (same network configuration).
    #[arg(long)]
    resume: bool,
    /// The small network configuration (120 x 90 grid, 16384 points per scan, widths 16-128, 512-D descriptor).
    #[arg(long)]
    small: bool,
    /// Epochs (default 50).
    #[arg(long, value_name = "N")]
    epochs: Option<usize>,
    /// Pairs per batch; the other pairs of a batch are each pair's negatives (default 16).
    #[arg(long, value_name = "N")]
    batch_size: Option<usize>,
    /// Stop after this many steps in all.
    #[arg(long, value_name = "N")]
    max_steps: Option<usize>,
    /// AdamW learning rate (default 1e-3).
    #[arg(long, value_name = "LR")]
    lr: Option<f64>,
    /// AdamW weight decay (default 0.01, the reference's effective value).
    #[arg(long, value_name = "WD")]
    weight_decay: Option<f64>,
    /// Learning-rate schedule (default constant, as the reference effectively trains).
    #[arg(long, value_enum)]
    schedule: Option<Schedule>,
    /// Clip gradients to this global L2 norm.
    #[arg(long, value_name = "NORM")]
    grad_clip_norm: Option<f64>,
    /// Seed of the initialisation, the shuffling and the augmentations (default 42).
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// Train without the random yaw / rot90 / flip augmentations.
    #[arg(long)]
    no_augment: bool,
    /// `pairs` sets to train on (default: all but the validation set); repeat for several.
    #[arg(long = "train-set", value_name = "NAME")]
    train_sets: Vec<String>,
    /// A `pairs` set to validate on after every epoch (picks the best checkpoint).
    #[arg(long, value_name = "NAME")]
    val_set: Option<String>,
    /// Also measure the train-set top-1 retrieval every epoch.
    #[arg(long)]
    train_top1: bool,
    /// The descriptor head (ARF in the reference).
    #[arg(long, value_enum)]
    aggregator: Option<Aggregator>,
    /// Points kept per scan, at random (0: all).
    #[arg(long, value_name = "N")]
    points_per_scan: Option<usize>,
    /// Leave the visibility masks out of the network input.
    #[arg(long)]
    no_visibility: bool,
    /// Print nothing but errors.
    #[arg(long, short)]
    quiet: bool,
}

/// A place-recognition method.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum MethodName {
    /// The network (needs --model).
    Opal,
    /// Building descriptors, every tile ranked by the shift distance.
    Building1,
    /// Building descriptors, the key's nearest candidates re-ranked by the shift distance.
    Building2,
    /// Scan Context: the ring key's nearest candidates re-ranked by the column-shift distance.
    ScanContext,
}

impl MethodName {
    fn baseline(self) -> Option<Baseline> {
        match self {
            MethodName::Opal => None,
            MethodName::Building1 => Some(Baseline::Building1),
            MethodName::Building2 => Some(Baseline::Building2),
            MethodName::ScanContext => Some(Baseline::ScanContext),
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum KeyName {
    /// Shares of the bins per distance slice, and of the empty bins.
    Histogram,
    /// The distances sorted.
    Sorted,
}

/// The baselines' parameters (defaults: the README's section on the baselines).
#[derive(Args)]
#[command(next_help_heading = "Baselines")]
struct BaselineArgs {
    /// Building: angular bins over the full turn.
    #[arg(long, value_name = "N", default_value_t = 360)]
    building_bins: usize,
    /// Building: the reach, m (buildings farther away are empty bins).
    #[arg(long, value_name = "M", default_value_t = 50.0)]
    building_range: f32,
    /// Building²: the rotation-invariant key of the first stage.
    #[arg(long, value_enum, default_value_t = KeyName::Histogram)]
    building_key: KeyName,
    /// Building²: slices of the histogram key.
    #[arg(long, value_name = "N", default_value_t = 10)]
    key_slices: usize,
    /// Building² and Scan Context: candidates the key retrieves for re-ranking (default: as
    /// many as the metrics read, max(25, top-1 % k)).
    #[arg(long, value_name = "N")]
    candidates: Option<usize>,
    /// Scan Context: rings.
    #[arg(long, value_name = "N", default_value_t = 20)]
    sc_rings: usize,
    /// Scan Context: sectors.
    #[arg(long, value_name = "N", default_value_t = 60)]
    sc_sectors: usize,
    /// Scan Context: radius of the outer ring, m (the paper's 80 m reaches past a tile's 50 m).
    #[arg(long, value_name = "M", default_value_t = 50.0)]
    sc_range: f32,
}

impl BaselineArgs {
    fn config(&self) -> Result<BaselineConfig> {
        let positive = [
            ("--building-bins", self.building_bins),
            ("--key-slices", self.key_slices),
            ("--candidates", self.candidates.unwrap_or(1)),
            ("--sc-rings", self.sc_rings),
            ("--sc-sectors", self.sc_sectors),
        ];
        if let Some((name, _)) = positive.iter().find(|p| p.1 == 0) {
            anyhow::bail!("{name} must be at least 1");
        }
        for (name, v) in [("--building-range", self.building_range), ("--sc-range", self.sc_range)] {
            anyhow::ensure!(v.is_finite() && v > 0.0, "{name} must be a positive distance, not {v}");
        }
        Ok(BaselineConfig {
            building: Building { bins: self.building_bins, max_range: self.building_range },
            key: match self.building_key {
                KeyName::Histogram => Key::Histogram { slices: self.key_slices },
                KeyName::Sorted => Key::Sorted,
            },
            candidates: self.candidates,
            scan_context: ScanContext { rings: self.sc_rings, sectors: self.sc_sectors, max_range: self.sc_range },
        })
    }
}

#[derive(Args)]
struct EvalArgs {
    /// The method to evaluate.
    #[arg(long, value_enum, default_value_t = MethodName::Opal, conflicts_with = "methods")]
    method: MethodName,
    /// Several methods, comma-separated (for example opal,building1,building2,scan-context).
    #[arg(long, value_enum, value_delimiter = ',', value_name = "M,M,...")]
    methods: Vec<MethodName>,
    /// For opal: a checkpoint folder (run/checkpoints/epoch-NNNN or run/best) or a run folder
    /// (its best).
    #[arg(long, value_name = "CKPT")]
    model: Option<PathBuf>,
    /// Shard set folder (from `opal-build shards`).
    #[arg(long, value_name = "DIR")]
    shards: PathBuf,
    /// The set to evaluate (an `eval` set: scans + road database; or a `pairs` set).
    #[arg(long, value_name = "NAME")]
    set: String,
    /// Output folder: metrics.json, recall_curve.csv/png, queries.csv, trajectory.png.
    #[arg(long, value_name = "EVAL_DIR")]
    out: PathBuf,
    /// Rotate every query scan by a random yaw drawn from this seed (OPAL-Rot).
    #[arg(long, value_name = "SEED")]
    rotate_queries: Option<u64>,
    /// Tile database folder whose preview.png is the background of trajectory.png.
    #[arg(long, value_name = "DB_DIR")]
    map: Option<PathBuf>,
    #[command(flatten)]
    baselines: BaselineArgs,
    /// Print the recall table only.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(Args)]
struct EmbedArgs {
    /// The method whose descriptors to write.
    #[arg(long, value_enum, default_value_t = MethodName::Opal)]
    method: MethodName,
    /// For opal: a checkpoint folder or a run folder.
    #[arg(long, value_name = "CKPT", conflicts_with = "reference_weights")]
    model: Option<PathBuf>,
    /// For opal: the reference's sharded safetensors (folder with weights.safetensors.index.json).
    #[arg(long, value_name = "DIR")]
    reference_weights: Option<PathBuf>,
    /// Shard set folder (from `opal-build shards`).
    #[arg(long, value_name = "DIR")]
    shards: PathBuf,
    /// The set whose scans and tiles to describe.
    #[arg(long, value_name = "NAME")]
    set: String,
    /// Output Parquet file (schemas/descriptors.json), written atomically.
    #[arg(long, value_name = "FILE.parquet")]
    out: PathBuf,
    #[command(flatten)]
    baselines: BaselineArgs,
    /// Print nothing but errors.
    #[arg(long, short)]
    quiet: bool,
}

fn train_config(a: &TrainArgs) -> Result<TrainConfig> {
    let mut cfg = match &a.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("{}", p.display()))?;
            TrainConfig::from_toml(&text, p)?
        }
        None => TrainConfig::new(),
    };
    if a.small {
        cfg.model = OpalConfig::small();
    }
    macro_rules! set {
        ($field:ident) => {
            if let Some(v) = a.$field.clone() {
                cfg.$field = v;
            }
        };
    }
    set!(epochs);
    set!(batch_size);
    set!(lr);
    set!(weight_decay);
    set!(seed);
    cfg.max_steps = a.max_steps.or(cfg.max_steps);
    cfg.grad_clip_norm = a.grad_clip_norm.or(cfg.grad_clip_norm);
    cfg.val_set = a.val_set.clone().or(cfg.val_set);
    if !a.train_sets.is_empty() {
        cfg.train_sets = a.train_sets.clone();
    }
    cfg.schedule = a.schedule.unwrap_or(cfg.schedule);
    cfg.model.aggregator = a.aggregator.unwrap_or(cfg.model.aggregator);
    if let Some(n) = a.points_per_scan {
        cfg.model.points_per_scan = Some(n);
    }
    cfg.augment &= !a.no_augment;
    cfg.model.visibility &= !a.no_visibility;
    cfg.train_top1 |= a.train_top1;
    cfg.validate()?;
    Ok(cfg)
}

fn run_train(a: TrainArgs) -> Result<()> {
    let cfg = train_config(&a)?;
    let t0 = Instant::now();
    let s = train(&a.shards, &cfg, &a.out, a.resume, &compute_device(), !a.quiet)?;
    if !a.quiet {
        let (first, last) = (s.losses.first(), s.losses.last());
        eprintln!(
            "trained {} epochs ({} steps) on {} pairs in {:.1} s: loss {} -> {}; best epoch {}; wrote {}",
            s.epochs.len(),
            s.losses.len(),
            s.pairs,
            t0.elapsed().as_secs_f64(),
            first.map_or("-".into(), |v| format!("{v:.4}")),
            last.map_or("-".into(), |v| format!("{v:.4}")),
            s.best.map_or("-".into(), |b| b.0.to_string()),
            s.run_dir.display()
        );
    }
    Ok(())
}

/// The network of `--model` (or `--reference-weights`) with the folder it came from, when the
/// methods need it.
fn network(
    methods: &[MethodName],
    model: Option<&PathBuf>,
    reference: Option<&PathBuf>,
    device: &Device,
) -> Result<Option<(Opal, PathBuf)>> {
    if !methods.contains(&MethodName::Opal) {
        anyhow::ensure!(model.is_none() && reference.is_none(), "--model is for the opal method only");
        return Ok(None);
    }
    Ok(Some(match (model, reference) {
        (Some(m), _) => {
            let ckpt = checkpoint_of(m);
            (load_model(&ckpt, device)?.1, ckpt)
        }
        (None, Some(dir)) => {
            let w = opal::net::weights::read_sharded(dir, "weights.safetensors.index.json")?;
            let model = Opal::from_reference(&w, device)
                .with_context(|| format!("{}: not the reference's state dict", dir.display()))?;
            (model, dir.clone())
        }
        (None, None) => anyhow::bail!("the opal method needs --model"),
    }))
}

fn method<'a>(
    name: MethodName,
    net: &'a Option<(Opal, PathBuf)>,
    cfg: &'a BaselineConfig,
    device: &'a Device,
) -> Method<'a> {
    match (name.baseline(), net) {
        (Some(b), _) => Method::Baseline(b, cfg),
        (None, Some((model, source))) => Method::Opal { model, source, device },
        (None, None) => unreachable!("network() loads the model the opal method needs"),
    }
}

fn run_eval(a: EvalArgs) -> Result<()> {
    let device = compute_device();
    let names = if a.methods.is_empty() { vec![a.method] } else { a.methods.clone() };
    let net = network(&names, a.model.as_ref(), None, &device)?;
    let cfg = a.baselines.config()?;
    let methods: Vec<Method> = names.iter().map(|&n| method(n, &net, &cfg, &device)).collect();
    let job = EvalJob { shards: a.shards, set: a.set, out: a.out, rotate_queries: a.rotate_queries, map: a.map };
    let t0 = Instant::now();
    let reports = if a.methods.is_empty() {
        let r = evaluate(&job, &methods[0], !a.quiet)?;
        print!("{}", r.recalls.table());
        vec![r]
    } else {
        let r = compare::compare(&job, &methods, !a.quiet)?;
        print!("{}", compare::table(&r));
        r
    };
    for r in reports.iter().filter(|r| r.unmatched > 0) {
        eprintln!(
            "opal-train: warning: {}: {} of {} queries ranked no tile (a baseline matches building against \
             building: no building points in the scan, or no database tile sees a building); they count as misses",
            r.method, r.unmatched, r.recalls.queries
        );
    }
    if !a.quiet {
        let files = "metrics.json, recall_curve.csv, recall_curve.png, queries.csv, trajectory.png";
        let what = if a.methods.is_empty() {
            format!("{files} to {}", job.out.display())
        } else {
            format!("comparison.csv, comparison.png to {0} and {files} to {0}/METHOD", job.out.display())
        };
        eprintln!("evaluated in {:.1} s; wrote {what}", t0.elapsed().as_secs_f64());
    }
    Ok(())
}

fn run_embed(a: EmbedArgs) -> Result<()> {
    let device = compute_device();
    let net = network(&[a.method], a.model.as_ref(), a.reference_weights.as_ref(), &device)?;
    let cfg = a.baselines.config()?;
    let t0 = Instant::now();
    let (scans, tiles) = embed(&method(a.method, &net, &cfg, &device), &a.shards, &a.set, &a.out, !a.quiet)?;
    if !a.quiet {
        eprintln!(
            "wrote {} descriptors ({scans} scans, {tiles} tiles) to {} in {:.1} s",
            scans + tiles,
            a.out.display(),
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

fn run_plot(a: PlotArgs) -> Result<()> {
    let labelled: Vec<(String, PathBuf)> = a
        .dirs
        .iter()
        .map(|d| match d.split_once('=') {
            Some((label, dir)) if !label.contains('/') => (label.to_string(), PathBuf::from(dir)),
            _ => {
                let dir = PathBuf::from(d);
                let name = dir.file_name().map_or(d.clone(), |n| n.to_string_lossy().into_owned());
                (name, dir)
            }
        })
        .collect();
    let runs = labelled.iter().filter(|(_, d)| d.join("epochs.csv").exists()).count();
    if runs == labelled.len() {
        let curves =
            labelled.iter().map(|(l, d)| opal::train::curves::read(d, l)).collect::<opal::error::Result<Vec<_>>>()?;
        opal::train::curves::write_picture(&curves, &a.out)?;
    } else if runs == 0 {
        opal::eval::compare::plot_evaluations(&labelled, &a.out)?;
    } else {
        anyhow::bail!("give training runs (with epochs.csv) or evaluations (with metrics.json), not both");
    }
    if !a.quiet {
        eprintln!("wrote {} ({} {})", a.out.display(), labelled.len(), if runs > 0 { "runs" } else { "evaluations" });
    }
    Ok(())
}

/// The compute device: Burn's `flex` CPU backend; built with the `wgpu` feature, the default
/// GPU when `OPAL_DEVICE=wgpu` is set.
fn compute_device() -> Device {
    #[cfg(feature = "wgpu")]
    if std::env::var("OPAL_DEVICE").as_deref() == Ok("wgpu") {
        return Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
    }
    Device::flex()
}

/// mimalloc, told to keep freed memory ([`alloc::keep_freed_memory`]).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    alloc::keep_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(a) => run_train(*a),
        Command::Eval(a) => run_eval(*a),
        Command::Embed(a) => run_embed(*a),
        Command::Plot(a) => run_plot(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("opal-train: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
