//! Building (or resuming) an index: the descriptor of every tile of the databases, straight
//! from their `tiles.parquet` (the building visibility computed on the fly), part by part, each
//! part written atomically and recorded in `index.json` as it finishes; then the float32
//! re-ranking store and the compact codes.
//!
//! Memory stays bounded whatever the database: tiles are read one row group at a time (256
//! rasters, 30 MB), described `TILES_PER_BATCH` at a time, and a part's descriptors (at most
//! [`PART_TILES`] rows) are the largest buffer.

use super::compact::{Coder, Codes, FIT_SAMPLE, MAX_DIMS};
use super::format::{
    self, write_hashed, write_manifest, CompactInfo, Database, FileEntry, IndexTile, Manifest, ModelIdentity,
    BUILDING_STORE, FLOAT_STORE, INDEX_VERSION, PART_TILES,
};
use super::store::FloatStore;
use crate::error::{Error, Result};
use crate::map::polar::first_invisible_ring;
use crate::net::batch::PolarResampler;
use crate::net::model::Opal;
use crate::net::retrieval::tile_descriptors;
use crate::tiledb::TileDb;
use crate::util::hash::sha256_file;
use crate::util::progress::Progress;
use burn::prelude::*;
use rayon::prelude::*;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Axes of the compact codes by default (the reference's 2048-D descriptors to 256 bytes).
pub const COMPACT_DIMS: usize = 256;

/// What to index.
pub struct IndexJob<'a> {
    pub model: &'a Opal,
    /// Where the network came from (recorded).
    pub source: &'a Path,
    pub databases: Vec<PathBuf>,
    pub out: PathBuf,
    /// Axes of the compact codes (at most the descriptor's size).
    pub compact_dims: usize,
    /// Tiles per descriptor part ([`PART_TILES`] by default).
    pub part_tiles: usize,
    pub device: &'a Device,
    pub verbose: bool,
}

/// What building did.
#[derive(Debug, Clone)]
pub struct IndexSummary {
    pub tiles: usize,
    pub parts_written: usize,
    pub parts_kept: usize,
    pub descriptor_dim: usize,
    /// Bytes of every file of the index.
    pub bytes: u64,
}

/// The settings of the network that shape its descriptors, for `index.json`.
fn model_config(model: &Opal) -> serde_json::Value {
    serde_json::json!({
        "rings": model.rings,
        "sectors": model.sectors,
        "visibility": model.visibility,
        "max_points_per_voxel": model.max_points_per_voxel,
        "points_per_scan": model.points_per_scan,
    })
}

/// The tile databases of an index, verified against their manifests, with their entries; an
/// error for two of one name or none with a tile.
fn open_databases(dirs: &[PathBuf]) -> Result<Vec<(Database, TileDb)>> {
    let mut dbs = Vec::new();
    for dir in dirs {
        let db = TileDb::open(dir)?;
        db.verify()?;
        let name = format::file_name(dir);
        if dbs.iter().any(|(d, _): &(Database, TileDb)| d.name == name) {
            return Err(Error::Usage(format!("two databases named {name:?}: their tiles would be indistinguishable")));
        }
        let entry = Database {
            name,
            dir: dir.display().to_string(),
            tiles: db.len(),
            files_sha256: db.manifest.files.iter().map(|f| f.sha256.clone()).collect(),
            projection_origin: db.manifest.provenance.projection_origin,
        };
        dbs.push((entry, db));
    }
    if dbs.iter().all(|d| d.1.is_empty()) {
        let names: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
        return Err(Error::Usage(format!("the databases hold no tiles: {}", names.join(", "))));
    }
    Ok(dbs)
}

/// The parts an earlier run of the same network on the same databases left in `out` (none when
/// the databases differ); an error when `out` holds an index of another network.
fn reusable_parts(out: &Path, sha: &str, databases: &[Database]) -> Result<Vec<FileEntry>> {
    let Ok(m) = format::read_manifest(out) else { return Ok(Vec::new()) };
    if m.model.sha256 != sha {
        return Err(Error::Invalid {
            path: out.join(format::MANIFEST),
            msg: format!(
                "an index of another network ({}, sha256 {}) is here; remove it or choose another output",
                m.model.source, m.model.sha256
            ),
        });
    }
    Ok(if m.databases == databases { m.parts } else { Vec::new() })
}

