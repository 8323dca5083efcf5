//! The library's error type. Every variant names the file, and the record or byte offset where
//! one is known, so a user can find the bad input.

use std::path::PathBuf;

/// Errors of the library. A wrapped error is part of the message, not a `source()`: the
/// binaries print the chain (`{:#}`), which would repeat it.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {err}", path.display())]
    Io { path: PathBuf, err: std::io::Error },
    #[error("{}: the file is empty", path.display())]
    EmptyFile { path: PathBuf },
    #[error("{}: not an OSM file (neither OSM PBF nor OSM XML): {reason}", path.display())]
    NotOsm { path: PathBuf, reason: String },
    #[error("{}: corrupt or truncated OSM PBF at byte offset {offset}: {msg}", path.display())]
    Pbf { path: PathBuf, offset: u64, msg: String },
    #[error("{}: malformed OSM XML at byte offset {offset}: {msg}", path.display())]
    Xml { path: PathBuf, offset: u64, msg: String },
    #[error("{}: {element}: {msg}", path.display())]
    Element { path: PathBuf, element: String, msg: String },
    #[error("{}: {element} touches the region but its node {node} at {cause}", path.display())]
    OutOfDomain { path: PathBuf, element: String, node: i64, cause: crate::geo::projection::OutOfDomain },
    #[error("{}: {msg}", path.display())]
    RegionOutsideData { path: PathBuf, msg: String },
    #[error("{}:{line}: {msg}", path.display())]
    Input { path: PathBuf, line: usize, msg: String },
    #[error("{}: {msg}", path.display())]
    Invalid { path: PathBuf, msg: String },
    #[error("invalid region: {0}")]
    Region(String),
    #[error("{0}")]
    Usage(String),
    /// A configuration whose values do not fit together (the message says which).
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("reference weights: {key}: {msg}")]
    Reference { key: String, msg: String },
    #[error("training: {0}")]
    Training(String),
    #[error("{}: {msg}", path.display())]
    Image { path: PathBuf, msg: String },
    #[error("{}: {err}", path.display())]
    Parquet { path: PathBuf, err: parquet::errors::ParquetError },
    #[error("{}: {err}", path.display())]
    Arrow { path: PathBuf, err: arrow_schema::ArrowError },
    /// A stage ended at a fault-injection point of the kill tests, as a killed run would stop
    /// (the binaries exit with code 3).
    #[error("interrupted after {0} (a fault-injection point)")]
    Interrupted(String),
}

/// `Result` with the library's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, err: std::io::Error) -> Error {
        Error::Io { path: path.into(), err }
    }
}

impl Error {
    /// A [`Error::Config`] found in a file: the same message, naming the file.
    #[cfg(feature = "train")]
    pub(crate) fn in_file(self, path: &std::path::Path) -> Error {
        match self {
            Error::Config(msg) => Error::Invalid { path: path.into(), msg },
            e => e,
        }
    }
}
