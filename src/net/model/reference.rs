//! The reference's PyTorch state dict (`model_parity/weights-*.safetensors`, read by
//! [`crate::net::weights`]) into Burn layers, by state-dict name. A missing key, a tensor that is
//! not float32 or one of the wrong rank is an error naming the key.

use super::head::{ARF_DIM, ARF_HEADS};
use crate::error::{Error, Result};
use crate::net::weights::RawTensor;
use burn::module::{Param, RunningState};
use burn::nn::attention::{MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Embedding, LayerNorm, LayerNormConfig, Linear};
use burn::prelude::*;
use std::collections::BTreeMap;

/// A state dict: tensors by their PyTorch names.
pub type StateDict = BTreeMap<String, RawTensor>;

fn bad(key: &str, msg: impl Into<String>) -> Error {
    Error::Reference { key: key.into(), msg: msg.into() }
}

/// The float32 values and shape of `key`.
pub(super) fn values(w: &StateDict, key: &str) -> Result<(Vec<f32>, Vec<usize>)> {
    let t = w.get(key).ok_or_else(|| bad(key, "no such tensor"))?;
    let v = t.f32s().ok_or_else(|| bad(key, format!("is {}, not F32", t.dtype)))?;
    Ok((v, t.shape.clone()))
}

/// `key` as a rank-`D` tensor of its own shape.
pub(super) fn tensor<const D: usize>(w: &StateDict, key: &str, device: &Device) -> Result<Tensor<D>> {
    let (v, shape) = values(w, key)?;
    let shape: [usize; D] = shape.try_into().map_err(|s| bad(key, format!("has shape {s:?}, not rank {D}")))?;
    Ok(Tensor::from_data(TensorData::new(v, shape), device))
}

/// An `nn.Embedding` from its `weight [rows, dim]`.
pub(super) fn embedding(w: &StateDict, key: &str, device: &Device) -> Result<Embedding> {
    Ok(Embedding { weight: Param::from_tensor(tensor::<2>(w, key, device)?) })
}

/// A `Linear` from PyTorch's `weight [out, in]` and, where present, `bias [out]`.
pub(super) fn linear(w: &StateDict, prefix: &str, device: &Device) -> Result<Linear> {
    let weight = tensor::<2>(w, &format!("{prefix}.weight"), device)?.transpose();
    let bias_key = format!("{prefix}.bias");
    let bias = w.contains_key(&bias_key).then(|| tensor::<1>(w, &bias_key, device)).transpose()?;
    Ok(Linear { weight: Param::from_tensor(weight), bias: bias.map(Param::from_tensor) })
}

/// A `BatchNorm` from PyTorch's weight, bias, running mean and variance (eps 1e-5, momentum 0.1).
pub(super) fn batch_norm(w: &StateDict, prefix: &str, device: &Device) -> Result<BatchNorm> {
    let p = |s: &str| tensor::<1>(w, &format!("{prefix}.{s}"), device);
    let gamma = p("weight")?;
    let mut bn = BatchNormConfig::new(gamma.dims()[0]).init(device);
    bn.gamma = Param::from_tensor(gamma);
    bn.beta = Param::from_tensor(p("bias")?);
    bn.running_mean = RunningState::new(p("running_mean")?);
    bn.running_var = RunningState::new(p("running_var")?);
    Ok(bn)
}

/// An `nn.MultiheadAttention` from its `in_proj_weight` (q, k, v stacked), `in_proj_bias` and
/// `out_proj`.
pub(super) fn multi_head_attention(w: &StateDict, prefix: &str, device: &Device) -> Result<MultiHeadAttention> {
    let d = ARF_DIM;
    let (ip, ip_shape) = values(w, &format!("{prefix}.in_proj_weight"))?;
    let (ib, ib_shape) = values(w, &format!("{prefix}.in_proj_bias"))?;
    if ip_shape != [3 * d, d] || ib_shape != [3 * d] {
        return Err(bad(
            prefix,
            format!("in_proj shapes {ip_shape:?} / {ib_shape:?}, not [{}, {d}] / [{}]", 3 * d, 3 * d),
        ));
    }
    let part = |k: usize| -> Linear {
        let weight = Tensor::<2>::from_data(TensorData::new(ip[k * d * d..(k + 1) * d * d].to_vec(), [d, d]), device);
        let bias = Tensor::<1>::from_data(TensorData::new(ib[k * d..(k + 1) * d].to_vec(), [d]), device);
        Linear { weight: Param::from_tensor(weight.transpose()), bias: Some(Param::from_tensor(bias)) }
    };
    let mut mha = MultiHeadAttentionConfig::new(d, ARF_HEADS).with_dropout(0.0).init(device);
    mha.query = part(0);
    mha.key = part(1);
    mha.value = part(2);
    mha.output = linear(w, &format!("{prefix}.out_proj"), device)?;
    Ok(mha)
}

/// A `LayerNorm` over the ARF's width from its weight and bias.
pub(super) fn layer_norm(w: &StateDict, prefix: &str, device: &Device) -> Result<LayerNorm> {
    let mut ln = LayerNormConfig::new(ARF_DIM).init(device);
    ln.gamma = Param::from_tensor(tensor::<1>(w, &format!("{prefix}.weight"), device)?);
    ln.beta = Some(Param::from_tensor(tensor::<1>(w, &format!("{prefix}.bias"), device)?));
    Ok(ln)
}
