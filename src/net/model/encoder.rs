//! The circular BEV encoder (`BEV_Unet.py`'s down path, spec §8.2): 3x3 convolutions, zero
//! padded along the radius and circular along the angle, with BatchNorm + LeakyReLU, and
//! 2x2 max-pooling between the stages.

use super::map_branch::EMBEDDING_DIM;
use super::reference::Binder;
use crate::error::Result;
use crate::net::ops::batch_norm::batch_norm_leaky;
use crate::net::weights::StateDict;
use burn::module::Param;
use burn::nn::conv::Conv2dConfig;
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::prelude::*;

/// Slope of the encoder's LeakyReLU (PyTorch's default).
pub const LEAKY_SLOPE: f64 = 0.01;
/// Channels of the LiDAR BEV the encoder reads: the voxel features the point net's output is
/// compressed to (`fea_compre`).
pub const VOXEL_FEATURES: usize = 32;
/// Channel widths of the BEV encoder: `inc` then `down1`..`down4`.
pub const ENCODER_WIDTHS: [usize; 5] = [32, 64, 128, 256, 512];

/// A 3 x 3 convolution (stride 1), zero-padded along the radius and circularly or
/// zero-padded along the angle: [`crate::net::ops::conv::conv3x3`].
#[derive(Module, Debug)]
pub struct Conv3x3 {
    /// `[C_out, C_in, 3, 3]`, PyTorch's layout.
    pub weight: Param<Tensor<4>>,
    pub bias: Param<Tensor<1>>,
}

impl Conv3x3 {
    /// PyTorch's default initialisation (Kaiming uniform over the fan-in, as Burn's `Conv2d`).
    pub fn new(cin: usize, cout: usize, device: &Device) -> Conv3x3 {
        let c = Conv2dConfig::new([cin, cout], [3, 3]).init(device);
        Conv3x3 { weight: c.weight, bias: c.bias.expect("a bias") }
    }

    pub(super) fn bind(&mut self, b: &mut Binder, prefix: &str) -> Result<()> {
        b.param(&mut self.weight, &format!("{prefix}.weight"))?;
        b.param(&mut self.bias, &format!("{prefix}.bias"))
    }

    /// `[B, C_in, H, W]` to `[B, C_out, H, W]`.
    pub fn forward(&self, x: Tensor<4>, circular: bool) -> Tensor<4> {
        crate::net::ops::conv::conv3x3(x, self.weight.val(), self.bias.val(), circular)
    }
}

/// Conv 3x3 (zero padding along the radius, circular along the angle) -> BatchNorm2d ->
/// LeakyReLU.
#[derive(Module, Debug)]
pub struct ConvBn {
    pub conv: Conv3x3,
    pub bn: BatchNorm,
}

impl ConvBn {
    fn new(cin: usize, cout: usize, device: &Device) -> ConvBn {
        ConvBn { conv: Conv3x3::new(cin, cout, device), bn: BatchNormConfig::new(cout).init(device) }
    }

    /// `{prefix}.0` (conv) and `{prefix}.1` (batch norm) of a state dict.
    fn bind(&mut self, b: &mut Binder, prefix: &str) -> Result<()> {
        self.conv.bind(b, &format!("{prefix}.0"))?;
        b.batch_norm(&mut self.bn, &format!("{prefix}.1"))
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        batch_norm_leaky(&self.bn, self.conv.forward(x, true), LEAKY_SLOPE)
    }
}

/// `double_conv_circular`: two circularly padded 3x3 conv + BN + LeakyReLU blocks.
#[derive(Module, Debug)]
pub struct DoubleConv {
    pub conv1: ConvBn,
    pub conv2: ConvBn,
}

impl DoubleConv {
    fn new(cin: usize, cout: usize, device: &Device) -> DoubleConv {
        DoubleConv { conv1: ConvBn::new(cin, cout, device), conv2: ConvBn::new(cout, cout, device) }
    }

