//! The network's heaviest CPU operations as Burn backend operations of our own, each with its
//! own backward pass: the encoder's 3 × 3 convolution ([`conv`]) and its BatchNorm + LeakyReLU
//! ([`batch_norm`]). They run on the `flex` backend (with or without autodiff); on any other
//! backend the wrappers fall back to Burn's own operations.
//!
//! Burn composes these layers from generic tensor operations (padding by concatenation, patch
//! gathering, per-channel statistics by transposed copies, masks for the activation), each a
//! pass over a 480 x 360 activation with its own buffer; here each is one or two passes over the
//! data. See `scripts/bench-train`.

pub mod batch_norm;
pub mod conv;

use burn::backend::flex::FlexTensor;
use burn::backend::DispatchDevice;
use burn::prelude::*;
use std::borrow::Cow;

/// Whether `device` (or the device an autodiff device wraps) is the `flex` CPU backend.
fn is_flex(device: &Device) -> bool {
    matches!(device.clone().inner().as_dispatch(), DispatchDevice::Flex(_))
}

/// A float32 tensor's values in order (borrowed when it is contiguous).
fn values(t: &FlexTensor) -> Cow<'_, [f32]> {
    match t.as_slice::<f32>() {
        Some(s) => s.into(),
        None => t.to_contiguous().as_slice::<f32>().expect("a float32 tensor").to_vec().into(),
    }
}

/// A float32 tensor of `shape` from its values.
fn tensor<const D: usize>(v: Vec<f32>, shape: [usize; D]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(v, shape))
}
