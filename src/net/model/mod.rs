//! The OPAL network in Burn (spec §7–§8), generic over the device (CPU `flex` here): the map
//! branch's polar class embeddings ([`map_branch`]), the LiDAR branch to its BEV input
//! ([`lidar_branch`]), the circular BEV encoder ([`encoder`]), the descriptor heads with the
//! adaptive radial fusion ([`head`]), the hyper-parameters ([`config`]) and the whole network
//! ([`Opal`]), each loadable from the reference's state dict ([`mod@reference`]). The host-side
//! tensor building (voxel grouping, polar resampling, visibility) is [`crate::net::batch`].

pub mod config;
pub mod encoder;
pub mod head;
pub mod lidar_branch;
pub mod map_branch;
pub mod reference;

pub use config::OpalConfig;
pub use encoder::{BevEncoder, Conv3x3, ConvBn, DoubleConv, ENCODER_WIDTHS, LEAKY_SLOPE, VOXEL_FEATURES};
pub use head::{
    l2_normalise, sine_position_embedding, Aggregator, Arf, Head, ARF_DIM, ARF_HEADS, RADIAL_PROPOSALS, ROW_DIM,
};
pub use lidar_branch::{LidarInput, PointNet, POINT_FEATURES, POINT_OUT, SEMANTIC_ROWS};
pub use map_branch::{map_bev_input, MapEmbedding, EMBEDDING_DIM};

use crate::consts::{POLAR_RINGS, POLAR_SECTORS};
use crate::error::{Error, Result};
use crate::net::batch::{lidar_visibility, Grid, Points, PolarResampler, Scan, ScanPoints};
use crate::net::weights::StateDict;
use burn::prelude::*;
use encoder::bn_mode;
use reference::Binder;
use std::collections::BTreeSet;

/// The OPAL network: a LiDAR branch and a map branch (separate weights) that each end in an
/// L2-normalised descriptor (`Pcmapvpr_boaq`).
#[derive(Module, Debug)]
pub struct Opal {
    pub lidar: LidarInput,
    pub lidar_encoder: BevEncoder,
    pub lidar_head: Head,
    pub map: MapEmbedding,
    pub map_encoder: BevEncoder,
    pub map_head: Head,
    pub rings: usize,
    pub sectors: usize,
    pub visibility: bool,
    pub max_points_per_voxel: usize,
    pub points_per_scan: Option<usize>,
}

impl Opal {
    /// The reference configuration with the weights of a reference state dict, by state-dict
    /// name ([`Opal::import_reference`] without the keys it used).
    pub fn from_reference(w: &StateDict, device: &Device) -> Result<Opal> {
        Ok(Opal::import_reference(w, device)?.0)
    }

    /// The reference configuration with the weights of a reference state dict, and the keys it
    /// read (the others are not the network's: the reference's dead modules, for one).
    pub fn import_reference(w: &StateDict, device: &Device) -> Result<(Opal, BTreeSet<String>)> {
        let mut b = Binder::import(w);
        let mut net = OpalConfig::new().init(device)?;
        net.bind(&mut b)?;
        Ok((net, b.used()))
    }

    /// The weights under the reference's state-dict names and layouts (the reference
    /// configuration only: [`OpalConfig::is_reference`]).
    pub fn to_reference(&self) -> Result<StateDict> {
        let mut b = Binder::export();
        self.clone().bind(&mut b)?;
        Ok(b.into_state_dict())
    }

    /// Every tensor of the network under the reference's name, in either direction.
    fn bind(&mut self, b: &mut Binder) -> Result<()> {
        if (self.rings, self.sectors) != (POLAR_RINGS, POLAR_SECTORS) || !self.visibility {
            return Err(Error::Config(format!(
                "a {} x {} grid{}: not the reference configuration",
                self.rings,
                self.sectors,
                if self.visibility { "" } else { " without visibility" }
            )));
        }
        self.lidar.bind(b)?;
        self.map.bind(b)?;
        for (encoder, head, branch) in [
            (&mut self.lidar_encoder, &mut self.lidar_head, "pc_encoder"),
            (&mut self.map_encoder, &mut self.map_head, "map_encoder"),
        ] {
            if encoder.downs.len() != ENCODER_WIDTHS.len() - 1 {
                return Err(Error::Config(format!(
                    "{} encoder stages, the reference has {}",
                    encoder.downs.len() + 1,
                    ENCODER_WIDTHS.len()
                )));
            }
            encoder.bind(b, branch)?;
            head.arf.as_mut().ok_or_else(|| Error::Config("not the reference's ARF head".into()))?.bind(b, branch)?;
        }
        Ok(())
    }

    pub fn grid(&self) -> Grid {
        Grid { rings: self.rings, sectors: self.sectors }
    }

    /// Batch statistics (`true`, training) or running statistics (`false`) in every BatchNorm.
    /// Batch statistics need an autodiff device too (elsewhere BatchNorm always takes the
    /// running ones: [`crate::net::ops::batch_norm::batch_norm_leaky`]); `false` on an autodiff
    /// device gives the reference's `model.eval()` with gradients.
    pub fn with_bn_training(self, t: bool) -> Opal {
        let head = |h: Head| Head { arf: h.arf.map(|a| Arf { norm_input: bn_mode(a.norm_input, t), ..a }), ..h };
        Opal {
            lidar: LidarInput { pointnet: self.lidar.pointnet.with_bn_training(t), ..self.lidar },
            lidar_encoder: self.lidar_encoder.with_bn_training(t),
            lidar_head: head(self.lidar_head),
            map_encoder: self.map_encoder.with_bn_training(t),
            map_head: head(self.map_head),
            ..self
        }
    }

    /// The points of a batch of scans on this network's grid (`seed` draws the per-voxel cap).
    pub fn points(&self, scans: &[Scan], seed: u64, device: &Device) -> Points {
        let s: Vec<ScanPoints> = scans.iter().map(|&(c, f, l, _)| (c, f, l)).collect();
        Points::new(&s, self.grid(), self.max_points_per_voxel, self.points_per_scan, seed, device)
    }

    /// Descriptors `[B, D]` of scans.
    pub fn lidar_descriptors(&self, scans: &[Scan], seed: u64, device: &Device) -> Tensor<2> {
        let points = self.points(scans, seed, device);
        let vis = self.visibility.then(|| {
            let ranges: Vec<&[f32]> = scans.iter().map(|s| s.3).collect();
            lidar_visibility(&ranges, self.grid(), device)
        });
        let x = self.lidar.forward(&points, vis);
        self.lidar_head.forward(self.lidar_encoder.stages(x).pop().expect("last stage"))
    }

    /// Descriptors `[B, D]` of tiles (rasters and their first invisible rings).
    pub fn map_descriptors(
        &self,
        sampler: &PolarResampler,
        rasters: &[impl AsRef<[u8]>],
        first_rings: &[[u16; POLAR_SECTORS]],
    ) -> Tensor<2> {
        let vis = self.visibility.then_some(first_rings);
        let x = map_bev_input(&self.map, sampler, rasters, vis);
        self.map_head.forward(self.map_encoder.stages(x).pop().expect("last stage"))
    }
}
