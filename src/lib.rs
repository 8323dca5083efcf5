//! opal-rs: OpenStreetMap extracts and KITTI LiDAR drives to a ready-to-train database for
//! LiDAR-to-OpenStreetMap place recognition (OPAL, CoRL 2025), and the OPAL network trained and
//! evaluated on it.
//!
//! The modules follow the data flow. [`geo`] projects WGS84 to the reference's local
//! East-North frame; [`map`] reads OSM extracts and rasterises them into 3-channel class tiles;
//! [`tiledb`] places tiles at positions (trajectories, poses, road samples) and writes them as a
//! Parquet tile database; [`scan`] reads LiDAR scans and pre-processes them like the reference's
//! loader; [`shards`] joins scans and tiles into the training shards and reads them back;
//! [`net`] is the network in Burn (model, backend ops, batches, loss); [`eval`] computes
//! descriptors, retrieval and recall; [`train`] trains the network with checkpoints. [`util`]
//! holds the plumbing every stage shares, [`consts`] the reference's constants and [`error`] the
//! library's error type.

#![deny(clippy::undocumented_unsafe_blocks)]

pub mod consts;
pub mod error;

pub mod eval;
pub mod geo;
pub mod map;
pub mod net;
pub mod scan;
pub mod shards;
pub mod tiledb;
pub mod train;
pub mod util;

pub use error::{Error, Result};
