//! Training (spec §9): batches of (scan, training tile) pairs from a shard set, shuffled with a
//! seed, the reference's augmentations (seeded), the circle loss, AdamW, an optional learning-rate
//! schedule and gradient clipping; a checkpoint (model + optimiser) per epoch, resumable, the best
//! one by a validation metric, `metrics.csv` (one row per step), `epochs.csv` (one per epoch) and
//! their picture `training.png`.
//!
//! Every random choice derives from the seed and the (epoch, step, sample) it belongs to, so a run
//! is deterministic on the CPU backend and a resumed run continues as the uninterrupted one would.

mod batches;
pub mod checkpoint;
pub mod config;
pub mod curves;
mod mining;
pub mod positives;
pub mod run;
pub mod validation;

pub use checkpoint::{checkpoint_of, load_model, CheckpointState, EpochStats};
pub use config::{Schedule, Selection, TrainConfig};
pub use run::{train, TrainSummary};
