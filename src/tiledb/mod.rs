//! The tile database on disk: Parquet files of 200 x 200 x 3 class rasters with their positions,
//! GeoParquet 1.1 metadata for the tile centres, and a `manifest.json` (schema in
//! `schemas/tiles.json`).
//!
//! Layout: `tiles.parquet`, or `tiles-NNNNN.parquet` parts of at most [`PART_ROWS`] rows; row
//! groups of [`ROW_GROUP`] rows; zstd; no dictionary and no statistics on `raster`. Files are
//! staged under a temporary name and renamed into place, the manifest last; the same input gives
//! byte-identical files.

pub mod build;
pub mod positions;

use crate::consts::{PPM, TILE_BYTES, TILE_PX, TILE_SIZE_M};
use crate::error::{Error, Result};
use crate::map::classes::Channel;
use crate::map::mosaic::{Mosaic, Region};
use crate::util::output::write_atomic;
use crate::util::progress::Progress;
use arrow_array::{
    Array, BinaryArray, FixedSizeBinaryArray, Float64Array, Int32Array, RecordBatch, StringArray, UInt64Array,
};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::{ArrowWriter, ProjectionMask};
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use rayon::prelude::*;
use rustc_hash::FxHashMap;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Version of the tile database layout (`schemas/tiles.json`).
pub const SCHEMA_VERSION: u32 = 1;
/// Rows per row group.
pub const ROW_GROUP: usize = 256;
/// Rows per Parquet file; larger databases are split into parts.
pub const PART_ROWS: usize = 4096;
/// Column index of `raster` in the schema.
const RASTER_COL: usize = 8;

/// The two kinds of tile database.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// One tile per LiDAR frame, centred on the frame's position.
    Train,
    /// The test database: tiles every 1 m along roads.
    Db,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Train => "train",
            Kind::Db => "db",
        }
    }
}

/// One tile's position and identity (everything but the raster).
#[derive(Debug, Clone, PartialEq)]
pub struct TileMeta {
    pub tile_id: u64,
    pub kind: Kind,
    pub seq: String,
    /// Frame index, -1 for database tiles.
    pub frame: i32,
    pub lat: f64,
    pub lon: f64,
    /// Metres in the database projection (the crop centre before 0.5 m snapping).
    pub east: f64,
    pub north: f64,
}

/// A tile: its position and its `[3, 200, 200]` raster.
#[derive(Debug, Clone, PartialEq)]
pub struct Tile {
    pub meta: TileMeta,
    pub raster: Vec<u8>,
}

/// `tile_id`: FNV-1a 64 of (kind, seq, frame, ordinal), where the ordinal is the tile's index in
/// the database's input order. Stable for the same input, independent of how files are split.
pub fn tile_id(kind: Kind, seq: &str, frame: i32, ordinal: u64) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    eat(kind.name().as_bytes());
    eat(&[0]);
    eat(seq.as_bytes());
    eat(&[0]);
    eat(&frame.to_le_bytes());
    eat(&ordinal.to_le_bytes());
    h
}

/// What a database records about how it was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// Projection origin `[lat, lon]` (degrees, altitude 0).
    pub projection_origin: [f64; 2],
    /// Region `[xmin, ymin, xmax, ymax]` in metres.
    pub region: [f64; 4],
    pub osm_file: String,
    pub osm_sha256: String,
    pub tool: String,
    pub command_line: String,
}

/// One Parquet file of a database.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileEntry {
    pub name: String,
    pub rows: usize,
    pub bytes: u64,
    pub sha256: String,
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub schema_version: u32,
    pub kind: Kind,
    pub rows: usize,
    pub files: Vec<FileEntry>,
    pub ppm: f64,
    pub tile_size_m: f64,
    pub tile_px: usize,
    pub provenance: Provenance,
    /// Other files written beside the tiles (mosaic, preview).
    pub extras: Vec<String>,
}

