//! Plumbing shared by every stage: atomic output files and PNGs ([`output`]), progress bars
//! ([`progress`]), pictures ([`plot`]) and the seeded random numbers ([`rng`]).

pub mod output;
pub mod plot;
pub mod progress;
pub mod rng;
