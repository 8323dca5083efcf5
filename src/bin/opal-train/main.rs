//! `opal-train`: train and evaluate the OPAL network on shards of `opal-build shards`, and
//! locate scans against a descriptor index of tile databases.

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use methods::{EmbedArgs, EvalArgs};
use opal::net::model::{Aggregator, OpalConfig};
use opal::train::{train, Schedule, Selection, TrainConfig};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[path = "../common/alloc.rs"]
mod alloc;
mod exchange;
#[path = "../common/exit.rs"]
mod exit;
mod locate;
mod methods;

#[derive(Parser)]
#[command(name = "opal-train", version, about = "Train and evaluate the OPAL network on Parquet shards")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train on a shard set: `pairs` sets (each scan with its tile) or `eval` sets (each scan with a
    /// road-database tile near it); circle loss, AdamW, a checkpoint per epoch.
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
    /// Describe every tile of one or more tile databases once: a descriptor index to locate
    /// scans against (positions, float32 descriptors, compact int8 codes).
    Index(Box<locate::IndexArgs>),
    /// Locate scans against an index: the top-k tiles per scan, with their errors and the
    /// recall table when a trajectory gives the true positions.
    Locate(Box<locate::LocateArgs>),
    /// Check every file of an index against its index.json: sizes and sha256, the float32
    /// store's too (`locate` checks all but the store's sha256 each time it opens one).
    Verify(locate::VerifyArgs),
    /// Draw the curves of finished runs or evaluations in one picture.
    ///
    /// Training runs (folders with epochs.csv) give the loss and validation curves; evaluations
    /// (folders with metrics.json, of one set) give the recall@N curves at 1, 5 and 10 m.
    Plot(PlotArgs),
    /// Write a trained network as a safetensors file or a PyTorch checkpoint.
    ///
    /// A network of the reference's architecture is written under the reference's state-dict
    /// names and layouts (its dead modules absent: load it with `load_state_dict(strict=False)`);
    /// any other under this project's names, with NAME.config.json beside the file (`--model FILE`
    /// reads both back).
    Export(exchange::ExportArgs),
    /// What a checkpoint file, a weights folder, a checkpoint folder or a run folder holds.
    Info(exchange::InfoArgs),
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
    /// Start from given weights instead of a random initialisation: a run or checkpoint folder
    /// of this project (same network; fresh optimiser, step 0), or the reference's weights (a
    /// PyTorch checkpoint, a .safetensors file or a folder of shards; the reference configuration).
    #[arg(long, value_name = "PATH")]
    init_from: Option<PathBuf>,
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
    /// Sets to train on (default: every `pairs` set but the validation set); an `eval` set draws
    /// each scan's positive from its road database; repeat for several.
    #[arg(long = "train-set", value_name = "NAME")]
    train_sets: Vec<String>,
    /// A `pairs` set to validate on after every epoch (picks the best checkpoint).
    #[arg(long, value_name = "NAME")]
    val_set: Option<String>,
    /// An `eval` set (a validation town against its road database) whose top-1 recall @5 m is
    /// measured after every epoch; repeat for several.
    #[arg(long = "val-road-set", value_name = "NAME")]
    val_road_sets: Vec<String>,
    /// The validation metric that picks the best checkpoint (default loss).
    #[arg(long, value_enum)]
    select_best_by: Option<Selection>,
    /// Road-database positives of `eval` training sets: tiles up to this far from the scan, m (default 5).
    #[arg(long, value_name = "M")]
    positive_radius: Option<f64>,
    /// Scans of one drive 10-50 m apart per neighbourhood of a batch, as hard negatives (default 1: none).
    #[arg(long, value_name = "N")]
    neighbours: Option<usize>,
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
    set!(neighbours);
    set!(select_best_by);
    cfg.positive_radius_m = a.positive_radius.unwrap_or(cfg.positive_radius_m);
    if !a.val_road_sets.is_empty() {
        cfg.val_road_sets = a.val_road_sets.clone();
    }
    cfg.max_steps = a.max_steps.or(cfg.max_steps);
    cfg.init_from = a.init_from.clone().or(cfg.init_from);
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
    let (device, on) = opal::net::device::device_from_env()?;
    let t0 = Instant::now();
    let s = train(&a.shards, &cfg, &a.out, a.resume, &device, !a.quiet)?;
    if !a.quiet {
        let (first, last) = (s.losses.first(), s.losses.last());
        eprintln!(
            "trained {} epochs ({} steps) on {} pairs in {:.1} s on {on}: loss {} -> {}; best epoch {}; wrote {}",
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

/// mimalloc, told to keep freed memory ([`alloc::Purge::Never`]).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    alloc::purge(alloc::Purge::Never);
    let cli = Cli::parse();
    let result = opal::net::ops::ops_from_env().map_err(anyhow::Error::from).and_then(|_| match cli.command {
        Command::Train(a) => run_train(*a),
        Command::Eval(a) => methods::run_eval(*a),
        Command::Embed(a) => methods::run_embed(*a),
        Command::Index(a) => locate::run_index(*a),
        Command::Locate(a) => locate::run_locate(*a),
        Command::Verify(a) => locate::run_verify(a),
        Command::Export(a) => exchange::run_export(a),
        Command::Info(a) => exchange::run_info(a),
        Command::Plot(a) => run_plot(a),
    });
    exit::exit("opal-train", result)
}
