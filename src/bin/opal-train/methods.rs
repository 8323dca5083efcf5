//! The methods' arguments and the commands that run them: `eval` and `embed`.

use anyhow::Result;
use burn::prelude::Device;
use clap::Args;
use opal::eval::baseline::{Baseline, BaselineConfig, BuildingMap};
use opal::eval::{compare, embed, evaluate, EvalJob, Method};
use opal::net::model::Opal;
use std::path::PathBuf;
use std::time::Instant;

/// A place-recognition method.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum MethodName {
    /// The network (needs --model).
    Opal,
    /// Building¹ (Cho et al., RA-L 2022): every tile ranked by the L1 distance of the keys,
    /// the counts of ceil(d / 5 m) over the non-empty 1° bins.
    Building1,
    /// Building² (Cho et al.): the key's 200 nearest tiles re-ranked by the smallest L1
    /// difference of the 360 distances over the circular shifts.
    Building2,
    /// This project's variant: every tile ranked by the smallest RMS difference over the
    /// shifts, on the bins valid in both.
    BuildingRms,
    /// Scan Context (Kim and Kim, IROS 2018) as published: 20 rings x 60 sectors over 80 m,
    /// heights, ring key, 10 candidates re-ranked over all column shifts.
    ScanContext,
    /// Scan Context over a tile's 50 m with binary cells, every reported rank re-ranked.
    ScanContextBinary,
}

impl MethodName {
    fn baseline(self) -> Option<Baseline> {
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

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum MapName {
    /// Rays cast from the footprint polygons at the tile's exact position (stored in the
    /// database).
    Vector,
    /// OPAL's building visibility rays through the tile's raster, from the crop centre.
    Raster,
}

/// The baselines' parameters (defaults: the authors'; the README's section on the baselines).
#[derive(Args)]
#[command(next_help_heading = "Baselines")]
struct BaselineArgs {
    /// Building: where the map side of the descriptor comes from.
    #[arg(long, value_enum, default_value_t = MapName::Vector)]
    building_map: MapName,
    /// Building: slices of 5 m in the key.
    #[arg(long, value_name = "N", default_value_t = 10)]
    key_slices: usize,
    /// Building² and Scan Context: candidates the first stage passes to the second (default:
    /// the authors', 200 for Building² and 10 for Scan Context; scan-context-binary: as many
    /// as the metrics read, max(25, top-1 % k)).
    #[arg(long, value_name = "N")]
    candidates: Option<usize>,
    /// Scan Context: rings.
    #[arg(long, value_name = "N", default_value_t = 20)]
    sc_rings: usize,
    /// Scan Context: sectors.
    #[arg(long, value_name = "N", default_value_t = 60)]
    sc_sectors: usize,
    /// Scan Context: radius of the outer ring, m (default: 80 m, the authors'; 50 m, a tile's
    /// reach, for scan-context-binary).
    #[arg(long, value_name = "M")]
    sc_range: Option<f32>,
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

#[derive(Args)]
pub(crate) struct EvalArgs {
    /// The method to evaluate.
    #[arg(long, value_enum, default_value_t = MethodName::Opal, conflicts_with = "methods")]
    method: MethodName,
    /// Several methods, comma-separated (for example opal,building1,building2,building-rms,scan-context).
    #[arg(long, value_enum, value_delimiter = ',', value_name = "M,M,...")]
    methods: Vec<MethodName>,
    #[command(flatten)]
    network: NetworkArgs,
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
    /// Re-rank the network's first K candidates by the sum of their rank and their rank by
    /// Building²'s shift distance (opal only; the baselines rank as their authors do).
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(2..))]
    rerank: Option<u64>,
    /// Keep the network's database descriptors in this folder and reuse them when the same
    /// network meets the same database again (another drive, OPAL-Rot, --rerank).
    #[arg(long, value_name = "DIR")]
    descriptor_cache: Option<PathBuf>,
    #[command(flatten)]
    baselines: BaselineArgs,
    /// Print the recall table only.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(Args)]
pub(crate) struct EmbedArgs {
    /// The method whose descriptors to write.
    #[arg(long, value_enum, default_value_t = MethodName::Opal)]
    method: MethodName,
    #[command(flatten)]
    network: NetworkArgs,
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

/// Where the opal method's network comes from.
#[derive(Args)]
pub(crate) struct NetworkArgs {
    /// For opal: a checkpoint folder (run/checkpoints/epoch-NNNN or run/best), a run folder (its
    /// best), or a file of `opal-train export` under this project's names (NAME.config.json beside it).
    #[arg(long, value_name = "CKPT", conflicts_with = "reference_weights")]
    pub(crate) model: Option<PathBuf>,
    /// For opal: the reference's weights in its configuration: a PyTorch checkpoint (.pth,
    /// .pth.tar, .pt), a .safetensors file, or a folder of safetensors shards with their
    /// *.safetensors.index.json.
    #[arg(long, value_name = "PATH")]
    pub(crate) reference_weights: Option<PathBuf>,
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
    Ok(opal::util::output::refuse_output_over_inputs(out, &inputs)?)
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
