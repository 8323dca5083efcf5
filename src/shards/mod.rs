//! Training shards: LiDAR scans and map tiles pre-processed once into Parquet, so a trainer has
//! no geometry left to do (spec §6–§7). Schemas: `schemas/scan_shard.json`,
//! `schemas/tile_shard.json`.
//!
//! A shard set folder holds `scans-SEQ-NNNNN.parquet` (one row per frame), `tiles-DB-NNNNN.parquet`
//! (one row per tile of each input database, with its building visibility), `polar_table.parquet`
//! (the map branch's bilinear taps, once) and `manifest.json` (shards, rows, sha256, the inputs
//! and configuration, and the training pairs / evaluation sets). The manifest is rewritten after
//! every finished shard, so an interrupted run resumes: a shard whose file still has the
//! manifest's sha256 and whose inputs are unchanged is kept, the rest is rebuilt.

use crate::consts::{LIDAR_GRID, POLAR_RINGS, POLAR_SECTORS, TILE_BYTES, VIS_SECTORS};
use crate::error::{Error, Result};
use crate::geo::projection::Projection;
use crate::scan::lidar::{self, Options};
use crate::tiledb::positions::Position;
use crate::tiledb::{sha256_file, Kind, TileDb};
use crate::util::output::write_atomic;
use crate::util::progress::Progress;
use arrow_array::builder::{
    FixedSizeListBuilder, Float32Builder, ListBuilder, UInt16Builder, UInt32Builder, UInt8Builder,
};
use arrow_array::{ArrayRef, FixedSizeBinaryArray, Float64Array, Int32Array, RecordBatch, StringArray, UInt32Array};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Version of the shard layout.
pub const SCHEMA_VERSION: u32 = 1;
/// Frames per scan shard, and per row group (one frame, so a reader decodes only the scan it
/// needs).
pub const FRAMES_PER_SHARD: usize = 64;
pub const FRAMES_PER_GROUP: usize = 1;
/// Tiles per tile shard and per row group.
pub const TILES_PER_SHARD: usize = 1024;
pub const TILES_PER_GROUP: usize = 16;

/// Where the scans of a sequence live.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// `ROOT/sequences/SS/velodyne/%06d.bin`, labels in `ROOT/sequences/SS/<labels>/%06d.label`.
    Kitti,
    /// `ROOT/data_3d_raw/SEQ/velodyne_points/data/%010d.bin`, labels in `ROOT/SEQ_pred/%010d.label`
    /// or `ROOT/<labels>/SEQ/%010d.label`.
    Kitti360,
}

/// Which labels to use.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Labels {
    /// Labels from this folder name (`labels`, `pred_labels`, `predictions`, ...).
    Folder(String),
    /// No labels: every label is 0 (recorded in the manifest).
    None,
}

/// The scans of one sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanSource {
    pub seq: String,
    /// Frame number and scan file, in frame order.
    pub frames: Vec<(i32, PathBuf)>,
    /// Label file per frame (when labels are used).
    pub labels: Option<Vec<PathBuf>>,
    /// Positions by frame (from a trajectory), if given.
    pub positions: Vec<Position>,
    /// Heading of the LiDAR x axis (radians, counter-clockwise from East) by frame, if known.
    pub headings: Vec<(i32, f64)>,
}

/// Find the scans of `seq` under `root`.
pub fn find_scans(root: &Path, layout: Layout, seq: &str, labels: &Labels) -> Result<ScanSource> {
    let (dir, width) = match layout {
        Layout::Kitti => (root.join("sequences").join(seq).join("velodyne"), 6),
        Layout::Kitti360 => (root.join("data_3d_raw").join(seq).join("velodyne_points").join("data"), 10),
    };
    let mut frames: Vec<(i32, PathBuf)> = std::fs::read_dir(&dir)
        .map_err(|e| Error::io(&dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "bin"))
        .filter_map(|p| p.file_stem()?.to_str()?.parse::<i32>().ok().map(|f| (f, p)))
        .collect();
    frames.sort();
    if frames.is_empty() {
        return Err(Error::Invalid { path: dir, msg: "no scans (*.bin)".into() });
    }
    let labels = match labels {
        Labels::None => None,
        Labels::Folder(name) => {
            let ldir = match layout {
                Layout::Kitti => root.join("sequences").join(seq).join(name),
                Layout::Kitti360 if name == "pred" => root.join(format!("{seq}_pred")),
                Layout::Kitti360 => root.join(name).join(seq),
            };
            let files: Vec<PathBuf> = frames.iter().map(|(f, _)| ldir.join(format!("{f:0width$}.label"))).collect();
            if let Some(missing) = files.iter().find(|f| !f.exists()) {
                return Err(Error::Invalid {
                    path: missing.clone(),
                    msg: "the scan has no label file (use --labels none to train without labels)".into(),
                });
            }
            Some(files)
        }
    };
    Ok(ScanSource { seq: seq.into(), frames, labels, positions: Vec::new(), headings: Vec::new() })
}

