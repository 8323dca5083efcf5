//! Constants of the reference system (OPAL / OrienterNet), in one place.
//!
//! Every number here is fixed by the reference pipeline (`../shared/docs/opal-reference.md`);
//! changing one changes the data the model sees.

/// Raster resolution: pixels per metre (0.5 m per pixel, spec §4.2).
pub const PPM: f64 = 2.0;

/// Edge of one map tile, in metres (`tile_size = tile_margin = 100`, spec §4.2).
pub const TILE_SIZE_M: f64 = 100.0;

/// Edge of one map tile, in pixels (`TILE_SIZE_M * PPM`).
pub const TILE_PX: usize = 200;

/// Number of raster channels: 0 = areas, 1 = ways, 2 = nodes (spec §3.3).
pub const CHANNELS: usize = 3;

/// Bytes of one tile raster, `[CHANNELS, TILE_PX, TILE_PX]` u8.
pub const TILE_BYTES: usize = CHANNELS * TILE_PX * TILE_PX;

/// Half-width of the valid domain of a projection, in metres (`max_extent = 25e3`, spec §1.1).
/// A point farther than this (east or north) from the projection origin is an error.
pub const MAX_EXTENT_M: f64 = 25_000.0;

/// Margin added around the positions when a region is derived from them (spec §4.3).
pub const REGION_MARGIN_M: f64 = 100.0;

/// WGS84 semi-major axis, metres (`geo_opensfm.py`).
pub const WGS84_A: f64 = 6_378_137.0;

/// WGS84 semi-minor axis, metres, as the reference writes it (`geo_opensfm.py`).
pub const WGS84_B: f64 = 6_356_752.314_245;
