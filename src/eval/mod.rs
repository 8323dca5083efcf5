//! Descriptors and retrieval (spec §10): batched descriptors of scans and tiles, cosine
//! similarity by matrix products, the top-k results of every query, Recall@1/5/10 m of the
//! top-1, top-5 and top-1 % results with their upper bounds, the recall@N curve, and the
//! per-query table.
//!
//! Ties in similarity go to the lower database index. Distances are 2-D, in metres, in one local
//! East-North frame for queries and tiles (float64), inclusive of the threshold.

use crate::error::{Error, Result};
use crate::geo::projection::Projection;
use crate::net::batch::scan_inputs;
use crate::net::batch::PolarResampler;
use crate::net::model::Opal;
use crate::shards::{ScanRecord, ShardSet, TileRecord};
use crate::util::output::write_atomic;
use crate::util::plot::Canvas;
use crate::util::progress::Progress;
use crate::util::rng::Rng;
use burn::prelude::*;
use rayon::prelude::*;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// Recall thresholds in metres.
pub const THRESHOLDS_M: [f64; 3] = [1.0, 5.0, 10.0];
/// The recall@N curve runs over N = 1..=CURVE_N.
pub const CURVE_N: usize = 25;
/// Scans and tiles per descriptor batch.
pub const SCANS_PER_BATCH: usize = 4;
pub const TILES_PER_BATCH: usize = 16;
/// Queries per similarity matrix product.
const QUERIES_PER_PRODUCT: usize = 256;

/// Descriptors, row-major `[n, dim]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Descriptors {
    pub dim: usize,
    pub values: Vec<f32>,
}

