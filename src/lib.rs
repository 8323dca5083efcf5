//! opal-rs: OpenStreetMap extracts and KITTI LiDAR drives to a ready-to-train database for
//! LiDAR-to-OpenStreetMap place recognition (OPAL, CoRL 2025), and the OPAL network trained and
//! evaluated on it.
//!
//! Modules follow the data flow: [`projection`] -> [`osm`] ingest -> [`classes`] -> [`mapdata`]
//! -> [`raster`] -> [`tiles`] ([`render`] ties them together) -> [`roads`] and [`positions`] ->
//! [`tiledb`] ([`database`] builds one) -> [`lidar`] and [`polar`] -> [`shards`] -> [`data`]
//! (pairs and augmentations) -> [`model`] with [`loss`] and [`weights`] -> [`train`] and
//! [`eval`]; plus [`preview`] and [`plot`] pictures, [`output`] helpers, [`progress`], [`rng`],
//! [`utm`] and [`semantic`]. The constants of the reference live in [`consts`].

pub mod classes;
pub mod consts;
pub mod data;
pub mod database;
pub mod error;
pub mod eval;
pub mod lidar;
pub mod loss;
pub mod mapdata;
pub mod model;
pub mod ops;
pub mod osm;
pub mod output;
pub mod plot;
pub mod polar;
pub mod positions;
pub mod preview;
pub mod progress;
pub mod projection;
pub mod raster;
pub mod render;
pub mod rng;
pub mod roads;
pub mod semantic;
pub mod shards;
pub mod tiledb;
pub mod tiles;
pub mod train;
pub mod utm;
pub mod weights;

pub use error::{Error, Result};