/// A shard in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardEntry {
    pub name: String,
    /// `scan`, `tile` or `table`.
    pub kind: String,
    pub rows: usize,
    pub bytes: u64,
    pub sha256: String,
    /// sha256 of the shard's inputs and configuration: a shard is reused only if it matches.
    pub inputs: String,
}

/// A training pairing or evaluation set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Set {
    pub name: String,
    /// `pairs` (scan frame + its train tile, by seq and frame) or `eval` (scans + a road database).
    pub kind: String,
    pub seq: String,
    /// The tile database (its folder name) the set uses.
    pub tiles: String,
}

/// `manifest.json` of a shard set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub schema_version: u32,
    /// `false` while the run is in progress.
    pub complete: bool,
    pub config: Config,
    pub shards: Vec<ShardEntry>,
    pub sets: Vec<Set>,
}

/// The configuration recorded in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Config {
    pub layout: Option<Layout>,
    pub labels: Labels,
    pub drop_moving: bool,
    pub tile_dbs: Vec<String>,
    pub sequences: Vec<String>,
    pub lidar_grid: [usize; 3],
    pub polar_grid: [usize; 2],
    pub tool: String,
}

/// What to build.
#[derive(Debug, Clone)]
pub struct Job {
    pub out: PathBuf,
    pub tile_dbs: Vec<PathBuf>,
    pub scans: Vec<ScanSource>,
    pub layout: Option<Layout>,
    pub labels: Labels,
    pub options: Options,
    pub frames_per_shard: usize,
    pub tiles_per_shard: usize,
}

/// What building did.
#[derive(Debug, Clone, Default)]
pub struct Summary {
    pub frames: usize,
    pub points: usize,
    pub dropped_non_finite: usize,
    pub dropped_moving: usize,
    pub tiles: usize,
    pub shards_written: usize,
    pub shards_kept: usize,
    pub bytes: u64,
}

/// Shards hold bulk numbers (features, rasters): no dictionaries and no statistics anywhere.
/// Float features barely compress (zstd saves ~18 %) and their decompression dominated the read
/// of a scan, so they are stored plain.
fn props() -> WriterProperties {
    let features = parquet::schema::types::ColumnPath::new(vec!["features".into(), "list".into(), "item".into()]);
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(1).unwrap()))
        .set_column_compression(features, Compression::UNCOMPRESSED)
        .set_dictionary_enabled(false)
        .set_statistics_enabled(EnabledStatistics::None)
        .build()
}

/// The Arrow schema of scan shards.
pub fn scan_schema() -> Schema {
    let item = |t: DataType| Arc::new(Field::new("item", t, false));
    Schema::new(vec![
        Field::new("seq", DataType::Utf8, false),
        Field::new("frame", DataType::Int32, false),
        Field::new("lat", DataType::Float64, true),
        Field::new("lon", DataType::Float64, true),
        Field::new("east", DataType::Float64, true),
        Field::new("north", DataType::Float64, true),
        Field::new("heading", DataType::Float64, true),
        Field::new("n_points", DataType::UInt32, false),
        Field::new("cell", DataType::List(item(DataType::UInt32)), false),
        Field::new("features", DataType::List(item(DataType::Float32)), false),
        Field::new("labels", DataType::List(item(DataType::UInt8)), false),
        Field::new("vis_max_range", DataType::FixedSizeList(item(DataType::Float32), VIS_SECTORS as i32), false),
    ])
}

/// The Arrow schema of tile shards: the database's name, the tile fields, the visibility.
pub fn tile_schema() -> Schema {
    let item = Arc::new(Field::new("item", DataType::UInt16, false));
    let mut fields = vec![Field::new("db", DataType::Utf8, false)];
    fields.extend(crate::tiledb::tile_fields());
    fields.push(Field::new("vis_first_ring", DataType::FixedSizeList(item, POLAR_SECTORS as i32), false));
    Schema::new(fields)
}

/// One pre-processed frame.
struct Frame {
    frame: i32,
    position: Option<([f64; 2], [f64; 2])>,
    heading: Option<f64>,
    data: lidar::Processed,
}

/// Pre-process one frame, its points sorted by polar cell.
fn frame(src: &ScanSource, k: usize, options: Options, proj: Option<&Projection>) -> Result<Frame> {
    let (f, path) = &src.frames[k];
    let points = lidar::read_bin(path)?;
    let raw = match &src.labels {
        Some(l) => Some((lidar::read_labels(&l[k], points.len())?, l[k].clone())),
        None => None,
    };
    let mut data = lidar::process(&points, raw.as_ref().map(|(r, p)| (r.as_slice(), p.as_path())), options)?;
    data.sort_by_cell();
    let position = src.positions.iter().find(|p| p.frame == *f).map(|p| {
        let en = proj.map(|pr| pr.project_unchecked(p.lat, p.lon)).unwrap_or([f64::NAN; 2]);
        ([p.lat, p.lon], en)
    });
    let heading = src.headings.iter().find(|h| h.0 == *f).map(|h| h.1);
    Ok(Frame { frame: *f, position, heading, data })
}