/// The sha256 of a file, hex.
pub fn sha256_file(path: &Path) -> Result<String> {
    let mut f = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut h = Sha256::new();
    std::io::copy(&mut f, &mut h).map_err(|e| Error::io(path, e))?;
    Ok(format!("{:x}", h.finalize()))
}

/// Check a file's sha256 against the one its manifest records.
pub fn verify_sha256(path: &Path, want: &str) -> Result<()> {
    let got = sha256_file(path)?;
    if got != want {
        return Err(Error::Invalid {
            path: path.into(),
            msg: format!("checksum mismatch: sha256 {got}, the manifest says {want}"),
        });
    }
    Ok(())
}

/// The fields of a tile, `tile_id` to `raster`, shared by tile files and tile shards.
pub fn tile_fields() -> Vec<Field> {
    vec![
        Field::new("tile_id", DataType::UInt64, false),
        Field::new("kind", DataType::Utf8, false),
        Field::new("seq", DataType::Utf8, false),
        Field::new("frame", DataType::Int32, false),
        Field::new("lat", DataType::Float64, false),
        Field::new("lon", DataType::Float64, false),
        Field::new("east", DataType::Float64, false),
        Field::new("north", DataType::Float64, false),
        Field::new("raster", DataType::FixedSizeBinary(TILE_BYTES as i32), false),
    ]
}

/// The columns of [`tile_fields`] for tiles with these positions and rasters (`[3, 200, 200]`
/// each, concatenated).
pub fn tile_columns<'a>(metas: impl Iterator<Item = &'a TileMeta> + Clone, rasters: Vec<u8>) -> Vec<Arc<dyn Array>> {
    let f64s = |f: fn(&TileMeta) -> f64| Arc::new(Float64Array::from_iter_values(metas.clone().map(f)));
    vec![
        Arc::new(UInt64Array::from_iter_values(metas.clone().map(|t| t.tile_id))),
        Arc::new(StringArray::from_iter_values(metas.clone().map(|t| t.kind.name()))),
        Arc::new(StringArray::from_iter_values(metas.clone().map(|t| t.seq.as_str()))),
        Arc::new(Int32Array::from_iter_values(metas.clone().map(|t| t.frame))),
        f64s(|t| t.lat),
        f64s(|t| t.lon),
        f64s(|t| t.east),
        f64s(|t| t.north),
        Arc::new(FixedSizeBinaryArray::new(TILE_BYTES as i32, arrow_buffer::Buffer::from_vec(rasters), None)),
    ]
}

/// The Arrow schema of a tile file: the tile fields and the GeoParquet `geometry`.
pub fn schema() -> Schema {
    let mut fields = tile_fields();
    fields.push(Field::new("geometry", DataType::Binary, false));
    Schema::new(fields)
}

/// A WKB point (little endian), x = lon, y = lat.
fn wkb_point(lon: f64, lat: f64) -> [u8; 21] {
    let mut b = [0u8; 21];
    b[0] = 1;
    b[1..5].copy_from_slice(&1u32.to_le_bytes());
    b[5..13].copy_from_slice(&lon.to_le_bytes());
    b[13..21].copy_from_slice(&lat.to_le_bytes());
    b
}

/// The class groups as JSON (`{"areas": [...], "ways": [...], "nodes": [...]}`).
pub fn groups_json() -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for ch in Channel::ALL {
        m.insert(ch.name().into(), ch.table().iter().map(|d| d.name).collect::<Vec<_>>().into());
    }
    m.into()
}

