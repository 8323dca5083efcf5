//! State-dict files: tensors by name in the formats PyTorch users have. Read: a sharded
//! safetensors folder with a Hugging Face style `*.safetensors.index.json` (`weight_map`: key
//! -> shard; the parity fixtures), one `.safetensors` file, a PyTorch checkpoint (`.pth`,
//! `.pth.tar`, `.pt`: `torch.save`'s zip format). Safetensors are read by burn-store's
//! [`SafetensorsStore`], checkpoints by its PyTorch reader ([`pytorch`]); both are written here.

pub mod pytorch;

use crate::error::{Error, Result};
use burn::store::{ModuleStore, SafetensorsStore};
use std::collections::BTreeMap;
use std::path::Path;

/// One tensor of a state dict.
#[derive(Debug, Clone, PartialEq)]
pub struct RawTensor {
    /// safetensors dtype name (`F32`, `I64`, `U8`, ...).
    pub dtype: String,
    pub shape: Vec<usize>,
    /// Little-endian element bytes, C order.
    pub bytes: Vec<u8>,
}

impl RawTensor {
    /// A float32 tensor.
    pub fn from_f32(v: &[f32], shape: Vec<usize>) -> RawTensor {
        RawTensor { dtype: "F32".into(), shape, bytes: v.iter().flat_map(|x| x.to_le_bytes()).collect() }
    }

    /// The elements as float32 (`F32` only).
    pub fn f32s(&self) -> Option<Vec<f32>> {
        (self.dtype == "F32")
            .then(|| self.bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect())
    }

    pub fn elements(&self) -> usize {
        self.shape.iter().product()
    }
}

/// Tensors by their PyTorch state-dict names.
pub type StateDict = BTreeMap<String, RawTensor>;

/// The file formats of a state dict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// A folder of safetensors shards with a `*.safetensors.index.json`.
    #[value(skip)]
    Sharded,
    /// One `.safetensors` file.
    Safetensors,
    /// A `torch.save` zip checkpoint (`.pth`, `.pth.tar`, `.pt`).
    Pytorch,
}

impl Format {
    pub fn name(self) -> &'static str {
        match self {
            Format::Sharded => "sharded safetensors",
            Format::Safetensors => "safetensors",
            Format::Pytorch => "PyTorch checkpoint",
        }
    }

    /// The format of `path`: a folder is sharded, a file goes by its first bytes (a zip is a
    /// PyTorch checkpoint; safetensors begin with their header length and `{`).
    pub fn of(path: &Path) -> Result<Format> {
        if path.is_dir() {
            return Ok(Format::Sharded);
        }
        let mut head = [0u8; 9];
        let n = {
            use std::io::Read;
            let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
            f.read(&mut head).map_err(|e| Error::io(path, e))?
        };
        match &head[..n] {
            [b'P', b'K', 3, 4, ..] => Ok(Format::Pytorch),
            [.., b'{'] if n == 9 => Ok(Format::Safetensors),
            _ => Err(invalid(path, "neither a PyTorch checkpoint (zip) nor a safetensors file")),
        }
    }
}

/// A state dict read from a file, and where its tensors were.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub tensors: StateDict,
    pub format: Format,
    /// For a PyTorch checkpoint: the dict key and prefix of its tensors.
    pub checkpoint: pytorch::Checkpoint,
}

fn invalid(path: &Path, msg: impl Into<String>) -> Error {
    Error::Invalid { path: path.into(), msg: msg.into() }
}

/// Every tensor of a state-dict file or sharded folder, by name.
pub fn read(path: &Path) -> Result<Loaded> {
    let format = Format::of(path)?;
    let (tensors, checkpoint) = match format {
        Format::Sharded => (read_sharded(path)?, Default::default()),
        Format::Safetensors => (read_safetensors(path)?, Default::default()),
        Format::Pytorch => pytorch::read(path)?,
    };
    if tensors.is_empty() {
        return Err(invalid(path, "holds no tensors"));
    }
    Ok(Loaded { tensors, format, checkpoint })
}

/// Every tensor of one safetensors file, by name (burn-store's reader).
pub fn read_safetensors(path: &Path) -> Result<StateDict> {
    let mut store = SafetensorsStore::from_file(path);
    let all = store.get_all_tensors().map_err(|e| invalid(path, format!("not a safetensors file: {e}")))?;
    all.iter()
        .map(|(name, t)| {
            let bytes = t.to_bytes().map_err(|e| invalid(path, format!("tensor {name}: {e}")))?;
            let dtype = format!("{:?}", t.dtype).to_uppercase();
            Ok((name.clone(), RawTensor { dtype, shape: t.shape.to_vec(), bytes: bytes.to_vec() }))
        })
        .collect()
}

/// The `*.safetensors.index.json` of a folder of safetensors shards.
pub fn shard_index(dir: &Path) -> Result<std::path::PathBuf> {
    std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.to_string_lossy().ends_with(".safetensors.index.json"))
        .ok_or_else(|| invalid(dir, "a folder of weights needs a *.safetensors.index.json"))
}

/// All tensors of a sharded folder: its `*.safetensors.index.json` maps each key to its shard
/// file, and every listed key must be found in its shard.
pub fn read_sharded(dir: &Path) -> Result<StateDict> {
    let index = shard_index(dir)?;
    let text = std::fs::read_to_string(&index).map_err(|e| Error::io(&index, e))?;
    let idx: serde_json::Value = serde_json::from_str(&text).map_err(|e| invalid(&index, format!("bad index: {e}")))?;
    let map = idx["weight_map"].as_object().ok_or_else(|| invalid(&index, "no weight_map"))?;
    let mut shards: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for (key, file) in map {
        shards.entry(file.as_str().unwrap_or_default()).or_default().push(key);
    }
    let mut out = StateDict::new();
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

/// Write `tensors` as one safetensors file at `path` (in place: the caller renames).
pub fn write_safetensors(path: &Path, tensors: &StateDict, metadata: BTreeMap<String, String>) -> Result<()> {
    use safetensors::tensor::{Dtype, TensorView};
    let views = tensors
        .iter()
        .map(|(name, t)| {
            let dtype = match t.dtype.as_str() {
                "F32" => Dtype::F32,
                "F64" => Dtype::F64,
                "I64" => Dtype::I64,
                "I32" => Dtype::I32,
                "U8" => Dtype::U8,
                other => return Err(Error::Usage(format!("tensor {name}: no safetensors dtype for {other}"))),
            };
            let v = TensorView::new(dtype, t.shape.clone(), &t.bytes)
                .map_err(|e| invalid(path, format!("tensor {name}: {e}")))?;
            Ok((name.clone(), v))
        })
        .collect::<Result<Vec<_>>>()?;
    let meta = (!metadata.is_empty()).then(|| metadata.into_iter().collect());
    // serialised in memory: `serialize_to_file` creates its file readable by the owner only
    let bytes = safetensors::tensor::serialize(views, meta).map_err(|e| invalid(path, format!("writing: {e}")))?;
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}
