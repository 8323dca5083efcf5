//! Plumbing shared by every stage: the output-folder protocol ([`job`]), atomic output files and
//! PNGs ([`output`]), sha256 of files ([`hash`]), one writer per output folder ([`lock`]), the
//! memory a job may take ([`memory`]), Parquet helpers ([`parquet`]), progress bars
//! ([`progress`]), pixel pictures ([`plot`]), charts (`chart`, with the `train` feature) and the
//! seeded random numbers ([`rng`]).

#[cfg(feature = "train")]
pub mod chart;
pub mod cpu;
pub mod hash;
pub mod job;
pub mod lock;
pub mod memory;
pub mod output;
pub mod parquet;
pub mod plot;
pub mod progress;
pub mod rng;
