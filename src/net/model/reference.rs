//! The reference's PyTorch state dict and the Burn layers, by state-dict name, in both
//! directions: every module names its tensors once, in a `bind` method, and a [`Binder`]
//! either fills the layers from a state dict (import: a missing key, another dtype or another
//! shape is an error naming the key with the expected and the found shape) or writes them out
//! under those names and in PyTorch's layouts (export). The layouts that differ: a `Linear`
//! weight is `[out, in]` in PyTorch and `[in, out]` in Burn; an `nn.MultiheadAttention` keeps
//! its q, k, v projections stacked in one `in_proj_weight [3d, d]` / `in_proj_bias [3d]`;
//! `nn.BatchNorm` has a `num_batches_tracked` counter that Burn lacks (read and ignored; written
//! as 0: with a fixed momentum PyTorch never reads it).

use crate::error::{Error, Result};
use crate::net::weights::{RawTensor, StateDict};
use burn::module::{Param, RunningState};
use burn::nn::attention::MultiHeadAttention;
use burn::nn::{BatchNorm, Embedding, LayerNorm, Linear};
use burn::prelude::*;
use std::collections::BTreeSet;

fn bad(key: &str, msg: impl Into<String>) -> Error {
    Error::Reference { key: key.into(), msg: msg.into() }
}

enum Direction<'a> {
    Import { from: &'a StateDict, used: BTreeSet<String> },
    Export { to: StateDict },
}

/// One direction of the mapping between the layers and the reference's state dict.
pub struct Binder<'a>(Direction<'a>);

impl<'a> Binder<'a> {
    /// Fill layers from `w` (each layer's current shape is the one expected).
    pub fn import(w: &'a StateDict) -> Binder<'a> {
        Binder(Direction::Import { from: w, used: BTreeSet::new() })
    }

    /// Write layers out as a state dict ([`Binder::into_state_dict`]).
    pub fn export() -> Binder<'static> {
        Binder(Direction::Export { to: StateDict::new() })
    }

    /// The keys an import read.
    pub fn used(&self) -> BTreeSet<String> {
        match &self.0 {
            Direction::Import { used, .. } => used.clone(),
            Direction::Export { to } => to.keys().cloned().collect(),
        }
    }

