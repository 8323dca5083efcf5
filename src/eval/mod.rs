//! Evaluation (spec §10): the descriptors of a set's database tiles and query scans, from a
//! trained network ([`crate::net::retrieval`]) or a hand-crafted baseline ([`baseline`]), either as a
//! [`Method`]; the recalls of the retrieval ([`recall`]), the files that report them
//! ([`report`]), several methods side by side ([`mod@compare`]) and the descriptors as Parquet
//! ([`mod@embed`]).

pub mod baseline;
pub mod cache;
mod charts;
pub mod compare;
pub mod embed;
pub mod method;
pub mod recall;
pub mod report;
pub mod rerank;

pub use crate::net::retrieval::{top_k, Descriptors};
pub use compare::compare;
pub use embed::embed;
pub use method::Method;
pub use recall::{recalls, top_one_percent, Recalls, CURVE_N, THRESHOLDS_M};

use crate::error::{Error, Result};
use crate::geo::projection::Projection;
use crate::shards::{ScanRecord, SetKind, ShardSet, TileRecord};
use crate::util::progress::Progress;
use crate::util::rng::Rng;
use baseline::Ranked;
use method::Describer;
use rayon::prelude::*;
use recall::dist;
use std::path::PathBuf;
use std::time::Instant;

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvalJob {
    pub shards: PathBuf,
    pub set: String,
    pub out: PathBuf,
    /// Rotate every query by a random yaw drawn from this seed (the paper's OPAL-Rot).
    pub rotate_queries: Option<u64>,
    /// A tile database folder whose `preview.png` is the trajectory picture's background.
    pub map: Option<PathBuf>,
    /// Re-rank the network's first this many candidates with Building²'s shift search
    /// ([`rerank`]); the baselines rank as their authors do.
    pub rerank: Option<usize>,
    /// A folder that keeps the network's database descriptors between evaluations ([`cache`]).
    pub cache: Option<PathBuf>,
}

impl EvalJob {
    /// The candidates re-ranked for `method`: none for a baseline.
    pub fn rerank_of(&self, method: &Method) -> Option<usize> {
        self.rerank.filter(|_| matches!(method, Method::Opal { .. }))
    }
}

/// A query's top-1 result.
#[derive(Debug, Clone, PartialEq)]
pub struct Top1 {
    /// The database row.
    pub row: usize,
    pub xy: [f64; 2],
    /// From the query, m.
    pub distance: f64,
    pub similarity: f32,
}

/// One query's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryResult {
    pub frame: i32,
    pub xy: [f64; 2],
    /// `None` when the method ranked no tile (a baseline's query without buildings).
    pub top1: Option<Top1>,
    /// The top-1 result is within 1, 5, 10 m.
    pub hit: [bool; 3],
}