fn scan_batch(seq: &str, frames: &[Frame]) -> RecordBatch {
    let opt =
        |f: &dyn Fn(&Frame) -> Option<f64>| Arc::new(Float64Array::from(frames.iter().map(f).collect::<Vec<_>>()));
    let mut cell = ListBuilder::new(UInt32Builder::new()).with_field(Field::new("item", DataType::UInt32, false));
    let mut feats = ListBuilder::new(Float32Builder::new()).with_field(Field::new("item", DataType::Float32, false));
    let mut labels = ListBuilder::new(UInt8Builder::new()).with_field(Field::new("item", DataType::UInt8, false));
    let mut vis = FixedSizeListBuilder::new(Float32Builder::new(), VIS_SECTORS as i32).with_field(Field::new(
        "item",
        DataType::Float32,
        false,
    ));
    for f in frames {
        for g in &f.data.grid {
            cell.values().append_value(g[0] as u32 * LIDAR_GRID[1] as u32 + g[1] as u32);
        }
        cell.append(true);
        feats.values().append_slice(f.data.features.as_flattened());
        feats.append(true);
        labels.values().append_slice(&f.data.labels);
        labels.append(true);
        vis.values().append_slice(&f.data.vis_max_range);
        vis.append(true);
    }
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(frames.iter().map(|_| seq))),
        Arc::new(Int32Array::from_iter_values(frames.iter().map(|f| f.frame))),
        opt(&|f| f.position.map(|p| p.0[0])),
        opt(&|f| f.position.map(|p| p.0[1])),
        opt(&|f| f.position.map(|p| p.1[0]).filter(|v| v.is_finite())),
        opt(&|f| f.position.map(|p| p.1[1]).filter(|v| v.is_finite())),
        opt(&|f| f.heading),
        Arc::new(UInt32Array::from_iter_values(frames.iter().map(|f| f.data.kept.len() as u32))),
        Arc::new(cell.finish()),
        Arc::new(feats.finish()),
        Arc::new(labels.finish()),
        Arc::new(vis.finish()),
    ];
    RecordBatch::try_new(Arc::new(scan_schema()), columns).expect("columns match the scan schema")
}

fn tile_batch(db: &str, tiles: &[crate::tiledb::Tile]) -> RecordBatch {
    let mut rings = FixedSizeListBuilder::new(UInt16Builder::new(), POLAR_SECTORS as i32).with_field(Field::new(
        "item",
        DataType::UInt16,
        false,
    ));
    let firsts: Vec<[u16; POLAR_SECTORS]> =
        tiles.par_iter().map(|t| crate::map::polar::first_invisible_ring(&t.raster)).collect();
    for f in &firsts {
        rings.values().append_slice(f);
        rings.append(true);
    }
    let mut raster = Vec::with_capacity(tiles.len() * TILE_BYTES);
    for t in tiles {
        raster.extend_from_slice(&t.raster);
    }
    let mut columns: Vec<ArrayRef> = vec![Arc::new(StringArray::from_iter_values(tiles.iter().map(|_| db)))];
    columns.extend(crate::tiledb::tile_columns(tiles.iter().map(|t| &t.meta), raster));
    columns.push(Arc::new(rings.finish()));
    RecordBatch::try_new(Arc::new(tile_schema()), columns).expect("columns match the tile schema")
}

fn table_batch() -> RecordBatch {
    let t = crate::map::polar::sample_table();
    let mut taps = FixedSizeListBuilder::new(arrow_array::builder::Int32Builder::new(), 4).with_field(Field::new(
        "item",
        DataType::Int32,
        false,
    ));
    let mut weights =
        FixedSizeListBuilder::new(Float32Builder::new(), 4).with_field(Field::new("item", DataType::Float32, false));
    for (tp, w) in t.taps.iter().zip(&t.weights) {
        taps.values().append_slice(tp);
        taps.append(true);
        weights.values().append_slice(w);
        weights.append(true);
    }
    let cols: Vec<ArrayRef> = vec![Arc::new(taps.finish()), Arc::new(weights.finish())];
    RecordBatch::try_new(Arc::new(table_schema()), cols).expect("table schema")
}

/// The Arrow schema of `polar_table.parquet`: one row per polar cell (ring * 360 + angle).
pub fn table_schema() -> Schema {
    let item = |t: DataType| Arc::new(Field::new("item", t, false));
    Schema::new(vec![
        Field::new("taps", DataType::FixedSizeList(item(DataType::Int32), 4), false),
        Field::new("weights", DataType::FixedSizeList(item(DataType::Float32), 4), false),
    ])
}