    /// `m` with its tensors imported by `bind` (an export binder leaves it as it is).
    pub fn imported<M>(mut self, mut m: M, bind: impl FnOnce(&mut M, &mut Binder<'a>) -> Result<()>) -> Result<M> {
        bind(&mut m, &mut self)?;
        Ok(m)
    }

    /// The state dict an export wrote (empty for an import).
    pub fn into_state_dict(self) -> StateDict {
        match self.0 {
            Direction::Import { .. } => StateDict::new(),
            Direction::Export { to } => to,
        }
    }

    /// The float32 values of `key`, which must have `shape`.
    fn take(&mut self, key: &str, shape: &[usize]) -> Result<Option<Vec<f32>>> {
        let Direction::Import { from, used } = &mut self.0 else { return Ok(None) };
        let t = from.get(key).ok_or_else(|| bad(key, format!("missing (expected shape {shape:?})")))?;
        if t.shape != shape {
            return Err(bad(key, format!("expected shape {shape:?}, found {:?}", t.shape)));
        }
        let v = t.f32s().ok_or_else(|| bad(key, format!("is {}, not F32", t.dtype)))?;
        used.insert(key.to_string());
        Ok(Some(v))
    }

    fn put(&mut self, key: &str, t: RawTensor) {
        if let Direction::Export { to } = &mut self.0 {
            to.insert(key.to_string(), t);
        }
    }

    /// A tensor in the same layout in both (`transposed`: a 2-D tensor stored as its transpose).
    fn tensor<const D: usize>(&mut self, t: Tensor<D>, key: &str, transposed: bool) -> Result<Tensor<D>> {
        let dims = t.dims();
        let mut shape = dims.to_vec();
        if transposed {
            shape.reverse();
        }
        if let Some(v) = self.take(key, &shape)? {
            let x = Tensor::<D>::from_data(TensorData::new(v, shape), &t.device());
            return Ok(if transposed { x.transpose() } else { x });
        }
        let x = if transposed { t.clone().transpose() } else { t.clone() };
        self.put(key, RawTensor::from_f32(&x.into_data().try_to_vec::<f32>().expect("float32 weights"), shape));
        Ok(t)
    }

    /// A parameter stored as `key`.
    pub fn param<const D: usize>(&mut self, p: &mut Param<Tensor<D>>, key: &str) -> Result<()> {
        let t = self.tensor(p.val(), key, false)?;
        *p = Param::from_tensor(t);
        Ok(())
    }

    /// A counter PyTorch keeps and Burn has not: read if present, written as an int64 0.
    fn counter(&mut self, key: &str) -> Result<()> {
        match &mut self.0 {
            Direction::Import { from, used } => {
                let t = from.get(key).ok_or_else(|| bad(key, "missing (expected an int64 scalar)"))?;
                if !t.shape.is_empty() {
                    return Err(bad(key, format!("expected shape [], found {:?}", t.shape)));
                }
                used.insert(key.to_string());
            }
            Direction::Export { to } => {
                to.insert(
                    key.to_string(),
                    RawTensor { dtype: "I64".into(), shape: vec![], bytes: 0i64.to_le_bytes().to_vec() },
                );
            }
        }
        Ok(())
    }

    /// `nn.Embedding`: `{key}` is its `weight [rows, dim]`.
    pub fn embedding(&mut self, e: &mut Embedding, key: &str) -> Result<()> {
        self.param(&mut e.weight, key)
    }

    /// `nn.Linear`: `{prefix}.weight [out, in]` and, where the layer has one, `{prefix}.bias`.
    pub fn linear(&mut self, l: &mut Linear, prefix: &str) -> Result<()> {
        let t = self.tensor(l.weight.val(), &format!("{prefix}.weight"), true)?;
        l.weight = Param::from_tensor(t);
        if let Some(b) = &mut l.bias {
            self.param(b, &format!("{prefix}.bias"))?;
        }
        Ok(())
    }

    /// `nn.BatchNorm1d/2d`: weight, bias, running mean and variance, `num_batches_tracked`.
    pub fn batch_norm(&mut self, bn: &mut BatchNorm, prefix: &str) -> Result<()> {
        self.param(&mut bn.gamma, &format!("{prefix}.weight"))?;
        self.param(&mut bn.beta, &format!("{prefix}.bias"))?;
        let mut running = |s: &mut RunningState<Tensor<1>>, name: &str| -> Result<()> {
            let t = self.tensor(s.value(), &format!("{prefix}.{name}"), false)?;
            *s = RunningState::new(t);
            Ok(())
        };
        running(&mut bn.running_mean, "running_mean")?;
        running(&mut bn.running_var, "running_var")?;
        self.counter(&format!("{prefix}.num_batches_tracked"))
    }

    /// `nn.LayerNorm`: weight and bias.
    pub fn layer_norm(&mut self, ln: &mut LayerNorm, prefix: &str) -> Result<()> {
        self.param(&mut ln.gamma, &format!("{prefix}.weight"))?;
        match &mut ln.beta {
            Some(b) => self.param(b, &format!("{prefix}.bias")),
            None => Err(bad(&format!("{prefix}.bias"), "the layer has no bias")),
        }
    }

    /// `nn.MultiheadAttention`: the q, k, v projections stacked in `in_proj_weight [3d, d]` and
    /// `in_proj_bias [3d]`, then `out_proj`.
    pub fn multi_head_attention(&mut self, m: &mut MultiHeadAttention, prefix: &str) -> Result<()> {
        let parts = [&mut m.query, &mut m.key, &mut m.value];
        let d = parts[0].weight.val().dims()[0];
        let (wk, bk) = (format!("{prefix}.in_proj_weight"), format!("{prefix}.in_proj_bias"));
        let weights = Tensor::cat(parts.iter().map(|l| l.weight.val().transpose()).collect(), 0);
        let biases = parts.iter().map(|l| l.bias.as_ref().map(|b| b.val())).collect::<Option<Vec<_>>>();
        let biases = Tensor::cat(biases.ok_or_else(|| bad(&bk, "the projections have no bias"))?, 0);
        let weights = self.tensor(weights, &wk, false)?;
        let biases = self.tensor(biases, &bk, false)?;
        for (k, l) in parts.into_iter().enumerate() {
            l.weight = Param::from_tensor(weights.clone().narrow(0, k * d, d).transpose());
            let b = l.bias.as_mut().expect("checked above");
            *b = Param::from_tensor(biases.clone().narrow(0, k * d, d));
        }
        self.linear(&mut m.output, &format!("{prefix}.out_proj"))
    }
}
