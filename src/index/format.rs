//! The files of a descriptor index (`schemas/index.json`): `index.json`, the descriptor parts
//! (`descriptors-NNNNN.parquet`, GeoParquet points), the float32 re-ranking store
//! (`descriptors.f32`), the tiles' building ranges (`buildings.f32`) and the compact codes (`compact.parquet`, `projection.parquet`).

use crate::error::{Error, Result};
use crate::util::output::write_atomic;
use crate::util::parquet::{self, fixed_size_list};
use ::parquet::arrow::ArrowWriter;
use ::parquet::basic::Compression;
use ::parquet::file::metadata::KeyValue;
use arrow_array::types::Float32Type;
use arrow_array::{ArrayRef, BinaryArray, Float64Array, Int32Array, RecordBatch, StringArray, UInt64Array};
use arrow_schema::{DataType, Field, Schema};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;
use std::sync::Arc;

/// Version of the index layout.
pub const INDEX_VERSION: u32 = 1;
/// Tiles per descriptor part: the unit an interrupted build resumes from (32 MiB of 2048-D
/// float32 descriptors).
pub const PART_TILES: usize = 4096;
/// Rows per row group of a part.
const ROW_GROUP: usize = 1024;
/// The re-ranking store: row-major little-endian float32 descriptors, one row per tile in index
/// order. Parquet has no cheap read of one scattered row; this file is read a row at a time.
pub const FLOAT_STORE: &str = "descriptors.f32";
/// The Building descriptors' map side (`locate --rerank`): 360 building ranges per tile,
/// row-major little-endian float32 in index order, read a row at a time.
pub const BUILDING_STORE: &str = "buildings.f32";
/// The compact codes: one row per tile in index order.
pub const COMPACT_FILE: &str = "compact.parquet";
/// The projection of the compact codes: one row per axis.
pub const PROJECTION_FILE: &str = "projection.parquet";
pub const MANIFEST: &str = "index.json";

/// The network an index was made with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelIdentity {
    /// Where it was read from.
    pub source: String,
    /// [`crate::net::exchange::fingerprint`].
    pub sha256: String,
    pub descriptor_dim: usize,
    /// The settings that shape its descriptors.
    pub config: serde_json::Value,
}

/// A tile database an index describes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Database {
    /// Its folder's name, the `db` column of the descriptors.
    pub name: String,
    pub dir: String,
    pub tiles: usize,
    /// sha256 of each of its files (from its manifest, checked against the files).
    pub files_sha256: Vec<String>,
    /// Its projection origin `[lat, lon]`: the frame of `east` / `north`.
    pub projection_origin: [f64; 2],
}

/// One written file of an index: the tile databases' entry (name, rows, bytes, sha256).
pub use crate::tiledb::format::FileEntry;

/// The compact form: a projection to `dims` axes and an int8 code per tile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompactInfo {
    pub dims: usize,
    /// Descriptors the projection was fitted on (every n-th tile).
    pub fitted_on: usize,
    /// [`COMPACT_FILE`]: a code per tile.
    pub codes: FileEntry,
    /// [`PROJECTION_FILE`]: the mean, the axes and their steps.
    pub projection: FileEntry,
}

/// `index.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub schema_version: u32,
    /// False while being built (the parts listed are finished ones).
    pub complete: bool,
    pub model: ModelIdentity,
    pub databases: Vec<Database>,
    pub tiles: usize,
    /// Descriptor parts, in index order.
    pub parts: Vec<FileEntry>,
    pub float_store: Option<FileEntry>,
    /// [`BUILDING_STORE`] (absent from indexes made before it).
    #[serde(default)]
    pub building_store: Option<FileEntry>,
    pub compact: Option<CompactInfo>,
    pub tool: String,
}

/// Read and check `DIR/index.json`.
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    crate::util::output::read_versioned_json(&dir.join(MANIFEST), |m: &Manifest| m.schema_version, INDEX_VERSION)
}

/// Every file `index.json` lists: the descriptor parts, the compact codes and their projection,
/// the building store, then the float32 store.
pub fn listed_files(m: &Manifest) -> Vec<&FileEntry> {
    let compact = m.compact.iter().flat_map(|c| [&c.codes, &c.projection]);
    m.parts.iter().chain(compact).chain(&m.building_store).chain(&m.float_store).collect()
}

