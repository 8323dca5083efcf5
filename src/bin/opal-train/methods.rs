//! The methods (the network or a baseline) from their arguments, and the commands that run them:
//! `eval` and `embed`.

use crate::args::{BaselineArgs, EmbedArgs, EvalArgs, MapName, MethodName, NetworkArgs};
use anyhow::Result;
use burn::prelude::Device;
use opal::baseline::{Baseline, BaselineConfig, BuildingMap};
use opal::eval::{compare, embed, evaluate, EvalJob};
use opal::net::model::Opal;
use opal::ranking::Method;
use std::path::PathBuf;
use std::time::Instant;

impl MethodName {
    pub(crate) fn baseline(self) -> Option<Baseline> {
        match self {
            MethodName::Opal => None,
            MethodName::Building1 => Some(Baseline::Building1),
            MethodName::Building2 => Some(Baseline::Building2),
            MethodName::BuildingRms => Some(Baseline::BuildingRms),
            MethodName::ScanContext => Some(Baseline::ScanContext),
            MethodName::ScanContextBinary => Some(Baseline::ScanContextBinary),
        }
    }
}

impl BaselineArgs {
    fn config(&self) -> Result<BaselineConfig> {
        let positive = [
            ("--key-slices", self.key_slices),
            ("--candidates", self.candidates.unwrap_or(1)),
            ("--sc-rings", self.sc_rings),
            ("--sc-sectors", self.sc_sectors),
        ];
        if let Some((name, _)) = positive.iter().find(|p| p.1 == 0) {
            anyhow::bail!("{name} must be at least 1");
        }
        if let Some(v) = self.sc_range {
            anyhow::ensure!(v.is_finite() && v > 0.0, "--sc-range must be a positive distance, not {v}");
        }
        Ok(BaselineConfig {
            key_slices: self.key_slices,
            building_map: match self.building_map {
                MapName::Vector => BuildingMap::Vector,
                MapName::Raster => BuildingMap::Raster,
            },
            candidates: self.candidates,
            sc_rings: self.sc_rings,
            sc_sectors: self.sc_sectors,
            sc_range: self.sc_range,
        })
    }
}

/// The network of `--model` (or `--reference-weights`) with the path it came from, when the
/// methods need it.
fn network(methods: &[MethodName], a: &NetworkArgs, device: &Device, verbose: bool) -> Result<Option<(Opal, PathBuf)>> {
    if !methods.contains(&MethodName::Opal) {
        anyhow::ensure!(
            a.model.is_none() && a.reference_weights.is_none(),
            "--model and --reference-weights are for the opal method only"
        );
        return Ok(None);
    }
    load_network(a, device, verbose).map(Some)
}

/// The network of `--model` or `--reference-weights`, with the path it came from.
pub(crate) fn load_network(a: &NetworkArgs, device: &Device, verbose: bool) -> Result<(Opal, PathBuf)> {
    Ok(match (&a.model, &a.reference_weights) {
        (Some(m), _) => crate::exchange::load(m, device)?,
        (None, Some(path)) => (crate::exchange::reference(path, device, verbose)?, path.clone()),
        (None, None) => anyhow::bail!("the opal method needs --model or --reference-weights"),
    })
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

/// Refuse an output over the shard set or the network it reads.
fn refuse_over_inputs(out: &std::path::Path, shards: &std::path::Path, network: &NetworkArgs) -> Result<()> {
    let mut inputs = vec![shards];
    inputs.extend(network.model.as_deref().into_iter().chain(network.reference_weights.as_deref()));
    Ok(opal::util::job::claim_file(out, &inputs)?)
}

pub(crate) fn run_eval(a: EvalArgs) -> Result<()> {
    refuse_over_inputs(&a.out, &a.shards, &a.network)?;
    let (device, on) = opal::net::device::device_from_env()?;
    let names = if a.methods.is_empty() { vec![a.method] } else { a.methods.clone() };
    let net = network(&names, &a.network, &device, !a.quiet)?;
    let cfg = a.baselines.config()?;
    let methods: Vec<Method> = names.iter().map(|&n| method(n, &net, &cfg, &device)).collect();
    let job = EvalJob {
        shards: a.shards,
        set: a.set,
        out: a.out,
        rotate_queries: a.rotate_queries,
        map: a.map,
        rerank: a.rerank.map(|k| k as usize),
        cache: a.descriptor_cache,
    };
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
        eprintln!("evaluated in {:.1} s on {on}; wrote {what}", t0.elapsed().as_secs_f64());
    }
    Ok(())
}

pub(crate) fn run_embed(a: EmbedArgs) -> Result<()> {
    refuse_over_inputs(&a.out, &a.shards, &a.network)?;
    let (device, on) = opal::net::device::device_from_env()?;
    let net = network(&[a.method], &a.network, &device, !a.quiet)?;
    let cfg = a.baselines.config()?;
    let t0 = Instant::now();
    let (scans, tiles) = embed(&method(a.method, &net, &cfg, &device), &a.shards, &a.set, &a.out, !a.quiet)?;
    if !a.quiet {
        eprintln!(
            "wrote {} descriptors ({scans} scans, {tiles} tiles) to {} in {:.1} s on {on}",
            scans + tiles,
            a.out.display(),
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
