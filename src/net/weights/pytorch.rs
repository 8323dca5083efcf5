//! PyTorch checkpoints (`torch.save`'s zip format, PyTorch 1.6 and later): read with
//! burn-store's reader (`pytorch-reader`); written here, as burn-store does not write them.
//!
//! A written file holds the reference's checkpoint dict `{epoch, step, model_state_dict,
//! val_loss}` (no optimiser state): `torch.load(path, weights_only=True)["model_state_dict"]`
//! is a state dict of contiguous CPU tensors. The archive: `<name>/data.pkl` (a protocol 2
//! pickle that rebuilds each tensor with `torch._utils._rebuild_tensor_v2` from a persistent
//! storage id), `<name>/data/<i>` (each tensor's little-endian bytes, 64-byte aligned),
//! `<name>/byteorder` and `<name>/version`, every entry stored uncompressed.

use super::{RawTensor, StateDict};
use crate::error::{Error, Result};
use burn::store::pytorch_reader::PytorchReader;
use std::io::Write;
use std::path::Path;

/// Where the tensors of a checkpoint dict may be, in the order tried.
pub const STATE_DICT_KEYS: [&str; 2] = ["model_state_dict", "state_dict"];
/// DataParallel's prefix on every key.
pub const DATA_PARALLEL_PREFIX: &str = "module.";

/// What a checkpoint file held besides its tensors.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Checkpoint {
    /// The key of the checkpoint dict the tensors came from (`None`: a bare state dict).
    pub state_dict_key: Option<String>,
    /// Keys had DataParallel's `module.` prefix (removed).
    pub data_parallel: bool,
}

fn invalid(path: &Path, msg: impl Into<String>) -> Error {
    Error::Invalid { path: path.into(), msg: msg.into() }
}

/// The tensors of a PyTorch checkpoint: `model_state_dict` or `state_dict` of a checkpoint
/// dict, else the file's own state dict; DataParallel's `module.` prefix removed.
pub fn read(path: &Path) -> Result<(StateDict, Checkpoint)> {
    let mut found = None;
    for key in STATE_DICT_KEYS {
        if let Ok(r) = PytorchReader::with_top_level_key(path, key) {
            found = Some((r, Some(key.to_string())));
            break;
        }
    }
    let (reader, state_dict_key) = match found {
        Some(f) => f,
        None => (PytorchReader::new(path).map_err(|e| invalid(path, format!("not a PyTorch checkpoint: {e}")))?, None),
    };
    let tensors = reader.into_tensors();
    let data_parallel = !tensors.is_empty() && tensors.keys().all(|k| k.starts_with(DATA_PARALLEL_PREFIX));
    let mut out = StateDict::new();
    for (name, t) in tensors {
        let bytes = t.read().map_err(|e| invalid(path, format!("tensor {name}: {e}")))?;
        let dtype = format!("{:?}", t.dtype()).to_uppercase();
        let key = if data_parallel { name[DATA_PARALLEL_PREFIX.len()..].to_string() } else { name };
        out.insert(key, RawTensor { dtype, shape: t.shape().to_vec(), bytes });
    }
    Ok((out, Checkpoint { state_dict_key, data_parallel }))
}

/// The scalars of a written checkpoint dict beside its `model_state_dict`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Record {
    pub epoch: i64,
    pub step: i64,
    pub val_loss: f64,
}

/// Protocol 2 pickle opcodes used by [`write`].
mod op {
    pub const PROTO: u8 = 0x80;
    pub const STOP: u8 = b'.';
    pub const MARK: u8 = b'(';
    pub const EMPTY_DICT: u8 = b'}';
    pub const EMPTY_TUPLE: u8 = b')';
    pub const SETITEMS: u8 = b'u';
    pub const TUPLE: u8 = b't';
    pub const GLOBAL: u8 = b'c';
    pub const REDUCE: u8 = b'R';
    pub const BINPERSID: u8 = b'Q';
    pub const BINUNICODE: u8 = b'X';
    pub const LONG1: u8 = 0x8a;
    pub const BINFLOAT: u8 = b'G';
    pub const NEWFALSE: u8 = 0x89;
}

struct Pickle(Vec<u8>);

