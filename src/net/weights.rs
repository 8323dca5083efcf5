//! The reference network's weights: sharded safetensors files with a Hugging Face style
//! `*.safetensors.index.json` (`weight_map`: state-dict key -> shard file), read by the
//! reference's state-dict names (`opal-reference/model_parity/`).

use crate::error::{Error, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// One tensor of a safetensors file.
#[derive(Debug, Clone, PartialEq)]
pub struct RawTensor {
    /// safetensors dtype name (`F32`, `I64`, `U8`, ...).
    pub dtype: String,
    pub shape: Vec<usize>,
    /// Little-endian element bytes, C order.
    pub bytes: Vec<u8>,
}

impl RawTensor {
    /// The elements as float32 (`F32` only).
    pub fn f32s(&self) -> Option<Vec<f32>> {
        (self.dtype == "F32")
            .then(|| self.bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect())
    }
}

fn invalid(path: &Path, msg: impl Into<String>) -> Error {
    Error::Invalid { path: path.into(), msg: msg.into() }
}

/// Every tensor of one safetensors file, by name.
pub fn read_safetensors(path: &Path) -> Result<BTreeMap<String, RawTensor>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if bytes.len() < 8 {
        return Err(invalid(path, "too short for a safetensors header"));
    }
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = bytes.get(8..8 + n).ok_or_else(|| invalid(path, format!("header of {n} bytes runs past the end")))?;
    let header: serde_json::Value =
        serde_json::from_slice(header).map_err(|e| invalid(path, format!("bad safetensors header: {e}")))?;
    let data = &bytes[8 + n..];
    let mut out = BTreeMap::new();
    for (name, t) in header.as_object().ok_or_else(|| invalid(path, "the header is not an object"))? {
        if name == "__metadata__" {
            continue;
        }
        let field = |k: &str| t.get(k).ok_or_else(|| invalid(path, format!("tensor {name}: no {k}")));
        let dtype = field("dtype")?.as_str().unwrap_or_default().to_string();
        let shape: Vec<usize> =
            field("shape")?.as_array().into_iter().flatten().filter_map(|v| v.as_u64()).map(|v| v as usize).collect();
        let off: Vec<usize> = field("data_offsets")?
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|v| v.as_u64())
            .map(|v| v as usize)
            .collect();
        let (start, end) = match off[..] {
            [s, e] if s <= e && e <= data.len() => (s, e),
            _ => return Err(invalid(path, format!("tensor {name}: data offsets {off:?} outside the file"))),
        };
        let width = match dtype.as_str() {
            "F64" | "I64" | "U64" => 8,
            "F32" | "I32" | "U32" => 4,
            "F16" | "BF16" | "I16" | "U16" => 2,
            "U8" | "I8" | "BOOL" => 1,
            other => return Err(invalid(path, format!("tensor {name}: unsupported dtype {other}"))),
        };
        if shape.iter().product::<usize>() * width != end - start {
            return Err(invalid(path, format!("tensor {name}: {} bytes for shape {shape:?} of {dtype}", end - start)));
        }
        out.insert(name.clone(), RawTensor { dtype, shape, bytes: data[start..end].to_vec() });
    }
    Ok(out)
}

/// All tensors of a sharded checkpoint, by state-dict key: `dir/<index>` maps each key to its
/// shard file, and every listed key must be found in its shard.
pub fn read_sharded(dir: &Path, index: &str) -> Result<BTreeMap<String, RawTensor>> {
    let path = dir.join(index);
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let idx: serde_json::Value = serde_json::from_str(&text).map_err(|e| invalid(&path, format!("bad index: {e}")))?;
    let map = idx["weight_map"].as_object().ok_or_else(|| invalid(&path, "no weight_map"))?;
    let mut shards: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for (key, file) in map {
        shards.entry(file.as_str().unwrap_or_default()).or_default().push(key);
    }
    let mut out = BTreeMap::new();
    for (file, keys) in shards {
        let shard_path = dir.join(file);
        let mut tensors = read_safetensors(&shard_path)?;
        for key in keys {
            let t = tensors
                .remove(key)
                .ok_or_else(|| invalid(&shard_path, format!("no tensor {key} (the index lists it here)")))?;
            out.insert(key.to_string(), t);
        }
    }
    Ok(out)
}