/// A writer that hashes (sha256) and counts what passes through it.
struct Hashing<W> {
    inner: W,
    sha: Sha256,
    bytes: u64,
}

impl<W: Write> Write for Hashing<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.sha.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// Write batches to `path` atomically (temporary name, then rename); returns the file's size
/// and sha256, hashed while writing.
fn write_parquet(
    path: &Path,
    schema: Schema,
    batches: impl Iterator<Item = Result<RecordBatch>>,
) -> Result<(u64, String)> {
    let tmp =
        path.with_file_name(format!(".{}.tmp-{}", path.file_name().unwrap().to_string_lossy(), std::process::id()));
    let r = (|| -> Result<(u64, String)> {
        let file = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let sink = Hashing { inner: std::io::BufWriter::with_capacity(1 << 20, file), sha: Sha256::new(), bytes: 0 };
        let pq = |e: parquet::errors::ParquetError| Error::io(&tmp, std::io::Error::other(e));
        let mut w = ArrowWriter::try_new(sink, Arc::new(schema), Some(props())).map_err(pq)?;
        for b in batches {
            w.write(&b?).map_err(pq)?;
            w.flush().map_err(pq)?;
        }
        let mut sink = w.into_inner().map_err(pq)?;
        sink.flush().map_err(|e| Error::io(&tmp, e))?;
        let (bytes, sha) = (sink.bytes, format!("{:x}", sink.sha.finalize()));
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
        Ok((bytes, sha))
    })();
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}

/// A key of a shard's inputs: sha256 over the configuration and each input's name, size and
/// modification time (so a changed input rebuilds the shard).
fn inputs_key(config: &Config, extra: &str, files: &[&Path]) -> String {
    let mut h = Sha256::new();
    h.update(serde_json::to_string(config).unwrap());
    h.update(extra);
    for f in files {
        h.update(f.to_string_lossy().as_bytes());
        if let Ok(m) = std::fs::metadata(f) {
            h.update(m.len().to_le_bytes());
            if let Ok(t) = m.modified().map(|t| t.duration_since(std::time::UNIX_EPOCH).unwrap_or_default()) {
                h.update(t.as_nanos().to_le_bytes());
            }
        }
    }
    format!("{:x}", h.finalize())
}

/// Read `DIR/manifest.json` of a shard set, checking the schema version.
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    crate::util::output::read_manifest(dir, |m: &Manifest| m.schema_version, SCHEMA_VERSION)
}

/// One unit of work: a shard to produce.
enum Work<'a> {
    Scans { src: &'a ScanSource, range: std::ops::Range<usize>, proj: Option<Projection> },
    Tiles { db: Arc<TileDb>, name: String, range: std::ops::Range<usize> },
    Table,
}

