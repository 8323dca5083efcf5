//! The network's hyper-parameters ([`OpalConfig`]): the reference configuration by default, the
//! small CPU configuration, their validation and a randomly initialised network.

use super::encoder::VOXEL_FEATURES;
use super::encoder::{BevEncoder, ENCODER_WIDTHS};
use super::head::{Aggregator, Arf, Head};
use super::lidar_branch::LidarInput;
use super::map_branch::{MapEmbedding, EMBEDDING_DIM};
use super::Opal;
use crate::error::{Error, Result};
use crate::net::batch::Grid;
use burn::nn::LinearConfig;
use burn::prelude::*;

/// The network's hyper-parameters. The defaults are the reference configuration
/// (18.4 M used parameters, a 2048-D descriptor); [`OpalConfig::small`] trains on a CPU.
#[derive(Config, Debug, PartialEq)]
pub struct OpalConfig {
    /// Polar rings the network sees (divides 480; coarser grids pool the reference cells).
    #[config(default = 480)]
    pub rings: usize,
    /// Polar sectors the network sees (divides 360).
    #[config(default = 360)]
    pub sectors: usize,
    /// Encoder widths: `inc`, then one max-pool stage per further width.
    #[config(default = "ENCODER_WIDTHS.to_vec()")]
    pub widths: Vec<usize>,
    /// Radial proposals (queries) of the ARF: one per ring band of the encoder output (its
    /// residual adds them to the rings), so `rings / 2^stages`.
    #[config(default = 30)]
    pub proposals: usize,
    /// Attention heads of the ARF (divides the last width).
    #[config(default = 8)]
    pub heads: usize,
    /// Descriptor rows per channel: the descriptor has `widths.last() * rows` values.
    #[config(default = 4)]
    pub rows: usize,
    #[config(default = "Aggregator::Arf")]
    pub aggregator: Aggregator,
    /// Feed the visibility masks as the last input channel of both branches.
    #[config(default = true)]
    pub visibility: bool,
    /// Points kept per voxel (`max_pt_per_encode`), chosen at random beyond it.
    #[config(default = 256)]
    pub max_points_per_voxel: usize,
    /// Points kept per scan, chosen at random (not in the reference, which keeps all; the small
    /// configuration keeps 16384 so that the point MLP fits a CPU budget). 0 keeps all.
    pub points_per_scan: Option<usize>,
}

impl OpalConfig {
    /// The small configuration for CPU training: a 120 x 90 grid, widths 16-128 over three
    /// pooling stages, 15 proposals, 4 heads, a 512-D descriptor.
    pub fn small() -> OpalConfig {
        OpalConfig::new()
            .with_rings(120)
            .with_sectors(90)
            .with_widths(vec![16, 32, 64, 128])
            .with_proposals(15)
            .with_heads(4)
            .with_points_per_scan(Some(16384))
    }

    /// The reference's architecture: its weights have the reference's state-dict names and
    /// shapes ([`Opal::to_reference`]); the point sampling may differ.
    pub fn is_reference(&self) -> bool {
        let r = OpalConfig::new();
        (self.rings, self.sectors, &self.widths, self.proposals, self.heads, self.rows)
            == (r.rings, r.sectors, &r.widths, r.proposals, r.heads, r.rows)
            && self.aggregator == r.aggregator
            && self.visibility == r.visibility
    }

    /// A lower bound of the network's parameter count (the encoders' convolutions and the heads'
    /// largest layers, both branches; the point MLP and the embeddings left out), saturating:
    /// what a configuration asks for before anything is allocated.
    pub fn min_parameters(&self) -> u64 {
        let sat = |a: u64, b: u64| a.saturating_mul(b);
        let dim = *self.widths.last().unwrap_or(&0) as u64;
        let encoder = |input: usize| -> u64 {
            let mut prev = input as u64;
            let mut n = 0u64;
            for &w in &self.widths {
                let w = w as u64;
                n = n.saturating_add(sat(9, sat(prev, w).saturating_add(sat(w, w))));
                prev = w;
            }
            n
        };
        let head = match self.aggregator {
            Aggregator::Arf => sat(9, sat(dim, dim))
                .saturating_add(sat(8, sat(dim, dim)))
                .saturating_add(sat(self.proposals as u64, self.rows as u64)),
            Aggregator::Aap => sat(self.proposals as u64, self.rows as u64),
            Aggregator::Gap => sat(dim, sat(dim, self.rows as u64)),
        };
        let vis = self.visibility as usize;
        encoder(VOXEL_FEATURES + vis).saturating_add(encoder(3 * EMBEDDING_DIM + vis)).saturating_add(sat(2, head))
    }

