//! The integration tests: one binary (ripgrep's layout), one module per area.
//!
//! Tests read the project's `samples/` and the read-only reference data in `../shared/data`.

mod areas;
#[cfg(feature = "train")]
mod baselines;
#[cfg(feature = "train")]
mod checkpoints;
mod cli;
mod database;
#[cfg(feature = "train")]
mod evaluate;
mod fuzz;
#[cfg(feature = "train")]
mod generic_ops;
mod golden;
#[cfg(any(feature = "wgpu", feature = "cuda"))]
mod gpu;
mod lidar;
#[cfg(feature = "train")]
mod locate;
#[cfg(feature = "train")]
mod loss;
#[cfg(feature = "train")]
mod model;
mod osm_files;
mod osm_scale;
mod pbf;
mod polar;
mod positions;
mod projection;
mod readers;
mod reliability;
mod roads;
mod shards;
#[cfg(feature = "train")]
mod shipped;
mod simulate;
#[cfg(feature = "train")]
mod towns;
#[cfg(feature = "train")]
mod track;
mod train;
mod util;
#[cfg(feature = "train")]
mod weights;
