//! Evaluation (spec §10): a method's ranking of a set ([`crate::ranking`]) reported as files:
//! the recalls and the queries' top-1s ([`report`]), several methods side by side
//! ([`mod@compare`]) and the descriptors as Parquet ([`mod@embed`]).

mod charts;
pub mod compare;
pub mod embed;
pub mod report;

pub use compare::compare;
pub use embed::embed;

use crate::error::Result;
use crate::ranking::method::Describer;
use crate::ranking::recall::dist;
use crate::ranking::{recalls, retrieve, Method, Recalls, Retrieval, RetrievalJob, THRESHOLDS_M};
use crate::shards::ShardSet;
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
    /// ([`crate::baseline::rerank`]); the baselines rank as their authors do.
    pub rerank: Option<usize>,
    /// A folder that keeps the network's database descriptors between evaluations ([`crate::ranking::cache`]).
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
