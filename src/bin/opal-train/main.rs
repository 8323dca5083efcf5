//! `opal-train`: train and evaluate the OPAL network on shards of `opal-build shards`, and
//! locate scans against a descriptor index of tile databases.

use anyhow::{Context, Result};
use args::{Cli, Command, PlotArgs, TrainArgs};
use clap::Parser;
use opal::net::model::OpalConfig;
use opal::train::{train, TrainConfig};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[path = "../common/alloc.rs"]
mod alloc;
mod args;
mod exchange;
#[path = "../common/exit.rs"]
mod exit;
mod locate;
mod methods;
mod track;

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
    cfg.town_batches |= a.town_batches;
    cfg.mine_batches |= a.mine_batches;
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
        Command::Track(a) => track::run_track(*a),
        Command::Export(a) => exchange::run_export(a),
        Command::Info(a) => exchange::run_info(a),
        Command::Plot(a) => run_plot(a),
    });
    exit::exit("opal-train", result)
}