    fn bind(&mut self, b: &mut Binder, prefix: &str) -> Result<()> {
        self.conv1.bind(b, &format!("{prefix}.conv1"))?;
        self.conv2.bind(b, &format!("{prefix}.conv2"))
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.conv2.forward(self.conv1.forward(x))
    }
}

/// The BEV U-Net's down path (`BEV_Unet.py`): input BatchNorm, `inc`, then four
/// MaxPool(2) + double conv stages (32 -> 512 channels).
#[derive(Module, Debug)]
pub struct BevEncoder {
    pub input_bn: BatchNorm,
    pub inc: DoubleConv,
    pub downs: Vec<DoubleConv>,
    pub pool: MaxPool2d,
}

impl BevEncoder {
    /// `widths[0]` channels after `inc`, then one max-pool + double conv stage per further width.
    pub fn new(in_channels: usize, widths: &[usize], device: &Device) -> BevEncoder {
        let w = widths;
        BevEncoder {
            input_bn: BatchNormConfig::new(in_channels).init(device),
            inc: DoubleConv::new(in_channels, w[0], device),
            downs: (1..w.len()).map(|i| DoubleConv::new(w[i - 1], w[i], device)).collect(),
            pool: MaxPool2dConfig::new([2, 2]).init(),
        }
    }

    /// `{branch}.BEV_model.*` of the reference (`branch` = `pc_encoder` or `map_encoder`), its
    /// input the branch's features and the visibility channel.
    pub fn from_reference(w: &StateDict, branch: &str, device: &Device) -> Result<BevEncoder> {
        let features = if branch == "pc_encoder" { VOXEL_FEATURES } else { 3 * EMBEDDING_DIM };
        let encoder = BevEncoder::new(features + 1, &ENCODER_WIDTHS, device);
        Binder::import(w).imported(encoder, |m, b| m.bind(b, branch))
    }

    /// `{branch}.BEV_model.{inc, down1..}` of the reference.
    pub(super) fn bind(&mut self, b: &mut Binder, branch: &str) -> Result<()> {
        let p = format!("{branch}.BEV_model");
        b.batch_norm(&mut self.input_bn, &format!("{p}.inc.conv.0"))?;
        self.inc.bind(b, &format!("{p}.inc.conv.1"))?;
        for (i, d) in self.downs.iter_mut().enumerate() {
            d.bind(b, &format!("{p}.down{}.mpconv.1", i + 1))?;
        }
        Ok(())
    }

    /// Every stage's output: `inc`, `down1`, ..., `down4` (the last is the encoder's output).
    pub fn stages(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        let mut out = vec![self.inc.forward(batch_norm_leaky(&self.input_bn, x, 1.0))];
        for d in &self.downs {
            let prev = out.last().expect("inc").clone();
            out.push(d.forward(crate::net::ops::pool::max_pool2x2(&self.pool, prev)));
        }
        out
    }
}

/// `bn` with batch statistics (`training`) or running statistics.
pub(super) fn bn_mode(mut bn: BatchNorm, training: bool) -> BatchNorm {
    bn.training = Param::from_bool(training);
    bn
}

impl ConvBn {
    pub(super) fn with_bn_training(self, t: bool) -> Self {
        ConvBn { bn: bn_mode(self.bn, t), ..self }
    }
}

impl DoubleConv {
    pub(super) fn with_bn_training(self, t: bool) -> Self {
        DoubleConv { conv1: self.conv1.with_bn_training(t), conv2: self.conv2.with_bn_training(t) }
    }
}

impl BevEncoder {
    pub(super) fn with_bn_training(self, t: bool) -> Self {
        BevEncoder {
            input_bn: bn_mode(self.input_bn, t),
            inc: self.inc.with_bn_training(t),
            downs: self.downs.into_iter().map(|d| d.with_bn_training(t)).collect(),
            pool: self.pool,
        }
    }
}