impl Descriptors {
    pub fn len(&self) -> usize {
        self.values.len().checked_div(self.dim).unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    pub fn row(&self, i: usize) -> &[f32] {
        &self.values[i * self.dim..(i + 1) * self.dim]
    }

    fn push(&mut self, t: Tensor<2>) {
        self.dim = t.dims()[1];
        self.values.extend(t.into_data().try_into_vec::<f32>().expect("float32 descriptors"));
    }
}

/// Descriptors of scans, `SCANS_PER_BATCH` at a time (`seed` draws the per-voxel cap). `model`
/// should be a validation snapshot (`model.valid()`).
pub fn scan_descriptors(model: &Opal, scans: &[ScanRecord], seed: u64, device: &Device) -> Descriptors {
    let mut d = Descriptors { dim: 0, values: Vec::new() };
    for (b, chunk) in scans.chunks(SCANS_PER_BATCH).enumerate() {
        d.push(model.lidar_descriptors(&scan_inputs(chunk), seed ^ b as u64, device));
    }
    d
}

/// Descriptors of tiles (rasters and first invisible rings), `TILES_PER_BATCH` at a time.
pub fn tile_descriptors(model: &Opal, sampler: &PolarResampler, tiles: &[(&[u8], [u16; 360])]) -> Descriptors {
    let mut d = Descriptors { dim: 0, values: Vec::new() };
    for chunk in tiles.chunks(TILES_PER_BATCH) {
        let rasters: Vec<&[u8]> = chunk.iter().map(|t| t.0).collect();
        let rings: Vec<[u16; 360]> = chunk.iter().map(|t| t.1).collect();
        d.push(model.map_descriptors(sampler, &rasters, &rings));
    }
    d
}

/// Descriptors of tile records.
pub fn tile_record_descriptors(model: &Opal, sampler: &PolarResampler, tiles: &[TileRecord]) -> Descriptors {
    let t: Vec<(&[u8], [u16; 360])> = tiles.iter().map(|t| (&t.raster[..], t.vis_first_ring)).collect();
    tile_descriptors(model, sampler, &t)
}

/// The `k` most similar database rows of every query (cosine of L2-normalised descriptors),
/// best first, with their similarities.
pub fn top_k(queries: &Descriptors, db: &Descriptors, k: usize, device: &Device) -> Vec<Vec<(usize, f32)>> {
    let (n, dim) = (db.len(), db.dim);
    let k = k.min(n);
    let dbt = Tensor::<2>::from_data(TensorData::new(db.values.clone(), [n, dim]), device).transpose();
    let mut out = Vec::with_capacity(queries.len());
    for start in (0..queries.len()).step_by(QUERIES_PER_PRODUCT) {
        let m = (queries.len() - start).min(QUERIES_PER_PRODUCT);
        let q = Tensor::<2>::from_data(
            TensorData::new(queries.values[start * dim..(start + m) * dim].to_vec(), [m, dim]),
            device,
        );
        let sim: Vec<f32> = q.matmul(dbt.clone()).into_data().try_into_vec::<f32>().expect("similarities");
        for row in sim.chunks_exact(n) {
            let mut idx: Vec<usize> = (0..n).collect();
            let better = |a: &usize, b: &usize| row[*b].total_cmp(&row[*a]).then(a.cmp(b));
            if k < n {
                idx.select_nth_unstable_by(k, better);
                idx.truncate(k);
            }
            idx.sort_by(better);
            out.push(idx.into_iter().map(|i| (i, row[i])).collect());
        }
    }
    out
}

/// `k` of the top-1 % results: `max(1, ⌊0.01 N⌋)`.
pub fn top_one_percent(n_db: usize) -> usize {
    (n_db / 100).max(1)
}

/// Recall tables of a retrieval.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Recalls {
    pub queries: usize,
    pub database: usize,
    /// k of each row: 1, 5 and the top-1 % k.
    pub k: [usize; 3],
    /// `recall[row][threshold]`: rows top-1, top-5, top-1 %; thresholds 1, 5, 10 m.
    pub recall: [[f64; 3]; 3],
    /// Share of queries with any database entry within each threshold (the ceiling of every
    /// recall).
    pub upper_bound: [f64; 3],
    /// `curve[n - 1][threshold]`: recall of the top-n results, n = 1..=25.
    pub curve: Vec<[f64; 3]>,
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Recalls of `top` (from [`top_k`], at least `max(25, top-1 % k)` long or the whole database)
/// for queries at `query_xy` and a database at `db_xy`.
pub fn recalls(top: &[Vec<(usize, f32)>], query_xy: &[[f64; 2]], db_xy: &[[f64; 2]]) -> Recalls {
    let q = query_xy.len().max(1) as f64;
    let k = [1, 5, top_one_percent(db_xy.len())];
    // the rank of the first hit per query and threshold
    let first_hit: Vec<[usize; 3]> = top
        .iter()
        .zip(query_xy)
        .map(|(t, &xy)| {
            std::array::from_fn(|x| {
                t.iter().position(|&(j, _)| dist(db_xy[j], xy) <= THRESHOLDS_M[x]).map_or(usize::MAX, |r| r + 1)
            })
        })
        .collect();
    let share = |n: usize, x: usize| first_hit.iter().filter(|h| h[x] <= n).count() as f64 / q;
    let upper_bound = std::array::from_fn(|x| {
        query_xy.iter().filter(|&&xy| db_xy.iter().any(|&d| dist(d, xy) <= THRESHOLDS_M[x])).count() as f64 / q
    });
    Recalls {
        queries: query_xy.len(),
        database: db_xy.len(),
        k,
        recall: std::array::from_fn(|r| std::array::from_fn(|x| share(k[r], x))),
        upper_bound,
        curve: (1..=CURVE_N).map(|n| std::array::from_fn(|x| share(n, x))).collect(),
    }
}

impl Recalls {
    /// The 3 x 3 table (and the upper bounds) as text.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{} queries, {} database tiles (top-1 % = top-{})\n{:<10}{:>9}{:>9}{:>9}\n",
            self.queries, self.database, self.k[2], "recall", "@1 m", "@5 m", "@10 m"
        );
        for (name, row) in ["top-1", "top-5", "top-1 %"].iter().zip(&self.recall) {
            s += &format!("{name:<10}{:>9.4}{:>9.4}{:>9.4}\n", row[0], row[1], row[2]);
        }
        let u = self.upper_bound;
        s += &format!("{:<10}{:>9.4}{:>9.4}{:>9.4}\n", "ceiling", u[0], u[1], u[2]);
        s
    }
}

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvalJob {
    /// A checkpoint folder (`config.json` + `model.bpk`) or a run folder (its `best/`).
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

/// A checkpoint folder: `path` itself, or `path/best` for a run folder.
pub fn checkpoint_of(path: &Path) -> PathBuf {
    if path.join("model.bpk").exists() || !path.join("best").exists() {
        path.into()
    } else {
        path.join("best")
    }
}

/// What a set evaluates: the query frames, the database's tile shards and name, and the
/// sequence its tiles must have (`pairs` sets).
struct Members {
    seq: String,
    frames: Vec<i32>,
    files: Vec<PathBuf>,
    db: String,
    seq_filter: Option<String>,
}

/// The queries (scans with positions) and database tiles of a set. An `eval` set pairs its
/// sequence's scans with every tile of its database; a `pairs` set with the training tiles of
/// its sequence.
fn set_members(shards: &ShardSet, name: &str) -> Result<Members> {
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
    let seq_filter = (set.kind == "pairs").then(|| set.seq.clone());
    Ok(Members { seq: set.seq.clone(), frames, files, db: set.tiles.clone(), seq_filter })
}

/// Rows of these shards, from the manifest.
fn shard_rows(shards: &ShardSet, files: &[PathBuf]) -> usize {
    let names: Vec<_> = files.iter().filter_map(|f| f.file_name()).collect();
    shards.manifest.shards.iter().filter(|e| names.iter().any(|n| *n == e.name.as_str())).map(|e| e.rows).sum()
}

/// The database tiles of a set and their descriptors, streamed shard by shard.
fn database(
    model: &Opal,
    shards: &ShardSet,
    files: &[PathBuf],
    db: &str,
    seq: Option<&str>,
    device: &Device,
    progress: &Progress,
) -> Result<(Vec<TileRecord>, Descriptors)> {
    let sampler = PolarResampler::new(model.grid(), device);
    let (mut metas, mut desc) = (Vec::new(), Descriptors { dim: 0, values: Vec::new() });
    for f in files {
        let mut tiles = shards.read_tile_shard(f, db)?;
        tiles.retain(|t| seq.is_none_or(|s| t.seq == s));
        for chunk in tiles.chunks(TILES_PER_BATCH) {
            let d = tile_record_descriptors(model, &sampler, chunk);
            desc.dim = d.dim;
            desc.values.extend(d.values);
            progress.inc(chunk.len() as u64);
        }
        // keep positions only: the rasters are done with
        metas.extend(tiles.into_iter().map(|t| TileRecord { raster: Vec::new(), ..t }));
    }
    Ok((metas, desc))
}

/// The query scans of a set (rotated if asked), their positions and descriptors, streamed in
/// batches.
fn queries(
    model: &Opal,
    shards: &ShardSet,
    seq: &str,
    frames: &[i32],
    rotate: Option<u64>,
    device: &Device,
    progress: &Progress,
) -> Result<(Vec<Option<[f64; 2]>>, Descriptors)> {
    let mut lat_lon = Vec::new();
    let mut desc = Descriptors { dim: 0, values: Vec::new() };
    for chunk in frames.chunks(SCANS_PER_BATCH) {
        let mut scans: Vec<ScanRecord> = chunk.par_iter().map(|&f| shards.scan(seq, f)).collect::<Result<_>>()?;
        for s in &mut scans {
            lat_lon.push(s.lat_lon);
            if let Some(seed) = rotate {
                let k = Rng::derive(seed, s.frame as u64).below(crate::net::augment::YAW_SECTORS as u64) as usize;
                crate::net::augment::rotate_scan(s, k);
            }
        }
        let d = scan_descriptors(model, &scans, 0, device);
        desc.dim = d.dim;
        desc.values.extend(d.values);
        progress.inc(chunk.len() as u64);
    }
    Ok((lat_lon, desc))
}

/// Evaluate a checkpoint on a set: descriptors, retrieval, recalls, and the files of `out`
/// (`metrics.json`, `recall_curve.csv`, `recall_curve.png`, `queries.csv`, `trajectory.png`).
pub fn evaluate(job: &EvalJob, verbose: bool) -> Result<EvalReport> {
    let t0 = Instant::now();
    let shards = ShardSet::open(&job.shards)?;
    shards.verify()?;
    let Members { seq, frames, files, db, seq_filter } = set_members(&shards, &job.set)?;
    let device = crate::train::compute_device();
    let ckpt = checkpoint_of(&job.model);
    let (_, model) = crate::train::load_model(&ckpt, &device)?;
    let model = model.valid();
    let map = job.map.as_ref().map(|d| crate::tiledb::read_manifest(d).map(|m| (d.clone(), m))).transpose()?;
    let bar = |label: &str, n: usize| if verbose { Progress::new(label, n as u64) } else { Progress::hidden() };
    let p = bar("database", shard_rows(&shards, &files));
    let (tiles, db_desc) = database(&model, &shards, &files, &db, seq_filter.as_deref(), &device, &p)?;
    p.finish();
    if tiles.is_empty() {
        return Err(Error::Invalid {
            path: job.shards.clone(),
            msg: format!("set {:?}: the database is empty", job.set),
        });
    }
    let p = bar("queries", frames.len());
    let (query_ll, q_desc) = queries(&model, &shards, &seq, &frames, job.rotate_queries, &device, &p)?;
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
    let top = top_k(&q_desc, &db_desc, k, &device);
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
    write_outputs(job, &ckpt, &report, &tiles, &db_xy, map.as_ref())?;
    Ok(report)
}

const NAMES: [&str; 3] = ["top1", "top5", "top1pct"];

fn write_outputs(
    job: &EvalJob,
    ckpt: &Path,
    r: &EvalReport,
    tiles: &[TileRecord],
    db_xy: &[[f64; 2]],
    map: Option<&(PathBuf, crate::tiledb::Manifest)>,
) -> Result<()> {
    std::fs::create_dir_all(&job.out).map_err(|e| Error::io(&job.out, e))?;
    let rc = &r.recalls;
    let by_threshold = |row: &[f64; 3]| serde_json::json!({"1m": row[0], "5m": row[1], "10m": row[2]});
    let mut recall = serde_json::Map::new();
    for (n, row) in NAMES.iter().zip(&rc.recall) {
        recall.insert(n.to_string(), by_threshold(row));
    }
    let metrics = serde_json::json!({
        "set": job.set,
        "shards": job.shards,
        "model": ckpt,
        "queries": rc.queries,
        "database": rc.database,
        "k": {"top1": rc.k[0], "top5": rc.k[1], "top1pct": rc.k[2]},
        "recall": recall,
        "upper_bound": by_threshold(&rc.upper_bound),
        "recall_at_n": rc.curve.iter().enumerate().map(|(n, c)| serde_json::json!({"n": n + 1, "1m": c[0], "5m": c[1], "10m": c[2]})).collect::<Vec<_>>(),
        "rotate_queries": job.rotate_queries,
        "database_tiles": tiles.len(),
        "seconds": r.seconds,
    });
    let json = serde_json::to_string_pretty(&metrics).expect("json") + "\n";
    write_atomic(&job.out.join("metrics.json"), |w| w.write_all(json.as_bytes()))?;
    write_atomic(&job.out.join("recall_curve.csv"), |w| {
        writeln!(w, "n,recall_1m,recall_5m,recall_10m")?;
        for (n, c) in rc.curve.iter().enumerate() {
            writeln!(w, "{},{:.6},{:.6},{:.6}", n + 1, c[0], c[1], c[2])?;
        }
        Ok(())
    })?;
    write_atomic(&job.out.join("queries.csv"), |w| {
        writeln!(w, "frame,east,north,top1_tile_id,top1_east,top1_north,distance_m,hit_1m,hit_5m,hit_10m,similarity")?;
        for q in &r.queries {
            writeln!(
                w,
                "{},{:.3},{:.3},{},{:.3},{:.3},{:.3},{},{},{},{:.6}",
                q.frame,
                q.xy[0],
                q.xy[1],
                tiles[q.top1].tile_id,
                q.top1_xy[0],
                q.top1_xy[1],
                q.distance,
                q.hit[0] as u8,
                q.hit[1] as u8,
                q.hit[2] as u8,
                q.similarity
            )?;
        }
        Ok(())
    })?;
    let (w, h, rgb) = curve_picture(rc);
    crate::util::output::write_rgb_png(&job.out.join("recall_curve.png"), w, h, &rgb)?;
    let (w, h, rgb) = trajectory_picture(&r.queries, db_xy, map)?;
    crate::util::output::write_rgb_png(&job.out.join("trajectory.png"), w, h, &rgb)
}

const COLOURS: [[u8; 3]; 3] = [[214, 39, 40], [31, 119, 180], [44, 160, 44]];

/// The recall@N curves (1, 5, 10 m) as a plot.
fn curve_picture(rc: &Recalls) -> (usize, usize, Vec<u8>) {
    let (w, h, left, top, pw, ph) = (640, 420, 56.0, 30.0, 540.0, 330.0);
    let mut c = Canvas::new(w, h, [255, 255, 255]);
    let x = |n: f64| left + (n - 1.0) / (CURVE_N as f64 - 1.0) * pw;
    let y = |v: f64| top + (1.0 - v) * ph;
    for k in 0..=10 {
        let v = k as f64 / 10.0;
        c.line((left, y(v)), (left + pw, y(v)), [230, 230, 230], 1);
        c.text(8, y(v) as usize - 4, &format!("{v:.1}"));
    }
    for n in [1, 5, 10, 15, 20, 25] {
        c.line((x(n as f64), top + ph), (x(n as f64), top + ph + 4.0), [0, 0, 0], 1);
        c.text(x(n as f64) as usize - 4, (top + ph + 8.0) as usize, &n.to_string());
    }
    c.line((left, top), (left, top + ph), [0, 0, 0], 1);
    c.line((left, top + ph), (left + pw, top + ph), [0, 0, 0], 1);
    for t in 0..3 {
        for n in 1..CURVE_N {
            c.line((x(n as f64), y(rc.curve[n - 1][t])), (x(n as f64 + 1.0), y(rc.curve[n][t])), COLOURS[t], 2);
        }
        let (lx, ly) = (left as usize + 380, top as usize + 210 + 14 * t);
        c.line((lx as f64, ly as f64 + 4.0), (lx as f64 + 20.0, ly as f64 + 4.0), COLOURS[t], 2);
        c.text(lx + 26, ly, &format!("{} m", THRESHOLDS_M[t]));
    }
    c.text(left as usize, 10, &format!("recall@N, {} queries, {} tiles", rc.queries, rc.database));
    c.text((left + pw / 2.0) as usize - 8, h - 16, "N");
    (w, h, c.rgb)
}

/// East-North metres to picture pixels.
type ToPixel = Box<dyn Fn([f64; 2]) -> (f64, f64)>;

/// Queries coloured by their top-1 outcome (green within 10 m, red beyond) over the map
/// preview (with `map`) or the database tiles' positions (grey).
fn trajectory_picture(
    queries: &[QueryResult],
    db_xy: &[[f64; 2]],
    map: Option<&(PathBuf, crate::tiledb::Manifest)>,
) -> Result<(usize, usize, Vec<u8>)> {
    let (green, red) = ([20, 170, 60], [220, 30, 30]);
    let (mut c, to_px): (Canvas, ToPixel) = match map {
        Some((dir, m)) => {
            let (w, h, rgb) = crate::util::output::read_rgb_png(&dir.join("preview.png"))?;
            let [xmin, _, _, ymax] = m.provenance.region;
            let ppm = m.ppm;
            (Canvas { width: w, height: h, rgb }, Box::new(move |p| ((p[0] - xmin) * ppm, (ymax - p[1]) * ppm)))
        }
        None => {
            let all = db_xy.iter().chain(queries.iter().map(|q| &q.xy));
            let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
            for p in all {
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1.0);
            let s = 760.0 / span;
            let (w, h) = (((hi[0] - lo[0]) * s) as usize + 40, ((hi[1] - lo[1]) * s) as usize + 40);
            let mut c = Canvas::new(w, h, [255, 255, 255]);
            let f = move |p: [f64; 2]| (20.0 + (p[0] - lo[0]) * s, 20.0 + (hi[1] - p[1]) * s);
            for &p in db_xy {
                c.set(f(p).0 as usize, f(p).1 as usize, [170, 170, 170]);
            }
            (c, Box::new(f))
        }
    };
    for q in queries {
        c.dot(to_px(q.xy), 2.5, if q.hit[2] { green } else { red });
    }
    let hits = queries.iter().filter(|q| q.hit[2]).count();
    c.text_in(8, 8, &format!("top-1 within 10 m: {hits}/{}", queries.len()), [0, 0, 0]);
    Ok((c.width, c.height, c.rgb))
}

/// Write the descriptors of a set's scans and tiles to a Parquet file: one row per scan and
/// per tile (`kind`, `seq`, `frame`, `tile_id`, `descriptor` FixedSizeList<Float32, D>).
/// Returns (scans, tiles) written.
pub fn embed(model: &Opal, shards_dir: &Path, set: &str, out: &Path, verbose: bool) -> Result<(usize, usize)> {
    use arrow_array::builder::{FixedSizeListBuilder, Float32Builder};
    use arrow_array::{ArrayRef, Int32Array, RecordBatch, StringArray, UInt64Array};
    use arrow_schema::{DataType, Field, Schema};
    let shards = ShardSet::open(shards_dir)?;
    shards.verify()?;
    let Members { seq, frames, files, db, seq_filter } = set_members(&shards, set)?;
    let device = crate::train::compute_device();
    let model = model.valid();
    let bar = |label: &str, n: usize| if verbose { Progress::new(label, n as u64) } else { Progress::hidden() };
    let p = bar("tiles", shard_rows(&shards, &files));
    let (tiles, t_desc) = database(&model, &shards, &files, &db, seq_filter.as_deref(), &device, &p)?;
    p.finish();
    let p = bar("scans", frames.len());
    let (_, s_desc) = queries(&model, &shards, &seq, &frames, None, &device, &p)?;
    p.finish();
    let dim = s_desc.dim;
    let item = Arc::new(Field::new("item", DataType::Float32, false));
    let schema = Arc::new(Schema::new(vec![
        Field::new("kind", DataType::Utf8, false),
        Field::new("seq", DataType::Utf8, false),
        Field::new("frame", DataType::Int32, false),
        Field::new("tile_id", DataType::UInt64, true),
        Field::new("descriptor", DataType::FixedSizeList(item.clone(), dim as i32), false),
    ]));
    let n = frames.len() + tiles.len();
    let mut list = FixedSizeListBuilder::new(Float32Builder::with_capacity(n * dim), dim as i32).with_field(item);
    for d in s_desc.values.chunks_exact(dim).chain(t_desc.values.chunks_exact(dim)) {
        list.values().append_slice(d);
        list.append(true);
    }
    let kinds = StringArray::from_iter_values(
        std::iter::repeat_n("scan", frames.len()).chain(std::iter::repeat_n("tile", tiles.len())),
    );
    let seqs = StringArray::from_iter_values(
        std::iter::repeat_n(seq.as_str(), frames.len()).chain(tiles.iter().map(|t| t.seq.as_str())),
    );
    let frame_col = Int32Array::from_iter_values(frames.iter().copied().chain(tiles.iter().map(|t| t.frame)));
    let ids =
        UInt64Array::from_iter(std::iter::repeat_n(None, frames.len()).chain(tiles.iter().map(|t| Some(t.tile_id))));
    let columns: Vec<ArrayRef> =
        vec![Arc::new(kinds), Arc::new(seqs), Arc::new(frame_col), Arc::new(ids), Arc::new(list.finish())];
    let batch = RecordBatch::try_new(schema.clone(), columns)
        .map_err(|e| Error::Invalid { path: out.into(), msg: e.to_string() })?;
    let props = parquet::file::properties::WriterProperties::builder()
        .set_max_row_group_row_count(Some(1024))
        .set_dictionary_enabled(false)
        .set_key_value_metadata(Some(vec![
            parquet::file::metadata::KeyValue::new("opal:set".into(), set.to_string()),
            parquet::file::metadata::KeyValue::new("opal:descriptor_dim".into(), dim.to_string()),
        ]))
        .build();
    write_atomic(out, |w| {
        let mut writer = parquet::arrow::ArrowWriter::try_new(w, schema, Some(props)).map_err(std::io::Error::other)?;
        writer.write(&batch).map_err(std::io::Error::other)?;
        writer.close().map_err(std::io::Error::other)?;
        Ok(())
    })?;
    Ok((frames.len(), tiles.len()))
}
