//! Building (or resuming) a shard set: the work in manifest order, each shard pre-processed in
//! parallel, written atomically and hashed while written, and the manifest rewritten after every
//! finished shard.

use super::manifest::{read_manifest, Config, Manifest, Set, SetKind, ShardEntry, ShardKind, SCHEMA_VERSION};
use super::schema::{scan_schema, table_schema, tile_schema};
use super::sources::{Labels, Layout, ScanSource};
use super::{FRAMES_PER_GROUP, TILES_PER_GROUP};
use crate::consts::{LIDAR_GRID, POLAR_RINGS, POLAR_SECTORS, TILE_BYTES, VIS_SECTORS};
use crate::error::{Error, Result};
use crate::geo::projection::Projection;
use crate::scan::lidar::{self, Options};
use crate::tiledb::{Kind, TileDb};
use crate::util::hash::{sha256_file, Hashing};
use crate::util::output::{temp_name, write_atomic};
use crate::util::parquet::{self, fixed_size_list};
use crate::util::progress::Progress;
use ::parquet::arrow::ArrowWriter;
use ::parquet::basic::Compression;
use ::parquet::file::properties::{EnabledStatistics, WriterProperties};
use arrow_array::builder::{Float32Builder, ListBuilder, UInt32Builder, UInt8Builder};
use arrow_array::types::{Float32Type, Int32Type, UInt16Type};
use arrow_array::{ArrayRef, Float64Array, Int32Array, RecordBatch, StringArray, UInt32Array};
use arrow_schema::{DataType, Field, Schema};
use rayon::prelude::*;
use sha2::{Digest, Sha256};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// What to build.
#[derive(Debug, Clone)]
pub struct Job {
    pub out: PathBuf,
    pub tile_dbs: Vec<PathBuf>,
    pub scans: Vec<ScanSource>,
    /// The files and folders the scans and their positions come from (an output over one is
    /// refused).
    pub inputs: Vec<PathBuf>,
    pub layout: Option<Layout>,
    pub labels: Labels,
    pub options: Options,
    pub frames_per_shard: usize,
    pub tiles_per_shard: usize,
    /// Stop at once, as a kill would, once this many shards are written and recorded: the
    /// fault-injection point of the resume tests (`OPAL_ABORT_AFTER_SHARDS` in `opal-build`).
    pub abort_after: Option<usize>,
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
    /// Training-pair and evaluation sets in the manifest.
    pub sets: usize,
}

/// Shards hold bulk numbers (features, rasters): no dictionaries and no statistics anywhere.
/// Float features barely compress (zstd saves ~18 %) and their decompression dominated the read
/// of a scan, so they are stored plain.
fn props() -> WriterProperties {
    let features = ::parquet::schema::types::ColumnPath::new(vec!["features".into(), "list".into(), "item".into()]);
    parquet::properties(parquet::zstd1(), None)
        .set_column_compression(features, Compression::UNCOMPRESSED)
        .set_dictionary_enabled(false)
        .set_statistics_enabled(EnabledStatistics::None)
        .build()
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
    let f = &src.frames[k].0;
    let data = src.preprocess(k, &src.read(k)?, options)?;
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
    let mut vis = Vec::with_capacity(frames.len() * VIS_SECTORS);
    for f in frames {
        for g in &f.data.grid {
            cell.values().append_value(lidar::polar_cell(g));
        }
        cell.append(true);
        feats.values().append_slice(f.data.features.as_flattened());
        feats.append(true);
        labels.values().append_slice(&f.data.labels);
        labels.append(true);
        vis.extend_from_slice(&f.data.vis_max_range);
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
        Arc::new(fixed_size_list::<Float32Type>(vis, VIS_SECTORS)),
    ];
    RecordBatch::try_new(Arc::new(scan_schema()), columns).expect("columns match the scan schema")
}

fn tile_batch(db: &str, tiles: &[crate::tiledb::Tile]) -> RecordBatch {
    let firsts: Vec<[u16; POLAR_SECTORS]> =
        tiles.par_iter().map(|t| crate::map::polar::first_invisible_ring(&t.raster)).collect();
    let mut raster = Vec::with_capacity(tiles.len() * TILE_BYTES);
    let mut rays = Vec::with_capacity(tiles.len() * crate::consts::BUILDING_RAYS);
    for t in tiles {
        raster.extend_from_slice(&t.raster);
        rays.extend_from_slice(&t.building_rays);
    }
    let mut columns: Vec<ArrayRef> = vec![Arc::new(StringArray::from_iter_values(tiles.iter().map(|_| db)))];
    columns.extend(crate::tiledb::format::tile_columns(tiles.iter().map(|t| &t.meta), raster, rays));
    columns.push(Arc::new(fixed_size_list::<UInt16Type>(firsts.concat(), POLAR_SECTORS)));
    RecordBatch::try_new(Arc::new(tile_schema()), columns).expect("columns match the tile schema")
}

