//! `opal-train`: train and evaluate the OPAL network on shards of `opal-build shards`.

use anyhow::{Context, Result};
use burn::prelude::Device;
use clap::{Args, Parser, Subcommand};
use opal::eval::{embed, evaluate, EvalJob};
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
    /// Evaluate a checkpoint on a set: Recall@1/5/10 m of the top-1, top-5 and top-1 % results,
    /// their upper bounds, the recall@N curve, a per-query table and pictures.
    Eval(EvalArgs),
    /// Write the descriptors of a set's scans and tiles to a Parquet file.
    Embed(EmbedArgs),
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

#[derive(Args)]
struct EvalArgs {
    /// A checkpoint folder (run/checkpoints/epoch-NNNN or run/best) or a run folder (its best).
    #[arg(long, value_name = "CKPT")]
    model: PathBuf,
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
    /// Print the recall table only.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(Args)]
struct EmbedArgs {
    /// A checkpoint folder or a run folder.
    #[arg(
        long,
        value_name = "CKPT",
        required_unless_present = "reference_weights",
        conflicts_with = "reference_weights"
    )]
    model: Option<PathBuf>,
    /// The reference's sharded safetensors (folder with weights.safetensors.index.json).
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

fn run_eval(a: EvalArgs) -> Result<()> {
    let device = compute_device();
    let ckpt = checkpoint_of(&a.model);
    let (_, model) = load_model(&ckpt, &device)?;
    let job =
        EvalJob { model: ckpt, shards: a.shards, set: a.set, out: a.out, rotate_queries: a.rotate_queries, map: a.map };
    let r = evaluate(&job, &model, &device, !a.quiet)?;
    print!("{}", r.recalls.table());
    if !a.quiet {
        eprintln!(
            "evaluated in {:.1} s; wrote metrics.json, recall_curve.csv, recall_curve.png, queries.csv, trajectory.png \
             to {}",
            r.seconds,
            job.out.display()
        );
    }
    Ok(())
}

fn run_embed(a: EmbedArgs) -> Result<()> {
    let device = compute_device();
    let model = match (&a.model, &a.reference_weights) {
        (Some(m), _) => load_model(&checkpoint_of(m), &device)?.1,
        (None, Some(dir)) => {
            let w = opal::net::weights::read_sharded(dir, "weights.safetensors.index.json")?;
            Opal::from_reference(&w, &device)
                .with_context(|| format!("{}: not the reference's state dict", dir.display()))?
        }
        (None, None) => unreachable!("clap requires one"),
    };
    let t0 = Instant::now();
    let (scans, tiles) = embed(&model, &a.shards, &a.set, &a.out, &device, !a.quiet)?;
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
        Command::Eval(a) => run_eval(a),
        Command::Embed(a) => run_embed(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("opal-train: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