/// Build (or resume) the index of `job`.
pub fn build_index(job: &IndexJob) -> Result<IndexSummary> {
    let sha = crate::net::exchange::fingerprint(job.model)?;
    let dbs = open_databases(&job.databases)?;
    let total: usize = dbs.iter().map(|d| d.1.len()).sum();
    let inputs: Vec<&Path> = job.databases.iter().map(|p| p.as_path()).chain([job.source]).collect();
    let _claim = crate::util::job::claim(&crate::util::job::DESCRIPTOR_INDEX, &job.out, &inputs)?;
    let valid = job.model.valid();
    let sampler = PolarResampler::new(valid.grid(), job.device);
    let dim = tile_descriptors(&valid, &sampler, &[(&dbs[0].1.raster(0)?[..], [0; 360])]).dim;
    let dims = job.compact_dims.min(dim);
    if dims == 0 || dims > MAX_DIMS {
        return Err(Error::Usage(format!("compact codes of {dims} axes: 1 to {MAX_DIMS} axes (and at most {dim})")));
    }
    let model = ModelIdentity {
        source: job.source.display().to_string(),
        sha256: sha.clone(),
        descriptor_dim: dim,
        config: model_config(job.model),
    };
    let databases: Vec<Database> = dbs.iter().map(|d| d.0.clone()).collect();
    let reusable = reusable_parts(&job.out, &sha, &databases)?;
    // the parts: PART_TILES rows of one database each
    let mut plan: Vec<(usize, std::ops::Range<usize>)> = Vec::new();
    for (k, (_, db)) in dbs.iter().enumerate() {
        let per = job.part_tiles.max(1);
        plan.extend((0..db.len()).step_by(per).map(|s| (k, s..(s + per).min(db.len()))));
    }
    let names: Vec<String> = databases.iter().map(|d| d.name.clone()).collect();
    let mut manifest = Manifest {
        schema_version: INDEX_VERSION,
        complete: false,
        model,
        databases,
        tiles: total,
        parts: Vec::new(),
        float_store: None,
        building_store: None,
        compact: None,
        tool: format!("opal-rs {}", env!("CARGO_PKG_VERSION")),
    };
    let progress = if job.verbose { Progress::new("tiles", total as u64) } else { Progress::hidden() };
    let (mut written, mut kept) = (0, 0);
    for (p, (k, rows)) in plan.iter().enumerate() {
        let path = job.out.join(format!("descriptors-{p:05}.parquet"));
        let old = reusable.iter().find(|e| e.name == format::file_name(&path) && e.rows == rows.len());
        if let Some(e) = old.filter(|e| sha256_file(&path).is_ok_and(|s| s == e.sha256)) {
            manifest.parts.push(e.clone());
            progress.inc(rows.len() as u64);
            kept += 1;
        } else {
            let (tiles, descriptors) = describe(&valid, &sampler, &dbs[*k].1, *k, rows.clone(), &progress)?;
            manifest.parts.push(format::write_part(&path, &tiles, &names, descriptors, dim, &sha)?);
            written += 1;
        }
        write_manifest(&job.out, &manifest)?;
    }
    progress.finish();
    // parts of an earlier, larger index
    for e in reusable.iter().filter(|e| !manifest.parts.iter().any(|p| p.name == e.name)) {
        let _ = std::fs::remove_file(job.out.join(&e.name));
    }
    let (store, compact) = finish(job, &manifest, dim)?;
    manifest.building_store = Some(building_store(&job.out, &dbs.iter().map(|d| &d.1).collect::<Vec<_>>())?);
    manifest.float_store = Some(store);
    manifest.compact = Some(compact);
    manifest.complete = true;
    write_manifest(&job.out, &manifest)?;
    let mut bytes: u64 = manifest.parts.iter().map(|p| p.bytes).sum();
    bytes += manifest.float_store.as_ref().map_or(0, |f| f.bytes);
    bytes += manifest.building_store.as_ref().map_or(0, |f| f.bytes);
    bytes += manifest.compact.as_ref().map_or(0, |c| c.codes.bytes + c.projection.bytes);
    Ok(IndexSummary { tiles: total, parts_written: written, parts_kept: kept, descriptor_dim: dim, bytes })
}