/// Build (or resume) the shard set of `job`.
pub fn build(job: &Job) -> Result<Summary> {
    std::fs::create_dir_all(&job.out).map_err(|e| Error::io(&job.out, e))?;
    // stale temporary files of an interrupted run
    for e in std::fs::read_dir(&job.out).map_err(|e| Error::io(&job.out, e))?.flatten() {
        if e.file_name().to_string_lossy().contains(".tmp-") {
            let _ = std::fs::remove_file(e.path());
        }
    }
    let dbs: Vec<(String, Arc<TileDb>)> = job
        .tile_dbs
        .iter()
        .map(|d| {
            let name = d.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "db".into());
            TileDb::open(d).map(|db| (name, Arc::new(db)))
        })
        .collect::<Result<_>>()?;
    let config = Config {
        layout: job.layout,
        labels: job.labels.clone(),
        drop_moving: job.options.drop_moving,
        tile_dbs: dbs.iter().map(|d| d.0.clone()).collect(),
        sequences: job.scans.iter().map(|s| s.seq.clone()).collect(),
        lidar_grid: LIDAR_GRID,
        polar_grid: [POLAR_RINGS, POLAR_SECTORS],
        tool: format!("opal-rs {}", env!("CARGO_PKG_VERSION")),
    };
    // sets: pairs with the train database of the same sequence, eval with road databases
    let mut sets = Vec::new();
    for s in &job.scans {
        for (name, db) in &dbs {
            let seq_of_db = db.metas().first().map(|m| m.seq.clone()).unwrap_or_default();
            match db.manifest.kind {
                Kind::Train if seq_of_db == s.seq => sets.push(Set {
                    name: format!("train-{}", s.seq),
                    kind: "pairs".into(),
                    seq: s.seq.clone(),
                    tiles: name.clone(),
                }),
                Kind::Db => sets.push(Set {
                    name: format!("eval-{}-{name}", s.seq),
                    kind: "eval".into(),
                    seq: s.seq.clone(),
                    tiles: name.clone(),
                }),
                _ => {}
            }
        }
    }
    // the work, in manifest order
    let mut work: Vec<(String, String, Work)> =
        vec![("polar_table.parquet".into(), inputs_key(&config, "table", &[]), Work::Table)];
    for s in &job.scans {
        // east/north in the projection of this sequence's paired database, else the first one
        let proj_db = dbs
            .iter()
            .find(|(_, d)| d.manifest.kind == Kind::Train && d.metas().first().is_some_and(|m| m.seq == s.seq))
            .or(dbs.first());
        let proj = proj_db.map(|(_, d)| {
            Projection::new(d.manifest.provenance.projection_origin[0], d.manifest.provenance.projection_origin[1])
        });
        let per = job.frames_per_shard.max(1);
        let positions = format!("{:x}", Sha256::digest(format!("{:?} {:?}", s.positions, s.headings)));
        for (k, start) in (0..s.frames.len()).step_by(per).enumerate() {
            let range = start..(start + per).min(s.frames.len());
            let mut files: Vec<&Path> = s.frames[range.clone()].iter().map(|f| f.1.as_path()).collect();
            if let Some(l) = &s.labels {
                files.extend(l[range.clone()].iter().map(|p| p.as_path()));
            }
            let extra = format!("scans {} {positions} {:?}", s.seq, proj.map(|p| p.origin()));
            work.push((
                format!("scans-{}-{k:05}.parquet", s.seq),
                inputs_key(&config, &extra, &files),
                Work::Scans { src: s, range, proj },
            ));
        }
    }
    for (name, db) in &dbs {
        let per = job.tiles_per_shard.max(1);
        let sha: Vec<String> = db.manifest.files.iter().map(|f| f.sha256.clone()).collect();
        for (k, start) in (0..db.len()).step_by(per).enumerate() {
            let range = start..(start + per).min(db.len());
            let extra = format!("tiles {name} {sha:?} {range:?}");
            work.push((
                format!("tiles-{name}-{k:05}.parquet"),
                inputs_key(&config, &extra, &[]),
                Work::Tiles { db: db.clone(), name: name.clone(), range },
            ));
        }
    }
    // what an earlier run left that is still valid
    let old: Vec<ShardEntry> = read_manifest(&job.out).map(|m| m.shards).unwrap_or_default();
    let keep = |name: &str, key: &str| -> Option<ShardEntry> {
        let e = old.iter().find(|e| e.name == name && e.inputs == key)?;
        (sha256_file(&job.out.join(name)).ok()? == e.sha256).then(|| e.clone())
    };
    let done: Mutex<Vec<Option<ShardEntry>>> = Mutex::new(work.iter().map(|(n, k, _)| keep(n, k)).collect());
    let kept = done.lock().unwrap().iter().filter(|e| e.is_some()).count();
    let manifest_now = |complete: bool, done: &[Option<ShardEntry>]| -> Result<()> {
        let m = Manifest {
            schema_version: SCHEMA_VERSION,
            complete,
            config: config.clone(),
            shards: done.iter().flatten().cloned().collect(),
            sets: sets.clone(),
        };
        let json = serde_json::to_string_pretty(&m).expect("serialisable");
        write_atomic(&job.out.join("manifest.json"), |w| w.write_all(json.as_bytes()))
    };
    manifest_now(false, &done.lock().unwrap())?;
    let total_frames: usize = job.scans.iter().map(|s| s.frames.len()).sum();
    let progress = Progress::new("shards", (total_frames + dbs.iter().map(|d| d.1.len()).sum::<usize>()) as u64);
    let summary = Mutex::new(Summary { shards_kept: kept, ..Default::default() });
    let todo: Vec<usize> = (0..work.len()).filter(|&i| done.lock().unwrap()[i].is_none()).collect();
    todo.par_iter().with_max_len(1).try_for_each(|&i| -> Result<()> {
        let (name, key, w) = &work[i];
        let path = job.out.join(name);
        let (kind, rows, (bytes, sha256)) = match w {
            Work::Table => {
                let written = write_parquet(&path, table_schema(), std::iter::once(Ok(table_batch())))?;
                ("table", POLAR_RINGS * POLAR_SECTORS, written)
            }
            Work::Scans { src, range, proj } => {
                let frames: Vec<usize> = range.clone().collect();
                let stats = Mutex::new((0usize, 0usize, 0usize));
                // frames are pre-processed in parallel, a few row groups ahead of the writer
                let ahead = FRAMES_PER_GROUP * rayon::current_num_threads().max(1) * 2;
                let batches = frames.chunks(ahead).flat_map(|chunk| {
                    let fr: Result<Vec<Frame>> =
                        chunk.par_iter().map(|&k| frame(src, k, job.options, proj.as_ref())).collect();
                    let groups: Vec<Result<RecordBatch>> = match fr {
                        Err(e) => vec![Err(e)],
                        Ok(fr) => {
                            let mut s = stats.lock().unwrap();
                            for f in &fr {
                                s.0 += f.data.kept.len();
                                s.1 += f.data.non_finite;
                                s.2 += f.data.moving;
                            }
                            progress.inc(fr.len() as u64);
                            fr.chunks(FRAMES_PER_GROUP).map(|g| Ok(scan_batch(&src.seq, g))).collect()
                        }
                    };
                    groups
                });
                let written = write_parquet(&path, scan_schema(), batches)?;
                let (p, nf, mv) = *stats.lock().unwrap();
                let mut s = summary.lock().unwrap();
                s.frames += frames.len();
                s.points += p;
                s.dropped_non_finite += nf;
                s.dropped_moving += mv;
                ("scan", frames.len(), written)
            }
            Work::Tiles { db, name: dbname, range } => {
                let rows: Vec<usize> = range.clone().collect();
                let batches = rows.chunks(TILES_PER_GROUP).map(|chunk| {
                    let tiles = db.read_range(chunk[0]..chunk[chunk.len() - 1] + 1)?;
                    progress.inc(tiles.len() as u64);
                    Ok(tile_batch(dbname, &tiles))
                });
                let written = write_parquet(&path, tile_schema(), batches)?;
                summary.lock().unwrap().tiles += rows.len();
                ("tile", rows.len(), written)
            }
        };
        let entry = ShardEntry { name: name.clone(), kind: kind.into(), rows, bytes, sha256, inputs: key.clone() };
        let mut d = done.lock().unwrap();
        d[i] = Some(entry);
        summary.lock().unwrap().shards_written += 1;
        manifest_now(false, &d)
    })?;
    progress.finish();
    let d = done.into_inner().unwrap();
    // shards of an earlier run that this one does not produce
    for e in &old {
        if !work.iter().any(|(n, _, _)| n == &e.name) {
            let _ = std::fs::remove_file(job.out.join(&e.name));
        }
    }
    manifest_now(true, &d)?;
    let mut s = summary.into_inner().unwrap();
    s.bytes = d.iter().flatten().map(|e| e.bytes).sum();
    Ok(s)
}