/// What an evaluation measured (also written as `metrics.json`).
#[derive(Debug, Clone)]
pub struct EvalReport {
    pub method: &'static str,
    pub recalls: Recalls,
    pub queries: Vec<QueryResult>,
    /// Queries the method ranked no tile for (misses at every k).
    pub unmatched: usize,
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

/// The database tiles of a set and their descriptors, streamed shard by shard (`describer`
/// `None`: the tiles alone).
pub(crate) fn database(
    describer: Option<&Describer>,
    shards: &ShardSet,
    files: &[PathBuf],
    db: &str,
    seq: Option<&str>,
    progress: &Progress,
) -> Result<(Vec<TileRecord>, Descriptors)> {
    let (mut metas, mut desc) = (Vec::new(), Descriptors::new());
    for f in files {
        let mut tiles = shards.read_tile_shard(f, db)?;
        tiles.retain(|t| seq.is_none_or(|s| t.seq == s));
        match describer {
            Some(d) => tiles.chunks(d.batches().0).for_each(|chunk| {
                desc.append(d.tiles(chunk));
                progress.inc(chunk.len() as u64);
            }),
            None => progress.inc(tiles.len() as u64),
        }
        // keep positions only: the rasters are done with
        metas.extend(tiles.into_iter().map(|t| TileRecord { raster: Vec::new(), ..t }));
    }
    Ok((metas, desc))
}

/// A query scan's `[lat, lon]` and `[east, north]`, when its shard set knows them.
pub(crate) type ScanPosition = (Option<[f64; 2]>, Option<[f64; 2]>);

/// The query scans of a set (rotated if asked), their positions and their descriptors by each
/// of `describers`, read once and streamed in batches.
pub(crate) fn queries(
    describers: &[&Describer],
    shards: &ShardSet,
    seq: &str,
    frames: &[i32],
    rotate: Option<u64>,
    progress: &Progress,
) -> Result<(Vec<ScanPosition>, Vec<Descriptors>)> {
    let mut positions = Vec::new();
    let mut desc: Vec<Descriptors> = describers.iter().map(|_| Descriptors::new()).collect();
    let batch = describers.first().map_or(1, |d| d.batches().1);
    for chunk in frames.chunks(batch) {
        let mut scans: Vec<ScanRecord> = chunk.par_iter().map(|&f| shards.scan(seq, f)).collect::<Result<_>>()?;
        for s in &mut scans {
            positions.push((s.lat_lon, s.east_north));
            if let Some(seed) = rotate {
                let k = Rng::derive(seed, s.frame as u64).below(crate::net::augment::YAW_SECTORS as u64) as usize;
                crate::net::augment::rotate_scan(s, k);
            }
        }
        for (d, out) in describers.iter().zip(&mut desc) {
            out.append(d.scans(&scans));
        }
        progress.inc(chunk.len() as u64);
    }
    Ok((positions, desc))
}

/// The queries' positions in `proj`; a query without one is an error naming it.
fn query_xy(
    proj: &Projection,
    query_ll: &[ScanPosition],
    frames: &[i32],
    seq: &str,
    shards: &std::path::Path,
) -> Result<Vec<[f64; 2]>> {
    query_ll
        .iter()
        .zip(frames)
        .map(|((l, _), f)| {
            l.map(|l| proj.project_unchecked(l[0], l[1])).ok_or_else(|| Error::Invalid {
                path: shards.into(),
                msg: format!("seq {seq} frame {f}: the scan has no position (build the shards with its trajectory)"),
            })
        })
        .collect()
}

/// The candidates ranked per query: the 25 of the recall curve and the top 1 % the metrics
/// read, or the `rerank` candidates where more.
pub fn candidates(tiles: usize, rerank: Option<usize>) -> usize {
    CURVE_N.max(top_one_percent(tiles)).max(rerank.unwrap_or(0))
}

/// How a set is retrieved, besides the method.
#[derive(Debug, Clone, Copy, Default)]
struct RetrievalJob<'a> {
    rotate_queries: Option<u64>,
    rerank: Option<usize>,
    cache: Option<&'a std::path::Path>,
    /// The origin of the local East-North frame (`[lat, lon]`); else the first tile.
    origin: Option<[f64; 2]>,
    verbose: bool,
}

/// A set's retrieval: each query's ranked candidates, and the queries and tiles in one local
/// East-North frame.
struct Retrieval {
    frames: Vec<i32>,
    tiles: Vec<TileRecord>,
    db_xy: Vec<[f64; 2]>,
    q_xy: Vec<[f64; 2]>,
    top: Vec<Ranked>,
}

/// Describe a set's database and queries, rank the database for every query, and re-rank the
/// network's first candidates where asked.
fn retrieve(describer: &Describer, shards: &ShardSet, set: &str, job: RetrievalJob) -> Result<Retrieval> {
    let Members { seq, frames, files, db, seq_filter } = set_members(shards, set)?;
    let bar = |label: &str, n: usize| if job.verbose { Progress::new(label, n as u64) } else { Progress::hidden() };
    let p = bar("database", shard_rows(shards, &files));
    let cache_file = match (job.cache, describer) {
        (Some(dir), Describer::Opal { model, .. }) => {
            let network = crate::net::exchange::fingerprint(model)?;
            Some(cache::entry(dir, &network, shards, &files, &db, seq_filter.as_deref()))
        }
        _ => None,
    };
    let (tiles, db_desc) = match cache_file.as_deref().filter(|f| f.exists()) {
        Some(file) => {
            let (tiles, _) = database(None, shards, &files, &db, seq_filter.as_deref(), &p)?;
            let desc = cache::read(file, tiles.len())?.expect("the cache file exists");
            (tiles, desc)
        }
        None => {
            let (tiles, desc) = database(Some(describer), shards, &files, &db, seq_filter.as_deref(), &p)?;
            cache_file.as_deref().map(|f| cache::write(f, &desc)).transpose()?;
            (tiles, desc)
        }
    };
    p.finish();
    let Some(first) = tiles.first() else {
        return Err(Error::Invalid { path: shards.dir.clone(), msg: format!("set {set:?}: the database is empty") });
    };
    let rerank = job.rerank.filter(|_| matches!(describer, Describer::Opal { .. }));
    let cfg = baseline::BaselineConfig::default();
    let building = Describer::Baseline(baseline::Baseline::Building2, &cfg);
    let describers: Vec<&Describer> = std::iter::once(describer).chain(rerank.map(|_| &building)).collect();
    let p = bar("queries", frames.len());
    let (query_ll, mut q_desc) = queries(&describers, shards, &seq, &frames, job.rotate_queries, &p)?;
    p.finish();
    let [lat, lon] = job.origin.unwrap_or([first.lat, first.lon]);
    let proj = Projection::new(lat, lon);
    let db_xy: Vec<[f64; 2]> = tiles.iter().map(|t| proj.project_unchecked(t.lat, t.lon)).collect();
    let q_xy = query_xy(&proj, &query_ll, &frames, &seq, &shards.dir)?;
    let building_desc = rerank.map(|_| q_desc.pop().expect("the queries' Building² descriptors"));
    let p = bar("matching", frames.len());
    let mut top = describer.rank(&q_desc[0], &db_desc, candidates(tiles.len(), rerank), &p);
    p.finish();
    if let (Some(k), Some(scans)) = (rerank, building_desc) {
        top = rerank::rerank(&top, &scans, |row| &tiles[row].building_rays[..], k);
    }
    Ok(Retrieval { frames, tiles, db_xy, q_xy, top })
}

