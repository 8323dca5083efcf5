//! opal-rs: OpenStreetMap extracts and KITTI LiDAR drives to a ready-to-train database for
//! LiDAR-to-OpenStreetMap place recognition (OPAL, CoRL 2025), and the OPAL network trained and
//! evaluated on it.
//!
//! The modules follow the data flow. [`geo`] projects WGS84 to the reference's local
//! East-North frame; [`map`] reads OSM extracts and rasterises them into 3-channel class tiles;
//! [`tiledb`] places tiles at positions (trajectories, poses, road samples) and writes them as a
//! Parquet tile database; [`scan`] reads LiDAR scans and pre-processes them like the reference's
//! loader; [`sim`] simulates labelled KITTI-like drives through a 3-D world built from the map,
//! in the layout [`scan`] reads; [`shards`] joins scans and tiles into the training shards and reads them back;
//! [`net`] is the network in Burn (model, backend ops, batches, loss, descriptors and top-k);
//! [`baseline`] holds the hand-crafted methods; [`ranking`] ranks a set's database for its
//! queries by a method and computes the recalls, [`eval`] reports them; [`train`] trains the
//! network with checkpoints (these need the default `train` feature, which brings Burn;
//! `opal-build` needs none of them); [`index`]
//! describes a map once and locates new scans against it; [`track`] follows a whole drive
//! along the index's road graph. [`util`]
//! holds the plumbing every stage shares, [`consts`] the reference's constants and [`error`] the
//! library's error type.

#![deny(clippy::undocumented_unsafe_blocks)]

pub mod consts;
pub mod error;

// The data flow, in order.

// WGS84 to the local East-North frame.
pub mod geo;

// OSM extracts to class rasters.
pub mod map;

// Tile databases.
pub mod tiledb;

// LiDAR scans.
pub mod scan;

// Simulated drives: scans ray-cast from a world built from the map.
pub mod sim;

// Training shards.
pub mod shards;

// The network.
#[cfg(feature = "train")]
pub mod net;

// The hand-crafted baselines (Building¹/², Scan Context) and the geometric re-ranking.
#[cfg(feature = "train")]
pub mod baseline;

// A set's database ranked for its queries by a method, and the recalls.
#[cfg(feature = "train")]
pub mod ranking;

// Evaluation reports.
#[cfg(feature = "train")]
pub mod eval;

// Training.
#[cfg(feature = "train")]
pub mod train;

// Descriptor indexes of tile databases, and scans located against them.
#[cfg(feature = "train")]
pub mod index;

// Drives tracked on the map: a Bayes filter over the road graph of an index.
#[cfg(feature = "train")]
pub mod track;

// Shared plumbing.
pub mod util;

pub use error::{Error, Result};