/// A scan as the trainer needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanRecord {
    pub seq: String,
    pub frame: i32,
    /// Polar cell per point (ρ index * 360 + φ index), sorted.
    pub cells: Vec<u32>,
    /// 8 features per point.
    pub features: Vec<[f32; 8]>,
    pub labels: Vec<u8>,
    pub vis_max_range: Vec<f32>,
    /// WGS84 position of the frame, when the shard set was built with a trajectory.
    pub lat_lon: Option<[f64; 2]>,
}

/// A tile of a shard set as the trainer and evaluator need it.
#[derive(Debug, Clone, PartialEq)]
pub struct TileRecord {
    pub tile_id: u64,
    pub seq: String,
    pub frame: i32,
    pub lat: f64,
    pub lon: f64,
    /// `[3, 200, 200]` class raster.
    pub raster: Vec<u8>,
    pub vis_first_ring: [u16; POLAR_SECTORS],
}

/// A shard set opened for reading: which file and row group holds every scan and training tile.
pub struct ShardSet {
    pub dir: PathBuf,
    pub manifest: Manifest,
    /// (seq, frame) -> (scan shard, row group, row in group).
    scans: rustc_hash::FxHashMap<(String, i32), (PathBuf, usize, usize)>,
    /// (db, seq, frame) -> (tile shard, row group, row in group), for training tiles.
    tiles: rustc_hash::FxHashMap<(String, String, i32), (PathBuf, usize, usize)>,
    /// Parsed footers of the shards, so a read does not parse them again.
    footers: rustc_hash::FxHashMap<PathBuf, parquet::arrow::arrow_reader::ArrowReaderMetadata>,
}

fn open_parquet(path: &Path) -> Result<parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder<File>> {
    let f = File::open(path).map_err(|e| Error::io(path, e))?;
    parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f)
        .map_err(|e| Error::Invalid { path: path.into(), msg: e.to_string() })
}

/// Read `columns` of the rows of row group `group` (all of the file's row groups when `None`),
/// with the file's already parsed footer if given.
fn read_columns(
    path: &Path,
    footer: Option<&parquet::arrow::arrow_reader::ArrowReaderMetadata>,
    group: Option<usize>,
    columns: &[usize],
) -> Result<Vec<RecordBatch>> {
    let b = match footer {
        Some(m) => parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::new_with_metadata(
            File::open(path).map_err(|e| Error::io(path, e))?,
            m.clone(),
        ),
        None => open_parquet(path)?,
    };
    let mask = parquet::arrow::ProjectionMask::roots(b.parquet_schema(), columns.iter().copied());
    let b = b.with_projection(mask).with_batch_size(1 << 20);
    let b = match group {
        Some(g) => b.with_row_groups(vec![g]),
        None => b,
    };
    let reader = b.build().map_err(|e| Error::Invalid { path: path.into(), msg: e.to_string() })?;
    reader.map(|r| r.map_err(|e| Error::Invalid { path: path.into(), msg: e.to_string() })).collect()
}

