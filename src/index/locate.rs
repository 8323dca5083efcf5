//! Locating scans against an index: each scan read and pre-processed as the shards do, described
//! by the network's LiDAR branch (in the batches `eval` uses, so the same scans give the same
//! bits), searched, and written as the top-k tiles per scan (CSV, Parquet or GeoJSON). With
//! ground-truth positions every result gets its error in metres and the run its recall table.

use super::format::IndexTile;
use super::search::{Index, Search};
use crate::error::{Error, Result};
use crate::geo::projection::Projection;
use crate::net::model::Opal;
use crate::net::retrieval::{scan_descriptors, SCANS_PER_BATCH};
use crate::ranking::recall::{dist, recalls, top_one_percent, Recalls, CURVE_N};
use crate::scan::lidar::Options;
use crate::shards::{ScanRecord, ScanSource};
use crate::util::progress::Progress;
use burn::prelude::*;
use rayon::prelude::*;
use std::time::Instant;

/// What to locate.
pub struct LocateJob<'a> {
    pub model: &'a Opal,
    pub index: &'a Index,
    /// The scans (with their positions, when ground truth is known).
    pub scans: &'a [ScanSource],
    pub top_k: usize,
    pub search: Search,
    /// Re-rank the first this many candidates with Building²'s shift search
    /// ([`crate::baseline::rerank`]).
    pub rerank: Option<usize>,
    pub options: Options,
    /// Refuse a scan with fewer points than this after the filter (its file named); below
    /// [`SPARSE_POINTS`] a scan is located but its result says how few it had.
    pub min_points: Option<usize>,
    pub device: &'a Device,
    pub verbose: bool,
}

/// Points (after the range and NaN filter) below which a scan sees too little for its answer
/// to mean much: a full KITTI scan keeps about 120 000, the network samples
/// [`crate::net::model::OpalConfig::points_per_scan`] of them when set, and a scan with a few
/// hundred sees only its nearest surroundings.
pub const SPARSE_POINTS: usize = 1000;

/// One located scan.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanResult {
    pub seq: String,
    pub frame: i32,
    /// Its file.
    pub file: std::path::PathBuf,
    /// Its points after the filter.
    pub points: usize,
    /// Its true position, when known: `[lat, lon]`.
    pub lat_lon: Option<[f64; 2]>,
    /// The best tiles (index rows), best first, with their cosine similarities.
    pub top: Vec<(usize, f32)>,
}

/// Seconds spent per stage, over all scans.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    pub read: f64,
    pub preprocess: f64,
    pub describe: f64,
    pub search: f64,
}

/// What locating found.
#[derive(Debug, Clone)]
pub struct Located {
    pub scans: Vec<ScanResult>,
    /// When every scan has a true position: the recalls of the results.
    pub recalls: Option<Recalls>,
    pub timings: Timings,
}

/// Refuse an index made with another network.
pub fn check_model(index: &Index, model: &Opal) -> Result<()> {
    let sha = crate::net::exchange::fingerprint(model)?;
    let m = &index.manifest.model;
    if m.sha256 != sha {
        return Err(Error::Invalid {
            path: index.dir.join(super::format::MANIFEST),
            msg: format!(
                "the index was made with another network ({}, sha256 {}); this one has sha256 {sha}: \
                 rebuild the index with it (opal-train index)",
                m.source, m.sha256
            ),
        });
    }
    Ok(())
}

