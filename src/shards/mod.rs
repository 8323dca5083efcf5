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

pub mod manifest;
pub mod read;
pub mod schema;
pub mod sources;
pub mod write;

pub use manifest::{read_manifest, Config, Manifest, Set, SetKind, ShardEntry, ShardKind, SCHEMA_VERSION};
pub use read::{ScanRecord, ShardSet, TileLoc, TilePlace, TileRecord};
pub use sources::{find_scans, Labels, Layout, RawScan, ScanSource};
pub use write::{build, Job, Summary};

/// Frames per scan shard, and per row group (one frame, so a reader decodes only the scan it
/// needs).
pub const FRAMES_PER_SHARD: usize = 64;
pub const FRAMES_PER_GROUP: usize = 1;
/// Tiles per tile shard and per row group.
pub const TILES_PER_SHARD: usize = 1024;
pub const TILES_PER_GROUP: usize = 16;