/// Key-value metadata of every file: GeoParquet `geo` and the `opal:*` keys.
fn file_metadata(tiles: &[TileMeta], prov: &Provenance) -> Vec<KeyValue> {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for t in tiles {
        lo = [lo[0].min(t.lon), lo[1].min(t.lat)];
        hi = [hi[0].max(t.lon), hi[1].max(t.lat)];
    }
    // No "crs" member: GeoParquet's default is OGC:CRS84 (lon/lat on WGS84).
    let geo = serde_json::json!({
        "version": "1.1.0",
        "primary_column": "geometry",
        "columns": {"geometry": {"encoding": "WKB", "geometry_types": ["Point"], "bbox": [lo[0], lo[1], hi[0], hi[1]]}}
    });
    let kv = |k: &str, v: String| KeyValue::new(k.to_string(), v);
    vec![
        kv("geo", geo.to_string()),
        kv("opal:schema_version", SCHEMA_VERSION.to_string()),
        kv("opal:projection_origin", serde_json::to_string(&prov.projection_origin).unwrap()),
        kv("opal:region", serde_json::to_string(&prov.region).unwrap()),
        kv("opal:ppm", PPM.to_string()),
        kv("opal:tile_size_m", TILE_SIZE_M.to_string()),
        kv("opal:raster_shape", serde_json::json!([3, TILE_PX, TILE_PX]).to_string()),
        kv("opal:groups", groups_json().to_string()),
        kv("opal:osm_file", prov.osm_file.clone()),
        kv("opal:osm_sha256", prov.osm_sha256.clone()),
        kv("opal:tool", prov.tool.clone()),
        kv("opal:command_line", prov.command_line.clone()),
    ]
}

fn writer_properties(kv: Vec<KeyValue>) -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(1).expect("valid level")))
        .set_max_row_group_row_count(Some(ROW_GROUP))
        .set_column_dictionary_enabled(ColumnPath::from("raster"), false)
        .set_column_statistics_enabled(ColumnPath::from("raster"), EnabledStatistics::None)
        .set_column_dictionary_enabled(ColumnPath::from("geometry"), false)
        .set_key_value_metadata(Some(kv))
        .build()
}

/// Crop the tiles of one row group from the mosaic and make its record batch.
fn batch(tiles: &[TileMeta], mosaic: &Mosaic) -> RecordBatch {
    let mut raster = vec![0u8; tiles.len() * TILE_BYTES];
    raster.par_chunks_mut(TILE_BYTES).zip(tiles).for_each(|(buf, t)| {
        mosaic.crop_into([t.east, t.north], buf);
    });
    let mut columns = tile_columns(tiles.iter(), raster);
    columns.push(Arc::new(BinaryArray::from_iter_values(tiles.iter().map(|t| wkb_point(t.lon, t.lat)))));
    RecordBatch::try_new(Arc::new(schema()), columns).expect("columns match the schema")
}

/// What writing a database did.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteSummary {
    pub manifest: Manifest,
    pub bytes: u64,
}

/// The file names of a database of `rows` tiles.
fn part_names(rows: usize) -> Vec<String> {
    if rows <= PART_ROWS {
        vec!["tiles.parquet".into()]
    } else {
        (0..rows.div_ceil(PART_ROWS)).map(|i| format!("tiles-{i:05}.parquet")).collect()
    }
}