/// Check the files of the index in `dir` against `m`: each one's size, and its sha256 unless it
/// is the float32 store and `store_sha256` is false (a store of 1 M tiles is 8 GB, read a row
/// at a time by a search). Returns the files and bytes checked.
pub fn verify_files(dir: &Path, m: &Manifest, store_sha256: bool) -> Result<(usize, u64)> {
    let (mut files, mut bytes) = (0, 0);
    for f in listed_files(m) {
        let path = dir.join(&f.name);
        let len = std::fs::metadata(&path).map_err(|e| Error::io(&path, e))?.len();
        if len != f.bytes {
            return Err(Error::Invalid { path, msg: format!("{len} bytes, {MANIFEST} says {}", f.bytes) });
        }
        if store_sha256 || f.name != FLOAT_STORE {
            crate::util::hash::verify_sha256(&path, &f.sha256)?;
        }
        (files, bytes) = (files + 1, bytes + len);
    }
    Ok((files, bytes))
}

/// Write `DIR/index.json` atomically.
pub fn write_manifest(dir: &Path, m: &Manifest) -> Result<()> {
    let json = serde_json::to_string_pretty(m).expect("serialisable") + "\n";
    write_atomic(&dir.join(MANIFEST), |w| w.write_all(json.as_bytes()))
}

/// One tile of an index: where it is and which database it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct IndexTile {
    pub tile_id: u64,
    /// Index into [`Manifest::databases`].
    pub db: usize,
    pub seq: String,
    pub frame: i32,
    pub lat: f64,
    pub lon: f64,
    pub east: f64,
    pub north: f64,
}

/// The columns of a part but the descriptor, read back by [`read_positions`].
const POSITION_COLUMNS: [&str; 8] = ["tile_id", "db", "seq", "frame", "lat", "lon", "east", "north"];

/// The Arrow schema of a descriptor part of `dim`-D descriptors.
pub fn part_schema(dim: usize) -> Schema {
    let item = Arc::new(Field::new("item", DataType::Float32, false));
    Schema::new(vec![
        Field::new("tile_id", DataType::UInt64, false),
        Field::new("db", DataType::Utf8, false),
        Field::new("seq", DataType::Utf8, false),
        Field::new("frame", DataType::Int32, false),
        Field::new("lat", DataType::Float64, false),
        Field::new("lon", DataType::Float64, false),
        Field::new("east", DataType::Float64, false),
        Field::new("north", DataType::Float64, false),
        Field::new("descriptor", DataType::FixedSizeList(item, dim as i32), false),
        Field::new("geometry", DataType::Binary, false),
    ])
}

/// Write one descriptor part: `tiles` with their descriptors (row-major), the databases' names
/// in `db_names`; returns its entry (size and sha256 of the bytes written).
pub fn write_part(
    path: &Path,
    tiles: &[IndexTile],
    db_names: &[String],
    descriptors: Vec<f32>,
    dim: usize,
    model_sha256: &str,
) -> Result<FileEntry> {
    let f64s = |f: fn(&IndexTile) -> f64| Arc::new(Float64Array::from_iter_values(tiles.iter().map(f))) as ArrayRef;
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from_iter_values(tiles.iter().map(|t| t.tile_id))),
        Arc::new(StringArray::from_iter_values(tiles.iter().map(|t| db_names[t.db].as_str()))),
        Arc::new(StringArray::from_iter_values(tiles.iter().map(|t| t.seq.as_str()))),
        Arc::new(Int32Array::from_iter_values(tiles.iter().map(|t| t.frame))),
        f64s(|t| t.lat),
        f64s(|t| t.lon),
        f64s(|t| t.east),
        f64s(|t| t.north),
        Arc::new(fixed_size_list::<Float32Type>(descriptors, dim)),
        Arc::new(BinaryArray::from_iter_values(tiles.iter().map(|t| parquet::wkb_point(t.lon, t.lat)))),
    ];
    let schema = Arc::new(part_schema(dim));
    let batch = RecordBatch::try_new(schema.clone(), columns).map_err(parquet::arrow_error(path))?;
    let metadata = vec![
        parquet::geo_points_metadata(tiles.iter().map(|t| [t.lon, t.lat])),
        KeyValue::new("opal:index_version".into(), INDEX_VERSION.to_string()),
        KeyValue::new("opal:model_sha256".into(), model_sha256.to_string()),
        KeyValue::new("opal:descriptor_dim".into(), dim.to_string()),
    ];
    let props = parquet::properties(Compression::UNCOMPRESSED, Some(metadata))
        .set_max_row_group_row_count(Some(ROW_GROUP))
        .set_dictionary_enabled(false)
        .build();
    write_hashed(path, |w| {
        let mut writer = ArrowWriter::try_new(w, schema, Some(props)).map_err(std::io::Error::other)?;
        writer.write(&batch).map_err(std::io::Error::other)?;
        writer.close().map_err(std::io::Error::other)?;
        Ok(())
    })
    .map(|(bytes, sha256)| FileEntry { name: file_name(path), rows: tiles.len(), bytes, sha256 })
}