    /// Refuse a network whose parameters alone (`bytes_per_parameter` each: 4 for the weights,
    /// 16 in training with their gradients and AdamW's two moments), plus `extra` bytes, exceed the
    /// memory the machine has ([`crate::util::memory`]).
    pub fn check_memory(&self, bytes_per_parameter: u64, extra: u64, what: &str) -> Result<()> {
        let bytes = self.min_parameters().saturating_mul(bytes_per_parameter).saturating_add(extra);
        crate::util::memory::check(
            &format!(
                "{what} (widths {:?}, rows {}: at least {} parameters)",
                self.widths,
                self.rows,
                self.min_parameters()
            ),
            bytes,
            "choose smaller widths or rows",
        )
    }

    pub fn grid(&self) -> Result<Grid> {
        Grid::new(self.rings, self.sectors)
    }

    /// The descriptor size.
    pub fn descriptor(&self) -> usize {
        self.widths.last().copied().unwrap_or(0) * self.rows
    }

    /// Check that the values fit together.
    pub fn validate(&self) -> Result<()> {
        let grid = self.grid()?;
        let stages = self.widths.len().saturating_sub(1);
        if self.widths.len() < 2 || self.widths.contains(&0) {
            return Err(Error::Config("widths needs at least two non-zero values (inc and one pooling stage)".into()));
        }
        // checked: a shift by 64 or more would wrap in a release build
        let pooled = |n: usize| u32::try_from(stages).ok().and_then(|s| n.checked_shr(s)).unwrap_or(0);
        if pooled(grid.rings) == 0 || pooled(grid.sectors) == 0 {
            return Err(Error::Config(format!(
                "{stages} pooling stages leave nothing of a {} x {} grid (each stage halves it)",
                grid.rings, grid.sectors
            )));
        }
        let dim = self.widths[stages];
        if self.heads == 0 || !dim.is_multiple_of(self.heads) {
            return Err(Error::Config(format!("heads ({}) must divide the last width ({dim})", self.heads)));
        }
        let rings_out = pooled(grid.rings);
        if self.aggregator == Aggregator::Arf && self.proposals != rings_out {
            return Err(Error::Config(format!(
                "the ARF needs one radial proposal per ring band of the encoder output: proposals must be {rings_out} \
                 ({} rings after {stages} poolings), not {}",
                grid.rings, self.proposals
            )));
        }
        if self.proposals == 0 || self.rows == 0 || self.max_points_per_voxel == 0 {
            return Err(Error::Config("proposals, rows and max_points_per_voxel must be positive".into()));
        }
        Ok(())
    }

    /// A randomly initialised network (seed the device first for a reproducible one).
    pub fn init(&self, device: &Device) -> Result<Opal> {
        self.validate()?;
        self.check_memory(4, 0, "the network")?;
        let vis = self.visibility as usize;
        let dim = *self.widths.last().expect("widths");
        let rings_out = self.rings >> (self.widths.len() - 1);
        let head = || match self.aggregator {
            Aggregator::Arf => Head {
                arf: Some(Arf::new(dim, self.proposals, self.heads, self.rows, device)),
                radial: None,
                global: None,
            },
            Aggregator::Aap => {
                Head { arf: None, radial: Some(LinearConfig::new(rings_out, self.rows).init(device)), global: None }
            }
            Aggregator::Gap => {
                Head { arf: None, radial: None, global: Some(LinearConfig::new(dim, dim * self.rows).init(device)) }
            }
        };
        Ok(Opal {
            lidar: LidarInput::new(device),
            lidar_encoder: BevEncoder::new(VOXEL_FEATURES + vis, &self.widths, device),
            lidar_head: head(),
            map: MapEmbedding::new(device),
            map_encoder: BevEncoder::new(3 * EMBEDDING_DIM + vis, &self.widths, device),
            map_head: head(),
            rings: self.rings,
            sectors: self.sectors,
            visibility: self.visibility,
            max_points_per_voxel: self.max_points_per_voxel,
            points_per_scan: self.points_per_scan,
        })
    }
}