fn table_batch() -> RecordBatch {
    let t = crate::map::polar::sample_table();
    let cols: Vec<ArrayRef> = vec![
        Arc::new(fixed_size_list::<Int32Type>(t.taps.concat(), 4)),
        Arc::new(fixed_size_list::<Float32Type>(t.weights.concat(), 4)),
    ];
    RecordBatch::try_new(Arc::new(table_schema()), cols).expect("table schema")
}

/// Write batches to `path` atomically (temporary name, then rename); returns the file's size
/// and sha256, hashed while writing.
fn write_parquet(
    path: &Path,
    schema: Schema,
    batches: impl Iterator<Item = Result<RecordBatch>>,
) -> Result<(u64, String)> {
    let tmp = temp_name(path);
    let r = (|| -> Result<(u64, String)> {
        let file = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let sink = Hashing::new(std::io::BufWriter::with_capacity(1 << 20, file));
        let pq = parquet::error(&tmp);
        let mut w = ArrowWriter::try_new(sink, Arc::new(schema), Some(props())).map_err(&pq)?;
        for b in batches {
            w.write(&b?).map_err(&pq)?;
            w.flush().map_err(&pq)?;
        }
        let mut sink = w.into_inner().map_err(&pq)?;
        sink.flush().map_err(|e| Error::io(&tmp, e))?;
        let (_, bytes, sha) = sink.finish();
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

/// One unit of work: a shard to produce.
enum Work<'a> {
    Scans { src: &'a ScanSource, range: std::ops::Range<usize>, proj: Option<Projection> },
    Tiles { db: Arc<TileDb>, name: String, range: std::ops::Range<usize> },
    Table,
}

/// A shard of the plan: its file name, the key of what it is made from, and its work.
struct Unit<'a> {
    name: String,
    inputs: String,
    work: Work<'a>,
}

/// The folder name of a tile database: its shards' and sets' name.
fn db_name(d: &Path) -> String {
    d.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "db".into())
}

/// Refuse a database given twice (it would double its tiles) and two folders of one name (they
/// would share shard and set names).
fn refuse_duplicate_databases(dbs: &[PathBuf]) -> Result<()> {
    for (i, d) in dbs.iter().enumerate() {
        let canon = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
        if let Some(j) = (0..i).find(|&j| db_name(&dbs[j]) == db_name(d)) {
            let msg = if canon(&dbs[j]) == canon(d) {
                format!("the tile database {} is given twice", d.display())
            } else {
                format!(
                    "two tile databases are named {:?} ({} and {}): shards and sets are named by the folder's name; \
                     rename one",
                    db_name(d),
                    dbs[j].display(),
                    d.display()
                )
            };
            return Err(Error::Usage(msg));
        }
    }
    Ok(())
}

/// The sets: pairs of the scans with the train database of their sequence, evaluation sets of
/// the scans against every road database.
fn sets_of(job: &Job, dbs: &[(String, Arc<TileDb>)]) -> Vec<Set> {
    let mut sets = Vec::new();
    for s in &job.scans {
        for (name, db) in dbs {
            let seq_of_db = db.metas().first().map(|m| m.seq.clone()).unwrap_or_default();
            match db.manifest.kind {
                Kind::Train if seq_of_db == s.seq => sets.push(Set {
                    name: format!("train-{}", s.seq),
                    kind: SetKind::Pairs,
                    seq: s.seq.clone(),
                    tiles: name.clone(),
                }),
                Kind::Db => sets.push(Set {
                    name: format!("eval-{}-{name}", s.seq),
                    kind: SetKind::Eval,
                    seq: s.seq.clone(),
                    tiles: name.clone(),
                }),
                _ => {}
            }
        }
    }
    sets
}

/// The shards to produce, in manifest order: the sampling table, the scans' shards of every
/// sequence, then the tiles' shards of every database.
fn plan<'a>(job: &'a Job, config: &Config, dbs: &[(String, Arc<TileDb>)]) -> Vec<Unit<'a>> {
    let mut units =
        vec![Unit { name: "polar_table.parquet".into(), inputs: inputs_key(config, "table", &[]), work: Work::Table }];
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
            units.push(Unit {
                name: format!("scans-{}-{k:05}.parquet", s.seq),
                inputs: inputs_key(config, &extra, &files),
                work: Work::Scans { src: s, range, proj },
            });
        }
    }
    for (name, db) in dbs {
        let per = job.tiles_per_shard.max(1);
        let sha: Vec<String> = db.manifest.files.iter().map(|f| f.sha256.clone()).collect();
        for (k, start) in (0..db.len()).step_by(per).enumerate() {
            let range = start..(start + per).min(db.len());
            let extra = format!("tiles {name} {sha:?} {range:?}");
            units.push(Unit {
                name: format!("tiles-{name}-{k:05}.parquet"),
                inputs: inputs_key(config, &extra, &[]),
                work: Work::Tiles { db: db.clone(), name: name.clone(), range },
            });
        }
    }
    units
}

