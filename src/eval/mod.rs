//! Evaluation (spec §10): a trained network's descriptors of a set's database tiles and query
//! scans ([`retrieval`]), the recalls of the retrieval ([`recall`]), the files that report them
//! ([`report`]) and the descriptors as Parquet ([`mod@embed`]).

pub mod baseline;
pub mod embed;
pub mod recall;
pub mod report;
pub mod retrieval;

pub use embed::embed;
pub use recall::{recalls, Recalls, CURVE_N, THRESHOLDS_M};
pub use retrieval::{top_k, top_one_percent, Descriptors};

use crate::error::{Error, Result};
use crate::geo::projection::Projection;
use crate::net::batch::PolarResampler;
use crate::net::model::Opal;
use crate::shards::{ScanRecord, SetKind, ShardSet, TileRecord};
use crate::util::progress::Progress;
use crate::util::rng::Rng;
use burn::prelude::*;
use rayon::prelude::*;
use recall::dist;
use retrieval::{scan_descriptors, tile_record_descriptors, SCANS_PER_BATCH, TILES_PER_BATCH};
use std::path::PathBuf;
use std::time::Instant;

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvalJob {
    /// Where the network came from (a checkpoint folder), for `metrics.json`.
    pub model: PathBuf,
    pub shards: PathBuf,
    pub set: String,
    pub out: PathBuf,
    /// Rotate every query by a random yaw drawn from this seed (the paper's OPAL-Rot).
    pub rotate_queries: Option<u64>,
    /// A tile database folder whose `preview.png` is the trajectory picture's background.
    pub map: Option<PathBuf>,
}

/// One query's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryResult {
    pub frame: i32,
    pub xy: [f64; 2],
    pub top1: usize,
    pub top1_xy: [f64; 2],
    pub distance: f64,
    pub similarity: f32,
    /// The top-1 result is within 1, 5, 10 m.
    pub hit: [bool; 3],
}

/// What an evaluation measured (also written as `metrics.json`).
#[derive(Debug, Clone)]
pub struct EvalReport {
    pub recalls: Recalls,
    pub queries: Vec<QueryResult>,
    pub seconds: f64,
}

/// What a set evaluates: the query frames, the database's tile shards and name, and the
/// sequence its tiles must have (`pairs` sets).
pub(crate) struct Members {
    seq: String,
    frames: Vec<i32>,
    files: Vec<PathBuf>,
    db: String,
    seq_filter: Option<String>,
}

/// The queries (scans with positions) and database tiles of a set. An `eval` set pairs its
/// sequence's scans with every tile of its database; a `pairs` set with the training tiles of
/// its sequence.
pub(crate) fn set_members(shards: &ShardSet, name: &str) -> Result<Members> {
    let set = shards.set(name)?;
    let frames = shards.frames(&set.seq);
    let files = shards.tile_shards(&set.tiles);
    let manifest = shards.dir.join("manifest.json");
    if frames.is_empty() {
        return Err(Error::Invalid { path: manifest, msg: format!("set {name:?}: no scans of seq {}", set.seq) });
    }
    if files.is_empty() {
        return Err(Error::Invalid { path: manifest, msg: format!("set {name:?}: no tiles of {}", set.tiles) });
    }
    let seq_filter = (set.kind == SetKind::Pairs).then(|| set.seq.clone());
    Ok(Members { seq: set.seq.clone(), frames, files, db: set.tiles.clone(), seq_filter })
}

/// Rows of these shards, from the manifest.
pub(crate) fn shard_rows(shards: &ShardSet, files: &[PathBuf]) -> usize {
    let names: Vec<_> = files.iter().filter_map(|f| f.file_name()).collect();
    shards.manifest.shards.iter().filter(|e| names.iter().any(|n| *n == e.name.as_str())).map(|e| e.rows).sum()
}

/// The database tiles of a set and their descriptors, streamed shard by shard.
pub(crate) fn database(
    model: &Opal,
    shards: &ShardSet,
    files: &[PathBuf],
    db: &str,
    seq: Option<&str>,
    device: &Device,
    progress: &Progress,
) -> Result<(Vec<TileRecord>, Descriptors)> {
    let sampler = PolarResampler::new(model.grid(), device);
    let (mut metas, mut desc) = (Vec::new(), Descriptors::new());
    for f in files {
        let mut tiles = shards.read_tile_shard(f, db)?;
        tiles.retain(|t| seq.is_none_or(|s| t.seq == s));
        for chunk in tiles.chunks(TILES_PER_BATCH) {
            desc.append(tile_record_descriptors(model, &sampler, chunk));
            progress.inc(chunk.len() as u64);
        }
        // keep positions only: the rasters are done with
        metas.extend(tiles.into_iter().map(|t| TileRecord { raster: Vec::new(), ..t }));
    }
    Ok((metas, desc))
}

