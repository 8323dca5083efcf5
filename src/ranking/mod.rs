//! A set's database ranked for its queries by a [`Method`] (the network, or a hand-crafted
//! baseline of [`crate::baseline`]): the set's members, their descriptors (kept between runs by
//! [`cache`]), each query's ranked candidates, re-ranked where asked, and the recalls of the
//! ranking ([`recall`]). The evaluator ([`crate::eval`]) writes this as files; training
//! validates by it.

pub mod cache;
pub mod method;
pub mod recall;

pub use method::Method;
pub use recall::{recalls, top_one_percent, Recalls, CURVE_N, THRESHOLDS_M};

use crate::baseline::{self, rerank, Ranked};
use crate::error::{Error, Result};
use crate::geo::projection::Projection;
use crate::net::retrieval::Descriptors;
use crate::shards::{ScanRecord, SetKind, ShardSet, TileRecord};
use crate::util::progress::Progress;
use crate::util::rng::Rng;
use method::Describer;
use rayon::prelude::*;
use recall::dist;
use std::path::PathBuf;

/// What a set evaluates: the query frames, the database's tile shards and name, and the
/// sequence its tiles must have (`pairs` sets).
pub(crate) struct Members {
    pub seq: String,
    pub frames: Vec<i32>,
    pub files: Vec<PathBuf>,
    pub db: String,
    pub seq_filter: Option<String>,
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
pub(crate) struct RetrievalJob<'a> {
    pub rotate_queries: Option<u64>,
    pub rerank: Option<usize>,
    pub cache: Option<&'a std::path::Path>,
    /// The origin of the local East-North frame (`[lat, lon]`); else the first tile.
    pub origin: Option<[f64; 2]>,
    pub verbose: bool,
}

/// A set's retrieval: each query's ranked candidates, and the queries and tiles in one local
/// East-North frame.
pub(crate) struct Retrieval {
    pub frames: Vec<i32>,
    pub tiles: Vec<TileRecord>,
    pub db_xy: Vec<[f64; 2]>,
    pub q_xy: Vec<[f64; 2]>,
    pub top: Vec<Ranked>,
}

/// Describe a set's database and queries, rank the database for every query, and re-rank the
/// network's first candidates where asked.
pub(crate) fn retrieve(describer: &Describer, shards: &ShardSet, set: &str, job: RetrievalJob) -> Result<Retrieval> {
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
/// by recall; the metrics of [`crate::eval::evaluate`] without its files).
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
