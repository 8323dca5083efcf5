//! The tile database's format: its kinds, the tile identity, `manifest.json`, the Arrow schema
//! (the tile fields shared with the tile shards, and the GeoParquet `geometry`) and the class
//! groups recorded in every file.

use crate::consts::{BUILDING_RANGE_M, BUILDING_RAYS, TILE_BYTES};
use crate::error::Result;
use crate::map::classes::Channel;
use crate::map::mosaic::Region;
use arrow_array::types::Float32Type;
use arrow_array::{Array, FixedSizeBinaryArray, Float64Array, Int32Array, StringArray, UInt64Array};
use arrow_schema::{DataType, Field, Schema};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;

/// Version of the tile database layout (`schemas/tiles.json`); 2 added `building_rays`.
pub const SCHEMA_VERSION: u32 = 2;
/// Rows per row group.
pub const ROW_GROUP: usize = 256;
/// Rows per Parquet file; larger databases are split into parts.
pub const PART_ROWS: usize = 4096;

/// The two kinds of tile database.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// One tile per LiDAR frame, centred on the frame's position.
    Train,
    /// The test database: tiles every 1 m along road-class ways (or at the given positions).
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

/// One tile's position and identity (everything but the raster), as a tile database's row
/// holds it.
///
/// A tile has three row types, one per file that stores it, each with the fields its file holds:
/// this one (with the database's `kind`), [`crate::shards::TileRecord`] (a shard's row: with
/// the raster, the visibility and the building rays the network and the baselines read) and
/// `index::format::IndexTile` (a descriptor part's row: with the index's database number
/// instead of the kind). One shared type would carry fields a stage neither stores nor reads
/// back (a shard holds no kind, an index part no raster), so the identity fields (`tile_id`,
/// `seq`, `frame`, `lat`, `lon`, East/North) are the same in the three by name and meaning,
/// and each stage copies them from the one before.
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

/// A tile: its position, its `[3, 200, 200]` raster and the Building descriptor's map side at
/// its exact position, ray-cast from the footprints ([`crate::map::footprints::Footprints::rays`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Tile {
    pub meta: TileMeta,
    pub raster: Vec<u8>,
    pub building_rays: [f32; BUILDING_RAYS],
}

/// The `building_rays` of row `row` of `path`: 360 distances in `[0, 50]` m.
pub fn building_rays(values: &[f32], path: &Path, row: usize) -> Result<[f32; BUILDING_RAYS]> {
    let bad = |msg: String| crate::error::Error::Invalid { path: path.into(), msg: format!("row {row}: {msg}") };
    let rays: [f32; BUILDING_RAYS] = values
        .try_into()
        .map_err(|_| bad(format!("building_rays has {} values, not {BUILDING_RAYS}", values.len())))?;
    if let Some((j, v)) = rays.iter().enumerate().find(|(_, v)| !(0.0..=BUILDING_RANGE_M as f32).contains(*v)) {
        return Err(bad(format!("building_rays[{j}] = {v}, not a distance in [0, {BUILDING_RANGE_M}] m")));
    }
    Ok(rays)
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

/// The fields of a tile, `tile_id` to `building_rays`, shared by tile files and tile shards.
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
        Field::new(
            "building_rays",
            DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, false)), BUILDING_RAYS as i32),
            false,
        ),
    ]
}

/// The columns of [`tile_fields`] for tiles with these positions, rasters (`[3, 200, 200]`
/// each, concatenated) and building rays (360 each, concatenated).
pub fn tile_columns<'a>(
    metas: impl Iterator<Item = &'a TileMeta> + Clone,
    rasters: Vec<u8>,
    rays: Vec<f32>,
) -> Vec<Arc<dyn Array>> {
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
        Arc::new(crate::util::parquet::fixed_size_list::<Float32Type>(rays, BUILDING_RAYS)),
    ]
}

/// The Arrow schema of a tile file: the tile fields and the GeoParquet `geometry`.
pub fn schema() -> Schema {
    let mut fields = tile_fields();
    fields.push(Field::new("geometry", DataType::Binary, false));
    Schema::new(fields)
}

/// The class groups as JSON (`{"areas": [...], "ways": [...], "nodes": [...]}`).
pub fn groups_json() -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for ch in Channel::ALL {
        m.insert(ch.name().into(), ch.table().iter().map(|d| d.name).collect::<Vec<_>>().into());
    }
    m.into()
}

/// Read and check `DIR/manifest.json`.
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    crate::util::output::read_manifest(dir, |m: &Manifest| m.schema_version, SCHEMA_VERSION)
}

/// The region of a database as a [`Region`].
pub fn region_of(m: &Manifest) -> Result<Region> {
    let r = m.provenance.region;
    Region::new(r[0], r[1], r[2], r[3])
}