/// Locate every scan of `job`.
pub fn locate(job: &LocateJob) -> Result<Located> {
    check_model(job.index, job.model)?;
    if job.top_k == 0 {
        return Err(Error::Usage("at least 1 result per scan is needed".into()));
    }
    let total: usize = job.scans.iter().map(|s| s.frames.len()).sum();
    let truth = job.scans.iter().all(|s| s.frames.iter().all(|f| s.positions.iter().any(|p| p.frame == f.0)));
    // the recall table reads the top-1 % and the curve's 25
    let k = if truth { job.top_k.max(CURVE_N).max(top_one_percent(job.index.len())) } else { job.top_k };
    let k = k.max(job.rerank.unwrap_or(0));
    let buildings = crate::baseline::BaselineConfig::default();
    let valid = job.model.valid();
    let progress = if job.verbose { Progress::new("scans", total as u64) } else { Progress::hidden() };
    let (mut out, mut t) = (Vec::with_capacity(total), Timings::default());
    for src in job.scans {
        let ks: Vec<usize> = (0..src.frames.len()).collect();
        for chunk in ks.chunks(SCANS_PER_BATCH) {
            let t0 = Instant::now();
            let raw: Vec<_> = chunk.par_iter().map(|&k| src.read(k)).collect::<Result<_>>()?;
            let t1 = Instant::now();
            let records: Vec<ScanRecord> = chunk
                .par_iter()
                .zip(raw)
                .map(|(&k, raw)| {
                    let data = src.preprocess(k, &raw, job.options)?;
                    let (frame, file) = (src.frames[k].0, &src.frames[k].1);
                    if let Some(min) = job.min_points.filter(|&m| data.kept.len() < m) {
                        return Err(Error::Invalid {
                            path: file.clone(),
                            msg: format!("{} points after the filter, fewer than the {min} asked for", data.kept.len()),
                        });
                    }
                    let lat_lon = src.positions.iter().find(|p| p.frame == frame).map(|p| [p.lat, p.lon]);
                    Ok(ScanRecord::from_processed(&src.seq, frame, data, lat_lon, None))
                })
                .collect::<Result<_>>()?;
            let t2 = Instant::now();
            let desc = scan_descriptors(&valid, &records, 0, job.device);
            let t3 = Instant::now();
            let mut top = job.index.search(&desc, k, job.search, job.device)?;
            if let Some(candidates) = job.rerank {
                top = rerank_by_buildings(job.index, &buildings, &records, &top, candidates)?;
            }
            let t4 = Instant::now();
            t.read += (t1 - t0).as_secs_f64();
            t.preprocess += (t2 - t1).as_secs_f64();
            t.describe += (t3 - t2).as_secs_f64();
            t.search += (t4 - t3).as_secs_f64();
            for ((r, top), &k) in records.into_iter().zip(top).zip(chunk) {
                let (file, points) = (src.frames[k].1.clone(), r.cells.len());
                out.push(ScanResult { seq: r.seq, frame: r.frame, file, points, lat_lon: r.lat_lon, top });
            }
            progress.inc(chunk.len() as u64);
        }
    }
    progress.finish();
    let recalls = truth.then(|| {
        let proj = index_projection(job.index);
        let db_xy: Vec<[f64; 2]> = job.index.tiles.iter().map(|t| proj.project_unchecked(t.lat, t.lon)).collect();
        let q_xy: Vec<[f64; 2]> =
            out.iter().map(|l| l.lat_lon.map(|[a, b]| proj.project_unchecked(a, b)).unwrap_or([f64::NAN; 2])).collect();
        let tops: Vec<Vec<(usize, f32)>> = out.iter().map(|l| l.top.clone()).collect();
        recalls(&tops, &q_xy, &db_xy)
    });
    for l in &mut out {
        l.top.truncate(job.top_k);
    }
    Ok(Located { scans: out, recalls, timings: t })
}

/// `top` with each scan's first `candidates` re-ranked by Building²'s shift search against the
/// index's building ranges of those tiles.
fn rerank_by_buildings(
    index: &Index,
    cfg: &crate::baseline::BaselineConfig,
    scans: &[ScanRecord],
    top: &[Vec<(usize, f32)>],
    candidates: usize,
) -> Result<Vec<Vec<(usize, f32)>>> {
    let mut rows: Vec<usize> = top.iter().flat_map(|t| t.iter().take(candidates).map(|r| r.0)).collect();
    rows.sort_unstable();
    rows.dedup();
    let rays = index.building_rays(&rows)?;
    let n = crate::consts::BUILDING_RAYS;
    let of = |row: usize| {
        let i = rows.binary_search(&row).expect("every candidate's rays are read");
        &rays[i * n..(i + 1) * n]
    };
    let desc = cfg.scans(crate::baseline::Baseline::Building2, scans);
    Ok(crate::baseline::rerank::rerank(top, &desc, of, candidates))
}

/// One East-North frame for every tile of an index and the scans: the first database's
/// projection.
pub fn index_projection(index: &Index) -> Projection {
    let o = index.manifest.databases[0].projection_origin;
    Projection::new(o[0], o[1])
}

/// The error of a result in metres (in `proj`, from [`index_projection`]), when the scan's
/// position is known.
pub fn error_m(tile: &IndexTile, proj: &Projection, scan: &ScanResult) -> Option<f64> {
    scan.lat_lon.map(|[a, b]| dist(proj.project_unchecked(a, b), proj.project_unchecked(tile.lat, tile.lon)))
}