/// The query scans of a set (rotated if asked), their positions and descriptors, streamed in
/// batches.
pub(crate) fn queries(
    model: &Opal,
    shards: &ShardSet,
    seq: &str,
    frames: &[i32],
    rotate: Option<u64>,
    device: &Device,
    progress: &Progress,
) -> Result<(Vec<Option<[f64; 2]>>, Descriptors)> {
    let mut lat_lon = Vec::new();
    let mut desc = Descriptors::new();
    for chunk in frames.chunks(SCANS_PER_BATCH) {
        let mut scans: Vec<ScanRecord> = chunk.par_iter().map(|&f| shards.scan(seq, f)).collect::<Result<_>>()?;
        for s in &mut scans {
            lat_lon.push(s.lat_lon);
            if let Some(seed) = rotate {
                let k = Rng::derive(seed, s.frame as u64).below(crate::net::augment::YAW_SECTORS as u64) as usize;
                crate::net::augment::rotate_scan(s, k);
            }
        }
        desc.append(scan_descriptors(model, &scans, 0, device));
        progress.inc(chunk.len() as u64);
    }
    Ok((lat_lon, desc))
}

/// Evaluate a network on a set, on `device`: descriptors, retrieval, recalls, and the files of
/// `out` (`metrics.json`, `recall_curve.csv`, `recall_curve.png`, `queries.csv`,
/// `trajectory.png`).
pub fn evaluate(job: &EvalJob, model: &Opal, device: &Device, verbose: bool) -> Result<EvalReport> {
    let t0 = Instant::now();
    let shards = ShardSet::open(&job.shards)?;
    shards.verify()?;
    let Members { seq, frames, files, db, seq_filter } = set_members(&shards, &job.set)?;
    let model = model.valid();
    let map = job.map.as_ref().map(|d| crate::tiledb::read_manifest(d).map(|m| (d.clone(), m))).transpose()?;
    let bar = |label: &str, n: usize| if verbose { Progress::new(label, n as u64) } else { Progress::hidden() };
    let p = bar("database", shard_rows(&shards, &files));
    let (tiles, db_desc) = database(&model, &shards, &files, &db, seq_filter.as_deref(), device, &p)?;
    p.finish();
    if tiles.is_empty() {
        return Err(Error::Invalid {
            path: job.shards.clone(),
            msg: format!("set {:?}: the database is empty", job.set),
        });
    }
    let p = bar("queries", frames.len());
    let (query_ll, q_desc) = queries(&model, &shards, &seq, &frames, job.rotate_queries, device, &p)?;
    p.finish();
    // one local East-North frame for both: the map's projection, else one at the first tile
    let proj = match &map {
        Some((_, m)) => Projection::new(m.provenance.projection_origin[0], m.provenance.projection_origin[1]),
        None => Projection::new(tiles[0].lat, tiles[0].lon),
    };
    let db_xy: Vec<[f64; 2]> = tiles.iter().map(|t| proj.project_unchecked(t.lat, t.lon)).collect();
    let q_xy: Vec<[f64; 2]> = query_ll
        .iter()
        .zip(&frames)
        .map(|(l, f)| {
            l.map(|l| proj.project_unchecked(l[0], l[1])).ok_or_else(|| Error::Invalid {
                path: job.shards.clone(),
                msg: format!("seq {seq} frame {f}: the scan has no position (build the shards with --trajectory)"),
            })
        })
        .collect::<Result<_>>()?;
    let k = CURVE_N.max(top_one_percent(tiles.len()));
    let top = top_k(&q_desc, &db_desc, k, device);
    let recalls = recalls(&top, &q_xy, &db_xy);
    let results: Vec<QueryResult> = top
        .iter()
        .zip(&frames)
        .zip(&q_xy)
        .map(|((t, &frame), &xy)| {
            let (j, sim) = t[0];
            let d = dist(db_xy[j], xy);
            QueryResult {
                frame,
                xy,
                top1: j,
                top1_xy: db_xy[j],
                distance: d,
                similarity: sim,
                hit: THRESHOLDS_M.map(|x| d <= x),
            }
        })
        .collect();
    let report = EvalReport { recalls, queries: results, seconds: t0.elapsed().as_secs_f64() };
    report::write_outputs(job, &report, &tiles, &db_xy, map.as_ref())?;
    Ok(report)
}