/// Build (or resume) the shard set of `job`.
pub fn build(job: &Job) -> Result<Summary> {
    refuse_duplicate_databases(&job.tile_dbs)?;
    let inputs: Vec<&Path> = job.tile_dbs.iter().chain(&job.inputs).map(|p| p.as_path()).collect();
    let _claim = crate::util::job::claim(&crate::util::job::SHARD_SET, &job.out, &inputs)?;
    let open = |d: &PathBuf| -> Result<(String, Arc<TileDb>)> {
        // a damaged database, or one whose rebuild was killed between its renames (new parts
        // beside the old manifest), fails its checksums here
        let db = TileDb::open(d)?;
        db.verify()?;
        Ok((db_name(d), Arc::new(db)))
    };
    let dbs: Vec<(String, Arc<TileDb>)> = job.tile_dbs.iter().map(open).collect::<Result<_>>()?;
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
    let sets = sets_of(job, &dbs);
    let units = plan(job, &config, &dbs);
    // what an earlier run left that is still valid
    let old: Vec<ShardEntry> = read_manifest(&job.out).map(|m| m.shards).unwrap_or_default();
    let keep = |u: &Unit| -> Option<ShardEntry> {
        let e = old.iter().find(|e| e.name == u.name && e.inputs == u.inputs)?;
        (sha256_file(&job.out.join(&u.name)).ok()? == e.sha256).then(|| e.clone())
    };
    let done: Mutex<Vec<Option<ShardEntry>>> = Mutex::new(units.iter().map(keep).collect());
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
    let todo: Vec<usize> = (0..units.len()).filter(|&i| done.lock().unwrap()[i].is_none()).collect();
    todo.par_iter().with_max_len(1).try_for_each(|&i| -> Result<()> {
        let entry = write_unit(job, &units[i], &progress, &summary)?;
        let mut d = done.lock().unwrap();
        d[i] = Some(entry);
        let written = {
            let mut s = summary.lock().unwrap();
            s.shards_written += 1;
            s.shards_written
        };
        manifest_now(false, &d)?;
        crate::util::job::abort_point(job.abort_after, written, "shards")?;
        Ok(())
    })?;
    progress.finish();
    let d = done.into_inner().unwrap();
    // shards of an earlier run that this one does not produce
    for e in old.iter().filter(|e| !units.iter().any(|u| u.name == e.name)) {
        let _ = std::fs::remove_file(job.out.join(&e.name));
    }
    manifest_now(true, &d)?;
    let mut s = summary.into_inner().unwrap();
    s.bytes = d.iter().flatten().map(|e| e.bytes).sum();
    s.sets = sets.len();
    Ok(s)
}

/// Write the shard of `unit`, counting what it holds into `summary`: its manifest entry.
fn write_unit(job: &Job, unit: &Unit, progress: &Progress, summary: &Mutex<Summary>) -> Result<ShardEntry> {
    let path = job.out.join(&unit.name);
    let (kind, rows, (bytes, sha256)) = match &unit.work {
        Work::Table => {
            let written = write_parquet(&path, table_schema(), std::iter::once(Ok(table_batch())))?;
            (ShardKind::Table, POLAR_RINGS * POLAR_SECTORS, written)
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
            (ShardKind::Scan, frames.len(), written)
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
            (ShardKind::Tile, rows.len(), written)
        }
    };
    Ok(ShardEntry { name: unit.name.clone(), kind, rows, bytes, sha256, inputs: unit.inputs.clone() })
}
