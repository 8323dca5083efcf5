//! What an evaluation compares: the OPAL network or one of the hand-crafted baselines, each
//! turned into the two things an evaluation needs: descriptors of scans and tiles, and the
//! top-k database rows of every query.

use crate::baseline::{self, Baseline, BaselineConfig};
use crate::net::batch::PolarResampler;
use crate::net::model::Opal;
use crate::net::retrieval::{
    scan_descriptors, tile_record_descriptors, top_k, Descriptors, SCANS_PER_BATCH, TILES_PER_BATCH,
};
use crate::shards::{ScanRecord, TileRecord};
use crate::util::progress::Progress;
use burn::prelude::*;
use std::path::PathBuf;

/// A place-recognition method.
#[derive(Clone, Copy)]
pub enum Method<'a> {
    /// The network, with the folder it came from (a checkpoint, or the reference's weights).
    Opal {
        model: &'a Opal,
        source: &'a PathBuf,
        device: &'a Device,
    },
    Baseline(Baseline, &'a BaselineConfig),
}

impl Method<'_> {
    /// The method's name on the command line and in reports: `opal`, `building1`,
    /// `building2`, `scan-context`.
    pub fn name(&self) -> &'static str {
        match self {
            Method::Opal { .. } => "opal",
            Method::Baseline(b, _) => b.name(),
        }
    }

    /// The network's folder, or null; and the method's parameters, for `metrics.json`.
    pub(crate) fn provenance(&self) -> (serde_json::Value, serde_json::Value) {
        match self {
            Method::Opal { source, .. } => (source.display().to_string().into(), serde_json::Value::Null),
            Method::Baseline(b, cfg) => (serde_json::Value::Null, cfg.parameters(*b)),
        }
    }
}

/// A method ready to describe: the network's validation snapshot and its polar sampler, or a
/// baseline.
pub(crate) enum Describer<'a> {
    Opal { model: Box<Opal>, sampler: PolarResampler, device: &'a Device },
    Baseline(Baseline, &'a BaselineConfig),
}

impl<'a> Describer<'a> {
    pub(crate) fn new(method: &Method<'a>) -> Describer<'a> {
        match *method {
            Method::Opal { model, device, .. } => {
                let model = Box::new(model.valid());
                let sampler = PolarResampler::new(model.grid(), device);
                Describer::Opal { model, sampler, device }
            }
            Method::Baseline(b, cfg) => Describer::Baseline(b, cfg),
        }
    }

    /// Tiles and scans per call of [`Describer::tiles`] and [`Describer::scans`].
    pub(crate) fn batches(&self) -> (usize, usize) {
        match self {
            Describer::Opal { .. } => (TILES_PER_BATCH, SCANS_PER_BATCH),
            Describer::Baseline(..) => (256, 32),
        }
    }

    pub(crate) fn tiles(&self, tiles: &[TileRecord]) -> Descriptors {
        match self {
            Describer::Opal { model, sampler, .. } => tile_record_descriptors(model, sampler, tiles),
            Describer::Baseline(b, cfg) => cfg.tiles(*b, tiles),
        }
    }

    pub(crate) fn scans(&self, scans: &[ScanRecord]) -> Descriptors {
        match self {
            Describer::Opal { model, device, .. } => scan_descriptors(model, scans, 0, device),
            Describer::Baseline(b, cfg) => cfg.scans(*b, scans),
        }
    }

    /// The `k` best database rows of every query, best first, with their similarities (OPAL:
    /// cosine; a baseline: minus its distance, and only the tiles it can match).
    pub(crate) fn rank(
        &self,
        queries: &Descriptors,
        db: &Descriptors,
        k: usize,
        p: &Progress,
    ) -> Vec<Vec<(usize, f32)>> {
        match self {
            Describer::Opal { device, .. } => {
                let top = top_k(queries, db, k, device);
                p.inc(queries.len() as u64);
                top
            }
            Describer::Baseline(b, cfg) => baseline::rank(*b, cfg, queries, db, k, p),
        }
    }
}