/// Write a tile database into `dir` (created if missing): the tiles cropped from `mosaic` at
/// their east/north, the `extras` (name, contents) beside them, and the manifest. Everything is
/// staged under temporary names and renamed into place at the end, the manifest last.
pub fn write(
    dir: &Path,
    kind: Kind,
    tiles: &[TileMeta],
    mosaic: &Mosaic,
    prov: &Provenance,
    extras: &[(String, Vec<u8>)],
    progress: &Progress,
) -> Result<WriteSummary> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut ids = FxHashMap::default();
    for t in tiles {
        if let Some(other) = ids.insert(t.tile_id, t) {
            return Err(Error::Usage(format!("tile_id {} is not unique: {:?} and {:?}", t.tile_id, other, t)));
        }
    }
    let names = part_names(tiles.len());
    let kv = file_metadata(tiles, prov);
    let staged: Vec<(PathBuf, PathBuf, usize)> = names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let rows = tiles.len().saturating_sub(i * PART_ROWS).min(PART_ROWS);
            (dir.join(format!(".{name}.tmp-{}", std::process::id())), dir.join(name), rows)
        })
        .collect();
    let result = staged.par_iter().enumerate().try_for_each(|(i, (tmp, _, _))| -> Result<()> {
        let part = &tiles[i * PART_ROWS..(i * PART_ROWS + PART_ROWS).min(tiles.len())];
        let file = File::create(tmp).map_err(|e| Error::io(tmp, e))?;
        let pq = |e: parquet::errors::ParquetError| Error::io(tmp, std::io::Error::other(e));
        let mut w = ArrowWriter::try_new(file, Arc::new(schema()), Some(writer_properties(kv.clone()))).map_err(pq)?;
        for chunk in part.chunks(ROW_GROUP) {
            w.write(&batch(chunk, mosaic)).map_err(pq)?;
            progress.inc(chunk.len() as u64);
        }
        w.close().map_err(pq)?;
        Ok(())
    });
    let extra_tmp: Vec<(PathBuf, PathBuf)> = extras
        .iter()
        .map(|(name, _)| (dir.join(format!(".{name}.tmp-{}", std::process::id())), dir.join(name)))
        .collect();
    let result = result.and_then(|()| {
        extras
            .iter()
            .zip(&extra_tmp)
            .try_for_each(|((_, bytes), (tmp, _))| std::fs::write(tmp, bytes).map_err(|e| Error::io(tmp, e)))
    });
    if let Err(e) = result {
        for tmp in staged.iter().map(|s| &s.0).chain(extra_tmp.iter().map(|e| &e.0)) {
            let _ = std::fs::remove_file(tmp);
        }
        return Err(e);
    }
    for (tmp, path) in &extra_tmp {
        std::fs::rename(tmp, path).map_err(|e| Error::io(path, e))?;
    }
    // Files of an earlier database in the same folder that this one does not reuse.
    if let Ok(old) = read_manifest(dir) {
        for f in old.files.iter().filter(|f| !names.contains(&f.name)) {
            let _ = std::fs::remove_file(dir.join(&f.name));
        }
    }
    let mut files = Vec::new();
    let mut bytes = 0;
    for (tmp, path, rows) in &staged {
        let size = std::fs::metadata(tmp).map_err(|e| Error::io(tmp, e))?.len();
        let sha256 = sha256_file(tmp)?;
        std::fs::rename(tmp, path).map_err(|e| Error::io(path, e))?;
        bytes += size;
        files.push(FileEntry {
            name: path.file_name().unwrap().to_string_lossy().into(),
            rows: *rows,
            bytes: size,
            sha256,
        });
    }
    let manifest = Manifest {
        schema_version: SCHEMA_VERSION,
        kind,
        rows: tiles.len(),
        files,
        ppm: PPM,
        tile_size_m: TILE_SIZE_M,
        tile_px: TILE_PX,
        provenance: prov.clone(),
        extras: extras.iter().map(|e| e.0.clone()).collect(),
    };
    let json = serde_json::to_string_pretty(&manifest).expect("serialisable");
    write_atomic(&dir.join("manifest.json"), |w| w.write_all(json.as_bytes()))?;
    Ok(WriteSummary { manifest, bytes })
}

/// Read and check `DIR/manifest.json`.
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    crate::util::output::read_manifest(dir, |m: &Manifest| m.schema_version, SCHEMA_VERSION)
}

/// One file of an open database: where its rows and row groups start.
struct Part {
    path: PathBuf,
    first_row: usize,
    /// First row (within the file) of each row group.
    group_starts: Vec<usize>,
}

/// A tile database opened for reading: positions in memory, rasters read by row group on demand.
pub struct TileDb {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub metadata: FxHashMap<String, String>,
    metas: Vec<TileMeta>,
    by_id: FxHashMap<u64, usize>,
    parts: Vec<Part>,
    /// The last row group read: (part, group, rasters).
    cache: Mutex<Option<(usize, usize, Arc<FixedSizeBinaryArray>)>>,
}

