//! The OPAL network in Burn: the model ([`model`]), its heaviest layers as backend operations
//! ([`ops`]), the device it runs on ([`device`]), the host-side batch building ([`batch`]), the training pairs and their
//! augmentations ([`augment`]), the circle loss ([`loss`]), state-dict files ([`weights`]),
//! checkpoints in and out for PyTorch users ([`exchange`]), and descriptors of scans and tiles
//! with their top-k by cosine similarity ([`retrieval`]: what evaluation, training's validation
//! and the index share).

pub mod augment;
pub mod batch;
pub mod device;
pub mod exchange;
pub mod loss;
pub mod model;
pub mod ops;
pub mod retrieval;
pub mod weights;
