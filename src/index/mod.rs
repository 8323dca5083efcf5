//! Descriptor indexes: the map described once ([`build`]: every tile of one or more tile
//! databases through the network's map branch), stored with positions ([`format`]), a compact
//! form for fast search ([`compact`], [`store`]) and searched ([`search`]); new scans located
//! against it ([`locate`]) and written out ([`results`]).

pub mod build;
pub mod compact;
pub mod format;
pub mod locate;
pub mod results;
pub mod search;
pub mod store;

pub use build::{build_index, IndexJob, IndexSummary, COMPACT_DIMS};
pub use search::{Index, Search, CANDIDATES};
