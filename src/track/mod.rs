//! Tracking a drive on the map: the index's road tiles as a graph ([`graph`]), the motion
//! between frames from poses or the scans ([`motion`], [`icp`]), a Bayes filter over the graph
//! weighed by each frame's scores ([`filter`]) at a temperature fitted on validation drives
//! ([`calibrate`]), the drive tracked ([`job`]), its figures ([`metrics`]) and its files
//! ([`output`], [`picture`]).

pub mod calibrate;
pub mod filter;
pub mod graph;
pub mod icp;
pub mod job;
mod linalg;
pub mod metrics;
pub mod motion;
pub mod output;
pub mod picture;

#[cfg(test)]
mod filter_tests;

pub use job::{track, Odometry, Scorer, Temperature, TrackJob, Tracked};