fn pq_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> Error + '_ {
    move |e| Error::Invalid { path: path.into(), msg: e.to_string() }
}

fn column<'a, T: 'static>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a T> {
    batch.column_by_name(name).and_then(|c| c.as_any().downcast_ref::<T>()).ok_or_else(|| Error::Invalid {
        path: path.into(),
        msg: format!("column {name:?} is missing or of the wrong type"),
    })
}

impl TileDb {
    /// Open the database in `dir`: the manifest must have this tool's schema version and every
    /// file it lists must exist with the listed row count.
    pub fn open(dir: &Path) -> Result<TileDb> {
        let manifest = read_manifest(dir)?;
        let (mut metas, mut parts, mut metadata) = (Vec::new(), Vec::new(), FxHashMap::default());
        for f in &manifest.files {
            let path = dir.join(&f.name);
            let file = File::open(&path).map_err(|e| Error::io(&path, e))?;
            let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq_err(&path))?;
            let md = builder.metadata().clone();
            if let Some(kv) = md.file_metadata().key_value_metadata() {
                metadata.extend(kv.iter().map(|k| (k.key.clone(), k.value.clone().unwrap_or_default())));
            }
            let mut group_starts = Vec::new();
            let mut n = 0usize;
            for rg in md.row_groups() {
                group_starts.push(n);
                n += rg.num_rows() as usize;
            }
            if n != f.rows {
                return Err(Error::Invalid { path, msg: format!("{n} rows, the manifest says {}", f.rows) });
            }
            let leaves: Vec<usize> = (0..10).filter(|&i| i != RASTER_COL && i != RASTER_COL + 1).collect();
            let mask = ProjectionMask::roots(builder.parquet_schema(), leaves);
            let reader = builder.with_projection(mask).with_batch_size(8192).build().map_err(pq_err(&path))?;
            for b in reader {
                let b = b.map_err(|e| Error::Invalid { path: path.clone(), msg: e.to_string() })?;
                let ids = column::<UInt64Array>(&b, "tile_id", &path)?;
                let kinds = column::<StringArray>(&b, "kind", &path)?;
                let seqs = column::<StringArray>(&b, "seq", &path)?;
                let frames = column::<Int32Array>(&b, "frame", &path)?;
                let f64s = ["lat", "lon", "east", "north"].map(|c| column::<Float64Array>(&b, c, &path));
                let [lat, lon, east, north] = f64s;
                let (lat, lon, east, north) = (lat?, lon?, east?, north?);
                for i in 0..b.num_rows() {
                    let kind = match kinds.value(i) {
                        "train" => Kind::Train,
                        "db" => Kind::Db,
                        k => return Err(Error::Invalid { path, msg: format!("unknown kind {k:?}") }),
                    };
                    metas.push(TileMeta {
                        tile_id: ids.value(i),
                        kind,
                        seq: seqs.value(i).to_string(),
                        frame: frames.value(i),
                        lat: lat.value(i),
                        lon: lon.value(i),
                        east: east.value(i),
                        north: north.value(i),
                    });
                }
            }
            parts.push(Part { path, first_row: metas.len() - n, group_starts });
        }
        let by_id = metas.iter().enumerate().map(|(i, m)| (m.tile_id, i)).collect();
        Ok(TileDb { dir: dir.into(), manifest, metadata, metas, by_id, parts, cache: Mutex::new(None) })
    }

    pub fn len(&self) -> usize {
        self.metas.len()
    }

    pub fn is_empty(&self) -> bool {
        self.metas.is_empty()
    }

    /// Position and identity of every tile, in row order.
    pub fn metas(&self) -> &[TileMeta] {
        &self.metas
    }

    /// The row of a tile id.
    pub fn row_of(&self, tile_id: u64) -> Option<usize> {
        self.by_id.get(&tile_id).copied()
    }

    /// Check every file's sha256 against the manifest.
    pub fn verify(&self) -> Result<()> {
        self.manifest.files.iter().try_for_each(|f| verify_sha256(&self.dir.join(&f.name), &f.sha256))
    }

    fn group(&self, part: usize, group: usize) -> Result<Arc<FixedSizeBinaryArray>> {
        let mut cache = self.cache.lock().expect("cache lock");
        if let Some((p, g, a)) = cache.as_ref() {
            if (*p, *g) == (part, group) {
                return Ok(a.clone());
            }
        }
        let rasters = self.read_group(part, group)?;
        *cache = Some((part, group, rasters.clone()));
        Ok(rasters)
    }

    /// The rasters of one row group, read from disk.
    fn read_group(&self, part: usize, group: usize) -> Result<Arc<FixedSizeBinaryArray>> {
        let path = &self.parts[part].path;
        let file = File::open(path).map_err(|e| Error::io(path, e))?;
        let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq_err(path))?;
        let mask = ProjectionMask::roots(builder.parquet_schema(), [RASTER_COL]);
        let mut reader = builder
            .with_row_groups(vec![group])
            .with_projection(mask)
            .with_batch_size(ROW_GROUP.max(1 << 16))
            .build()
            .map_err(pq_err(path))?;
        let batch = reader
            .next()
            .ok_or_else(|| Error::Invalid { path: path.clone(), msg: format!("row group {group} is empty") })?
            .map_err(|e| Error::Invalid { path: path.clone(), msg: e.to_string() })?;
        Ok(Arc::new(column::<FixedSizeBinaryArray>(&batch, "raster", path)?.clone()))
    }

    /// Part and row group of a row, and the row's index within the group.
    fn locate(&self, row: usize) -> (usize, usize, usize) {
        let part = self.parts.partition_point(|p| p.first_row <= row) - 1;
        let local = row - self.parts[part].first_row;
        let starts = &self.parts[part].group_starts;
        let group = starts.partition_point(|&s| s <= local) - 1;
        (part, group, local - starts[group])
    }

    /// The tiles of `rows`, reading each row group they touch once (without the shared cache,
    /// so parallel readers of different ranges do not evict each other).
    pub fn read_range(&self, rows: std::ops::Range<usize>) -> Result<Vec<Tile>> {
        let mut out = Vec::with_capacity(rows.len());
        let mut current: Option<((usize, usize), Arc<FixedSizeBinaryArray>)> = None;
        for row in rows {
            let (part, group, i) = self.locate(row);
            if current.as_ref().is_none_or(|c| c.0 != (part, group)) {
                current = Some(((part, group), self.read_group(part, group)?));
            }
            let rasters = &current.as_ref().expect("read").1;
            out.push(Tile { meta: self.metas[row].clone(), raster: rasters.value(i).to_vec() });
        }
        Ok(out)
    }

    /// The raster of row `row`, `[3, 200, 200]`.
    pub fn raster(&self, row: usize) -> Result<Vec<u8>> {
        let (part, group, i) = self.locate(row);
        Ok(self.group(part, group)?.value(i).to_vec())
    }

    /// Tile of row `row`.
    pub fn get(&self, row: usize) -> Result<Tile> {
        let meta = self.metas.get(row).cloned().ok_or_else(|| Error::Invalid {
            path: self.dir.clone(),
            msg: format!("row {row} out of range ({} tiles)", self.len()),
        })?;
        Ok(Tile { meta, raster: self.raster(row)? })
    }

    /// Tile with id `tile_id`, if any.
    pub fn get_by_id(&self, tile_id: u64) -> Result<Option<Tile>> {
        self.row_of(tile_id).map(|r| self.get(r)).transpose()
    }

    /// All tiles in row order (each row group is read once).
    pub fn iter(&self) -> impl Iterator<Item = Result<Tile>> + '_ {
        (0..self.len()).map(|r| self.get(r))
    }
}

/// The region of a database as a [`Region`].
pub fn region_of(m: &Manifest) -> Result<Region> {
    let r = m.provenance.region;
    Region::new(r[0], r[1], r[2], r[3])
}