/// Top-1 hits within `threshold_m` and queries, summed over `sets` (the training's validation
/// by recall; the metrics of [`evaluate`] without its files).
pub fn top1_hits(method: &Method, shards: &ShardSet, sets: &[String], threshold_m: f64) -> Result<(usize, usize)> {
    let describer = Describer::new(method);
    let (mut hits, mut total) = (0, 0);
    for name in sets {
        let r = retrieve(&describer, shards, name, RetrievalJob::default())?;
        hits += r
            .top
            .iter()
            .zip(&r.q_xy)
            .filter(|(t, &xy)| t.first().is_some_and(|&(row, _)| dist(r.db_xy[row], xy) <= threshold_m))
            .count();
        total += r.frames.len();
    }
    Ok((hits, total))
}

/// Evaluate a method on a set: descriptors, retrieval, recalls, and the files of `out`
/// (`metrics.json`, `recall_curve.csv`, `recall_curve.png`, `queries.csv`, `trajectory.png`).
pub fn evaluate(job: &EvalJob, method: &Method, verbose: bool) -> Result<EvalReport> {
    let t0 = Instant::now();
    let inputs: Vec<&std::path::Path> = std::iter::once(job.shards.as_path()).chain(job.map.as_deref()).collect();
    let _claim = crate::util::job::claim(&crate::util::job::EVALUATION, &job.out, &inputs)?;
    let shards = ShardSet::open(&job.shards)?;
    shards.verify()?;
    let describer = Describer::new(method);
    let map = job.map.as_ref().map(|d| crate::tiledb::read_manifest(d).map(|m| (d.clone(), m))).transpose()?;
    // one local East-North frame for both: the map's projection, else one at the first tile
    let origin = map.as_ref().map(|(_, m)| m.provenance.projection_origin);
    let retrieval = RetrievalJob {
        rotate_queries: job.rotate_queries,
        rerank: job.rerank_of(method),
        cache: job.cache.as_deref(),
        origin,
        verbose,
    };
    let Retrieval { frames, tiles, db_xy, q_xy, top } = retrieve(&describer, &shards, &job.set, retrieval)?;
    let recalls = recalls(&top, &q_xy, &db_xy);
    let results: Vec<QueryResult> = top
        .iter()
        .zip(&frames)
        .zip(&q_xy)
        .map(|((t, &frame), &xy)| {
            let top1 = t.first().map(|&(row, similarity)| Top1 {
                row,
                xy: db_xy[row],
                distance: dist(db_xy[row], xy),
                similarity,
            });
            let hit = THRESHOLDS_M.map(|x| top1.as_ref().is_some_and(|t| t.distance <= x));
            QueryResult { frame, xy, top1, hit }
        })
        .collect();
    let unmatched = results.iter().filter(|q| q.top1.is_none()).count();
    let report =
        EvalReport { method: method.name(), recalls, queries: results, unmatched, seconds: t0.elapsed().as_secs_f64() };
    // all five files or none
    crate::util::output::write_folder_atomic(&job.out, |dir| {
        report::write_outputs(dir, job, method, &report, &tiles, &db_xy, map.as_ref())
    })?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_candidates_ranked_cover_the_curve_the_top_one_percent_and_the_re_ranked() {
        assert_eq!(candidates(100, None), CURVE_N);
        assert_eq!(candidates(10_000, None), 100);
        assert_eq!(candidates(10_000, Some(5)), 100);
        // re-ranking more candidates than the metrics read ranks them all
        assert_eq!(candidates(10_000, Some(400)), 400);
        assert_eq!(candidates(100, Some(40)), 40);
    }
}