impl Pickle {
    fn op(&mut self, o: u8) -> &mut Self {
        self.0.push(o);
        self
    }
    fn str(&mut self, s: &str) -> &mut Self {
        self.0.push(op::BINUNICODE);
        self.0.extend((s.len() as u32).to_le_bytes());
        self.0.extend(s.as_bytes());
        self
    }
    fn int(&mut self, v: i64) -> &mut Self {
        // LONG1: a little-endian two's-complement integer of 8 bytes (any i64)
        self.0.extend([op::LONG1, 8]);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn float(&mut self, v: f64) -> &mut Self {
        self.0.push(op::BINFLOAT);
        self.0.extend(v.to_be_bytes());
        self
    }
    fn global(&mut self, module: &str, name: &str) -> &mut Self {
        self.0.push(op::GLOBAL);
        self.0.extend(format!("{module}\n{name}\n").as_bytes());
        self
    }
    fn ints(&mut self, v: impl IntoIterator<Item = usize>) -> &mut Self {
        self.op(op::MARK);
        for x in v {
            self.int(x as i64);
        }
        self.op(op::TUPLE)
    }
    fn ordered_dict(&mut self) -> &mut Self {
        self.global("collections", "OrderedDict").op(op::EMPTY_TUPLE).op(op::REDUCE)
    }
    /// `_rebuild_tensor_v2(storage, 0, shape, stride, False, OrderedDict())` of storage `key`.
    fn tensor(&mut self, key: &str, t: &RawTensor) -> Result<&mut Self> {
        let storage = match t.dtype.as_str() {
            "F32" => "FloatStorage",
            "F64" => "DoubleStorage",
            "I64" => "LongStorage",
            "I32" => "IntStorage",
            "U8" => "ByteStorage",
            other => return Err(Error::Usage(format!("no PyTorch storage for dtype {other}"))),
        };
        let mut stride = vec![1usize; t.shape.len()];
        for i in (0..t.shape.len().saturating_sub(1)).rev() {
            stride[i] = stride[i + 1] * t.shape[i + 1];
        }
        let numel: usize = t.shape.iter().product();
        self.global("torch._utils", "_rebuild_tensor_v2").op(op::MARK);
        self.op(op::MARK).str("storage").global("torch", storage).str(key).str("cpu").int(numel as i64);
        self.op(op::TUPLE).op(op::BINPERSID);
        self.int(0).ints(t.shape.iter().copied()).ints(stride).op(op::NEWFALSE).ordered_dict();
        Ok(self.op(op::TUPLE).op(op::REDUCE))
    }
}

/// Alignment of each tensor's bytes in the archive (as `torch.save`, for memory mapping).
const ALIGNMENT: u16 = 64;

/// Write `tensors` as a PyTorch checkpoint dict at `path` (in place: the caller renames).
pub fn write(path: &Path, tensors: &StateDict, record: Record) -> Result<()> {
    let io = |e: std::io::Error| Error::io(path, e);
    let zerr = |e: zip::result::ZipError| invalid(path, format!("writing the archive: {e}"));
    let mut p = Pickle(Vec::new());
    p.op(op::PROTO).op(2).op(op::EMPTY_DICT).op(op::MARK);
    p.str("epoch").int(record.epoch).str("step").int(record.step).str("model_state_dict").ordered_dict();
    p.op(op::MARK);
    for (i, (name, t)) in tensors.iter().enumerate() {
        p.str(name).tensor(&i.to_string(), t)?;
    }
    p.op(op::SETITEMS).str("val_loss").float(record.val_loss).op(op::SETITEMS).op(op::STOP);
    let stem = path.file_name().and_then(|n| n.to_str()).and_then(|n| n.split('.').next()).unwrap_or("archive");
    let stem = if stem.is_empty() { "archive" } else { stem };
    let file = std::fs::File::create(path).map_err(io)?;
    let mut zip = zip::ZipWriter::new(std::io::BufWriter::new(file));
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .last_modified_time(zip::DateTime::default())
        .large_file(true);
    let mut entry = |name: String, bytes: &[u8], align: bool| -> Result<()> {
        let o = if align { opts.with_alignment(ALIGNMENT) } else { opts };
        zip.start_file(format!("{stem}/{name}"), o).map_err(zerr)?;
        zip.write_all(bytes).map_err(io)
    };
    entry("data.pkl".into(), &p.0, false)?;
    entry("byteorder".into(), b"little", false)?;
    for (i, t) in tensors.values().enumerate() {
        entry(format!("data/{i}"), &t.bytes, true)?;
    }
    entry("version".into(), b"3\n", false)?;
    let mut w = zip.finish().map_err(zerr)?;
    w.flush().map_err(io)
}

/// The scalars of a checkpoint dict (`epoch`, `step`, `val_loss`, ...), by key, as text; empty
/// for a bare state dict.
pub fn scalars(path: &Path) -> Result<Vec<(String, String)>> {
    use burn::store::pytorch_reader::PickleValue as V;
    let root = PytorchReader::read_pickle_data(path, None)
        .map_err(|e| invalid(path, format!("not a PyTorch checkpoint: {e}")))?;
    let V::Dict(d) = root else { return Ok(Vec::new()) };
    let mut out: Vec<(String, String)> = d
        .into_iter()
        .filter_map(|(k, v)| match v {
            V::Int(i) => Some((k, i.to_string())),
            V::Float(f) => Some((k, f.to_string())),
            V::Bool(b) => Some((k, b.to_string())),
            V::String(s) => Some((k, s)),
            _ => None,
        })
        .collect();
    out.sort();
    Ok(out)
}