fn col<'a, T: 'static>(b: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a T> {
    b.column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| Error::Invalid { path: path.into(), msg: format!("column {name:?} missing or mistyped") })
}

/// A `vis_first_ring` value (360 rings) of row `row` of `path`.
fn first_rings(r: &[u16], path: &Path, row: usize) -> Result<[u16; POLAR_SECTORS]> {
    r.try_into().map_err(|_| Error::Invalid {
        path: path.into(),
        msg: format!("row {row}: vis_first_ring has {} values, not {POLAR_SECTORS}", r.len()),
    })
}

/// (row group, row within it) of file row `row`.
fn locate(groups: &[usize], row: usize) -> (usize, usize) {
    let mut start = 0;
    for (g, &n) in groups.iter().enumerate() {
        if row < start + n {
            return (g, row - start);
        }
        start += n;
    }
    (groups.len(), 0)
}

impl ShardSet {
    /// Open a complete shard set: the schema version must match and every shard must exist.
    pub fn open(dir: &Path) -> Result<ShardSet> {
        let manifest = read_manifest(dir)?;
        if !manifest.complete {
            return Err(Error::Invalid {
                path: dir.join("manifest.json"),
                msg: "the shard set is incomplete (rerun opal-build shards)".into(),
            });
        }
        let (mut scans, mut tiles) = (rustc_hash::FxHashMap::default(), rustc_hash::FxHashMap::default());
        let mut footers = rustc_hash::FxHashMap::default();
        for e in &manifest.shards {
            let path = dir.join(&e.name);
            let footer = open_parquet(&path)?.metadata().clone();
            let groups: Vec<usize> = footer.row_groups().iter().map(|g| g.num_rows() as usize).collect();
            let file = File::open(&path).map_err(|e| Error::io(&path, e))?;
            let meta = parquet::arrow::arrow_reader::ArrowReaderMetadata::load(&file, Default::default())
                .map_err(|e| Error::Invalid { path: path.clone(), msg: e.to_string() })?;
            footers.insert(path.clone(), meta);
            let mut row = 0usize;
            match e.kind.as_str() {
                "scan" => {
                    for b in read_columns(&path, None, None, &[0, 1])? {
                        let (seq, frame) =
                            (col::<StringArray>(&b, "seq", &path)?, col::<Int32Array>(&b, "frame", &path)?);
                        for i in 0..b.num_rows() {
                            let (g, k) = locate(&groups, row);
                            scans.insert((seq.value(i).to_string(), frame.value(i)), (path.clone(), g, k));
                            row += 1;
                        }
                    }
                }
                "tile" => {
                    for b in read_columns(&path, None, None, &[0, 2, 3, 4])? {
                        let (db, kind) = (col::<StringArray>(&b, "db", &path)?, col::<StringArray>(&b, "kind", &path)?);
                        let (seq, frame) =
                            (col::<StringArray>(&b, "seq", &path)?, col::<Int32Array>(&b, "frame", &path)?);
                        for i in 0..b.num_rows() {
                            if kind.value(i) == Kind::Train.name() {
                                let (g, k) = locate(&groups, row);
                                tiles.insert(
                                    (db.value(i).into(), seq.value(i).into(), frame.value(i)),
                                    (path.clone(), g, k),
                                );
                            }
                            row += 1;
                        }
                    }
                }
                _ => {}
            }
        }
        Ok(ShardSet { dir: dir.into(), manifest, scans, tiles, footers })
    }

    /// The frames of `seq` that have a scan, sorted.
    pub fn frames(&self, seq: &str) -> Vec<i32> {
        let mut f: Vec<i32> = self.scans.keys().filter(|k| k.0 == seq).map(|k| k.1).collect();
        f.sort();
        f
    }

    /// The scan of (seq, frame).
    pub fn scan(&self, seq: &str, frame: i32) -> Result<ScanRecord> {
        use arrow_array::{Array, FixedSizeListArray, Float32Array, ListArray, UInt32Array as U32, UInt8Array};
        let (path, g, k) = self.scans.get(&(seq.to_string(), frame)).ok_or_else(|| Error::Invalid {
            path: self.dir.clone(),
            msg: format!("no scan of seq {seq} frame {frame}"),
        })?;
        let b = read_columns(path, self.footers.get(path), Some(*g), &[2, 3, 8, 9, 10, 11])?.remove(0);
        let (lat, lon) = (col::<Float64Array>(&b, "lat", path)?, col::<Float64Array>(&b, "lon", path)?);
        let lat_lon = (lat.is_valid(*k) && lon.is_valid(*k)).then(|| [lat.value(*k), lon.value(*k)]);
        let list = |name: &str| -> Result<ArrayRef> { Ok(col::<ListArray>(&b, name, path)?.value(*k)) };
        let cells = list("cell")?;
        let cells = cells.as_any().downcast_ref::<U32>().expect("uint32 cells").values().to_vec();
        let feats = list("features")?;
        let values = feats.as_any().downcast_ref::<Float32Array>().expect("float32 features").values();
        let features = values.chunks_exact(8).map(|c| c.try_into().expect("8 features")).collect();
        let labels = list("labels")?;
        let labels = labels.as_any().downcast_ref::<UInt8Array>().expect("uint8 labels").values().to_vec();
        let vis = col::<FixedSizeListArray>(&b, "vis_max_range", path)?.value(*k);
        let vis_max_range = vis.as_any().downcast_ref::<Float32Array>().expect("float32 ranges").values().to_vec();
        Ok(ScanRecord { seq: seq.into(), frame, cells, features, labels, vis_max_range, lat_lon })
    }