/// Write `path` atomically through `write`, hashing it; returns its size and sha256.
pub fn write_hashed(
    path: &Path,
    write: impl FnOnce(&mut crate::util::hash::Hashing<&mut std::io::BufWriter<std::fs::File>>) -> std::io::Result<()>,
) -> Result<(u64, String)> {
    let mut out = (0, String::new());
    write_atomic(path, |w| {
        let mut h = crate::util::hash::Hashing::new(w);
        write(&mut h)?;
        let (_, bytes, sha) = h.finish();
        out = (bytes, sha);
        Ok(())
    })?;
    Ok(out)
}

pub(crate) fn file_name(path: &Path) -> String {
    path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

/// The tiles of a part (all but the descriptors), the databases named as in `db_names`.
pub fn read_positions(path: &Path, db_names: &[String]) -> Result<Vec<IndexTile>> {
    let b = parquet::open(path)?;
    let mask = ::parquet::arrow::ProjectionMask::columns(b.parquet_schema(), POSITION_COLUMNS);
    let reader = b.with_projection(mask).with_batch_size(8192).build().map_err(parquet::error(path))?;
    let mut out = Vec::new();
    for batch in reader {
        let b = batch.map_err(parquet::arrow_error(path))?;
        let ids = parquet::column::<UInt64Array>(&b, "tile_id", path)?;
        let (dbs, seqs) =
            (parquet::column::<StringArray>(&b, "db", path)?, parquet::column::<StringArray>(&b, "seq", path)?);
        let frames = parquet::column::<Int32Array>(&b, "frame", path)?;
        let f = |c| parquet::column::<Float64Array>(&b, c, path);
        let (lat, lon, east, north) = (f("lat")?, f("lon")?, f("east")?, f("north")?);
        for i in 0..b.num_rows() {
            let db = db_names.iter().position(|n| n == dbs.value(i)).ok_or_else(|| Error::Invalid {
                path: path.into(),
                msg: format!("row {}: database {:?} is not in index.json", out.len(), dbs.value(i)),
            })?;
            out.push(IndexTile {
                tile_id: ids.value(i),
                db,
                seq: seqs.value(i).into(),
                frame: frames.value(i),
                lat: lat.value(i),
                lon: lon.value(i),
                east: east.value(i),
                north: north.value(i),
            });
        }
    }
    Ok(out)
}

/// The descriptors of a part, row-major, checked to be `dim`-D.
pub fn read_descriptors(path: &Path, dim: usize) -> Result<Vec<f32>> {
    use arrow_array::{Array, FixedSizeListArray, Float32Array};
    let b = parquet::open(path)?;
    let mask = ::parquet::arrow::ProjectionMask::columns(b.parquet_schema(), ["descriptor"]);
    let reader = b.with_projection(mask).with_batch_size(ROW_GROUP).build().map_err(parquet::error(path))?;
    let mut out = Vec::new();
    for batch in reader {
        let b = batch.map_err(parquet::arrow_error(path))?;
        let list = parquet::column::<FixedSizeListArray>(&b, "descriptor", path)?;
        if list.value_length() as usize != dim {
            return Err(Error::Invalid {
                path: path.into(),
                msg: format!("descriptors of {} values, index.json says {dim}", list.value_length()),
            });
        }
        let values = parquet::items::<Float32Array>(list.values().as_ref(), "descriptor", path)?;
        out.extend_from_slice(&values.values()[list.offset() * dim..(list.offset() + list.len()) * dim]);
    }
    Ok(out)
}
