//! An index opened for search: its tiles' positions, the compact codes in memory and the
//! float32 store on disk. A query is ranked exactly (every float32 descriptor, as `eval` does)
//! or through the compact codes: the codes pick candidates, their float32 descriptors re-rank
//! them.

use super::compact::{Coder, Codes};
use super::format::{self, IndexTile, Manifest, BUILDING_STORE, FLOAT_STORE};
use super::store::{read_compact, FloatStore};
use crate::error::{Error, Result};
use crate::net::retrieval::{top_k, Descriptors};
use burn::prelude::*;
use std::path::{Path, PathBuf};

/// Candidates the compact codes pass to the float32 re-ranking by default.
pub const CANDIDATES: usize = 100;

/// How a query is ranked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Search {
    /// Cosine similarity with every float32 descriptor (all of them in memory).
    Exact,
    /// The compact codes' best `candidates`, re-ranked by their float32 descriptors.
    Compact { candidates: usize },
}

/// An index opened for search.
pub struct Index {
    pub dir: PathBuf,
    pub manifest: Manifest,
    /// Every tile, in index order.
    pub tiles: Vec<IndexTile>,
    coder: Coder,
    codes: Codes,
    store: FloatStore,
    /// The tiles' building ranges, where the index has them.
    buildings: Option<FloatStore>,
    /// Every float32 descriptor, read on the first exact search.
    all: std::sync::OnceLock<Descriptors>,
}

/// The manifest of the complete index in `dir`.
fn complete_manifest(dir: &Path) -> Result<Manifest> {
    let manifest = format::read_manifest(dir)?;
    if !manifest.complete {
        let path = dir.join(format::MANIFEST);
        return Err(Error::Invalid { path, msg: "the index is incomplete (rerun opal-train index)".into() });
    }
    Ok(manifest)
}

/// Check every file of the complete index in `dir` against `index.json`, the float32 store's
/// sha256 too: its tiles, and the files and bytes checked.
pub fn verify(dir: &Path) -> Result<(usize, usize, u64)> {
    let manifest = complete_manifest(dir)?;
    let (files, bytes) = format::verify_files(dir, &manifest, true)?;
    Ok((manifest.tiles, files, bytes))
}

impl Index {
    /// Open a complete index: every file's size and, but the float32 store's, its sha256 checked
    /// against `index.json` ([`format::verify_files`]), then its parts' positions and its compact
    /// codes read.
    pub fn open(dir: &Path) -> Result<Index> {
        let manifest = complete_manifest(dir)?;
        let path = dir.join(format::MANIFEST);
        if manifest.tiles == 0 {
            return Err(Error::Invalid { path, msg: "the index holds no tiles".into() });
        }
        format::verify_files(dir, &manifest, false)?;
        let names: Vec<String> = manifest.databases.iter().map(|d| d.name.clone()).collect();
        let mut tiles = Vec::with_capacity(manifest.tiles);
        for p in &manifest.parts {
            let part = format::read_positions(&dir.join(&p.name), &names)?;
            if part.len() != p.rows {
                let msg = format!("{} rows, index.json says {}", part.len(), p.rows);
                return Err(Error::Invalid { path: dir.join(&p.name), msg });
            }
            tiles.extend(part);
        }
        if tiles.len() != manifest.tiles {
            return Err(Error::Invalid {
                path,
                msg: format!("parts of {} tiles, {} listed", tiles.len(), manifest.tiles),
            });
        }
        let dim = manifest.model.descriptor_dim;
        let compact = manifest.compact.as_ref().ok_or_else(|| Error::Invalid {
            path: path.clone(),
            msg: "no compact codes listed (rerun opal-train index)".into(),
        })?;
        let (coder, codes) = read_compact(dir, dim, compact.dims, manifest.tiles)?;
        let store = FloatStore::open(&dir.join(FLOAT_STORE), dim, manifest.tiles)?;
        let buildings = manifest
            .building_store
            .as_ref()
            .map(|_| FloatStore::open(&dir.join(BUILDING_STORE), crate::consts::BUILDING_RAYS, manifest.tiles))
            .transpose()?;
        Ok(Index { dir: dir.into(), manifest, tiles, coder, codes, store, buildings, all: Default::default() })
    }

    pub fn len(&self) -> usize {
        self.tiles.len()
    }

    /// The building ranges of `rows` (360 per row, concatenated); an error naming the index
    /// when it was made without them.
    pub fn building_rays(&self, rows: &[usize]) -> Result<Vec<f32>> {
        match &self.buildings {
            Some(b) => b.rows(rows),
            None => Err(Error::Invalid {
                path: self.dir.join(format::MANIFEST),
                msg: format!("the index has no {BUILDING_STORE} (made by an older opal-train): rebuild it to re-rank"),
            }),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.tiles.is_empty()
    }

    /// The `k` best tiles of every query, best first, with their cosine similarities.
    pub fn search(
        &self,
        queries: &Descriptors,
        k: usize,
        how: Search,
        device: &Device,
    ) -> Result<Vec<Vec<(usize, f32)>>> {
        let dim = self.manifest.model.descriptor_dim;
        if !queries.is_empty() && queries.dim != dim {
            return Err(Error::Usage(format!("queries of {} values for an index of {dim}-D descriptors", queries.dim)));
        }
        match how {
            Search::Exact => {
                if self.all.get().is_none() {
                    let _ = self.all.set(Descriptors { dim, values: self.store.all()? });
                }
                Ok(top_k(queries, self.all.get().expect("read above"), k, device))
            }
            Search::Compact { candidates } => (0..queries.len())
                .map(|q| compact_top_k(&self.coder, &self.codes, &self.store, queries.row(q), k, candidates))
                .collect(),
        }
    }
}

/// The `k` best tiles for one query through the compact codes: their best `candidates` (at
/// least `k`) re-ranked by the float32 descriptors of `store`.
pub fn compact_top_k(
    coder: &Coder,
    codes: &Codes,
    store: &FloatStore,
    query: &[f32],
    k: usize,
    candidates: usize,
) -> Result<Vec<(usize, f32)>> {
    let rows = codes.candidates(&coder.encode_query(query), candidates.max(k));
    Ok(rerank(query, &rows, &store.rows(&rows)?, k))
}

/// The `k` best of `rows` (their descriptors `values`, concatenated) by the exact dot product
/// with `query`, best first (ties to the lower row).
fn rerank(query: &[f32], rows: &[usize], values: &[f32], k: usize) -> Vec<(usize, f32)> {
    let mut scored: Vec<(usize, f32)> = rows
        .iter()
        .zip(values.chunks_exact(query.len()))
        .map(|(&r, d)| (r, d.iter().zip(query).map(|(a, b)| a * b).sum()))
        .collect();
    scored.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    scored.truncate(k);
    scored
}