    /// The set named `name` of the manifest.
    pub fn set(&self, name: &str) -> Result<&Set> {
        self.manifest.sets.iter().find(|s| s.name == name).ok_or_else(|| Error::Invalid {
            path: self.dir.join("manifest.json"),
            msg: format!(
                "no set {name:?} (the shard set has {})",
                self.manifest.sets.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", ")
            ),
        })
    }

    /// The frames of a `pairs` set that have both a scan and a training tile, sorted.
    pub fn pair_frames(&self, set: &Set) -> Vec<i32> {
        self.frames(&set.seq)
            .into_iter()
            .filter(|&f| self.tiles.contains_key(&(set.tiles.clone(), set.seq.clone(), f)))
            .collect()
    }

    /// Check every shard's sha256 against the manifest.
    pub fn verify(&self) -> Result<()> {
        self.manifest.shards.iter().try_for_each(|e| crate::tiledb::verify_sha256(&self.dir.join(&e.name), &e.sha256))
    }

    /// The tile shards of database `db`, in order.
    pub fn tile_shards(&self, db: &str) -> Vec<PathBuf> {
        let prefix = format!("tiles-{db}-");
        self.manifest
            .shards
            .iter()
            .filter(|e| e.kind == "tile" && e.name.starts_with(&prefix))
            .map(|e| self.dir.join(&e.name))
            .collect()
    }

    /// Every tile of one tile shard (of database `db`), in file order.
    pub fn read_tile_shard(&self, path: &Path, db: &str) -> Result<Vec<TileRecord>> {
        use arrow_array::{Array, FixedSizeListArray, UInt16Array, UInt64Array};
        let mut out = Vec::new();
        for b in read_columns(path, self.footers.get(path), None, &[0, 1, 3, 4, 5, 6, 9, 10])? {
            let dbs = col::<StringArray>(&b, "db", path)?;
            let id = col::<UInt64Array>(&b, "tile_id", path)?;
            let (seq, frame) = (col::<StringArray>(&b, "seq", path)?, col::<Int32Array>(&b, "frame", path)?);
            let (lat, lon) = (col::<Float64Array>(&b, "lat", path)?, col::<Float64Array>(&b, "lon", path)?);
            let raster = col::<FixedSizeBinaryArray>(&b, "raster", path)?;
            let rings = col::<FixedSizeListArray>(&b, "vis_first_ring", path)?;
            for i in 0..b.num_rows() {
                if dbs.value(i) != db {
                    continue;
                }
                let r = rings.value(i);
                let r = r.as_any().downcast_ref::<UInt16Array>().expect("uint16 rings").values();
                let vis_first_ring = first_rings(r, path, i)?;
                out.push(TileRecord {
                    tile_id: id.value(i),
                    seq: seq.value(i).into(),
                    frame: frame.value(i),
                    lat: lat.value(i),
                    lon: lon.value(i),
                    raster: raster.value(i).to_vec(),
                    vis_first_ring,
                });
            }
        }
        Ok(out)
    }

    /// The training tile of (seq, frame) in database `db`: raster and first invisible rings.
    pub fn train_tile(&self, db: &str, seq: &str, frame: i32) -> Result<(Vec<u8>, [u16; POLAR_SECTORS])> {
        use arrow_array::{Array, FixedSizeListArray, UInt16Array};
        let (path, g, k) = self.tiles.get(&(db.to_string(), seq.to_string(), frame)).ok_or_else(|| Error::Invalid {
            path: self.dir.clone(),
            msg: format!("no training tile of seq {seq} frame {frame} in {db}"),
        })?;
        let b = read_columns(path, self.footers.get(path), Some(*g), &[9, 10])?.remove(0);
        let raster = col::<FixedSizeBinaryArray>(&b, "raster", path)?.value(*k).to_vec();
        let rings = col::<FixedSizeListArray>(&b, "vis_first_ring", path)?.value(*k);
        let rings = rings.as_any().downcast_ref::<UInt16Array>().expect("uint16 rings").values();
        Ok((raster, first_rings(rings, path, *k)?))
    }
}