/// The tiles of `rows` of database `db` (number `k`) and their descriptors, a row group of
/// rasters at a time.
fn describe(
    model: &Opal,
    sampler: &PolarResampler,
    db: &TileDb,
    k: usize,
    rows: std::ops::Range<usize>,
    progress: &Progress,
) -> Result<(Vec<IndexTile>, Vec<f32>)> {
    let (mut tiles, mut values) = (Vec::with_capacity(rows.len()), Vec::new());
    let group = crate::tiledb::format::ROW_GROUP;
    for start in rows.clone().step_by(group) {
        let chunk = db.read_range(start..(start + group).min(rows.end))?;
        let rings: Vec<[u16; 360]> = chunk.par_iter().map(|t| first_invisible_ring(&t.raster)).collect();
        let inputs: Vec<(&[u8], [u16; 360])> = chunk.iter().zip(&rings).map(|(t, r)| (&t.raster[..], *r)).collect();
        values.extend(tile_descriptors(model, sampler, &inputs).values);
        tiles.extend(chunk.iter().map(|t| IndexTile {
            tile_id: t.meta.tile_id,
            db: k,
            seq: t.meta.seq.clone(),
            frame: t.meta.frame,
            lat: t.meta.lat,
            lon: t.meta.lon,
            east: t.meta.east,
            north: t.meta.north,
        }));
        progress.inc(chunk.len() as u64);
    }
    Ok((tiles, values))
}

/// The building ranges of every tile of `dbs`, in index order ([`BUILDING_STORE`]), their
/// column alone read.
fn building_store(dir: &Path, dbs: &[&TileDb]) -> Result<FileEntry> {
    let path = dir.join(BUILDING_STORE);
    let mut failed = None;
    let (bytes, sha256) = write_hashed(&path, |w| {
        for db in dbs {
            let written = db.for_each_building_rays(|rays| {
                rays.iter().try_for_each(|v| w.write_all(&v.to_le_bytes())).map_err(|e| Error::io(&path, e))
            });
            if let Err(e) = written {
                failed = Some(e);
                return Err(std::io::Error::other("reading a tile database"));
            }
        }
        Ok(())
    })
    .map_err(|e| failed.take().unwrap_or(e))?;
    Ok(FileEntry { name: BUILDING_STORE.into(), rows: dbs.iter().map(|d| d.len()).sum(), bytes, sha256 })
}

/// The float32 store (the parts' descriptors, concatenated) and the compact codes (fitted on
/// every n-th descriptor of the store).
fn finish(job: &IndexJob, m: &Manifest, dim: usize) -> Result<(FileEntry, CompactInfo)> {
    let store_path = job.out.join(FLOAT_STORE);
    let (bytes, sha256) = write_hashed(&store_path, |w| {
        for p in &m.parts {
            let d = format::read_descriptors(&job.out.join(&p.name), dim).map_err(std::io::Error::other)?;
            for v in &d {
                w.write_all(&v.to_le_bytes())?;
            }
        }
        Ok(())
    })?;
    let store_entry = FileEntry { name: FLOAT_STORE.into(), rows: m.tiles, bytes, sha256 };
    let store = FloatStore::open(&store_path, dim, m.tiles)?;
    let step = m.tiles.div_ceil(FIT_SAMPLE).max(1);
    let sample_rows: Vec<usize> = (0..m.tiles).step_by(step).collect();
    let sample = store.rows(&sample_rows)?;
    let coder = Coder::fit(&sample, dim, job.compact_dims.min(dim), 0, job.device);
    let mut codes = Codes { dims: coder.dims, codes: Vec::with_capacity(m.tiles * coder.dims) };
    for start in (0..m.tiles).step_by(PART_TILES) {
        let rows: Vec<usize> = (start..(start + PART_TILES).min(m.tiles)).collect();
        let d = store.rows(&rows)?;
        codes.codes.extend(coder.encode_tiles(&d, job.device));
    }
    let (codes, projection) = super::store::write_compact(&job.out, &coder, &codes)?;
    Ok((store_entry, CompactInfo { dims: coder.dims, fitted_on: sample_rows.len(), codes, projection }))
}
