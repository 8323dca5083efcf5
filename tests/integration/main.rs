//! The integration tests: one binary (ripgrep's layout), one module per area.
//!
//! Tests read the project's `samples/` and the read-only reference data in `../shared/data`.

mod cli;
mod database;
mod golden;
mod lidar;
mod loss;
mod model;
mod polar;
mod positions;
mod projection;
mod readers;
mod roads;
mod shards;
mod train;
mod util;
mod weights;
