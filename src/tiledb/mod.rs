//! The tile database on disk: Parquet files of 200 x 200 x 3 class rasters with their positions,
//! GeoParquet 1.1 metadata for the tile centres, and a `manifest.json` (schema in
//! `schemas/tiles.json`).
//!
//! Layout: `tiles.parquet`, or `tiles-NNNNN.parquet` parts of at most [`format::PART_ROWS`] rows; row
//! groups of [`format::ROW_GROUP`] rows; zstd; no dictionary and no statistics on `raster`. Files are
//! staged under a temporary name and renamed into place, the manifest last; the same input gives
//! byte-identical files.

pub mod build;
pub mod format;
pub mod read;
pub mod write;

pub use format::{read_manifest, region_of, tile_id, FileEntry, Kind, Manifest, Provenance, Tile, TileMeta};
pub use read::TileDb;
pub use write::{write, WriteSummary};
