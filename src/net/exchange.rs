//! Checkpoints in and out for PyTorch users. In: a reference state dict in any format of
//! [`weights`] (the published checkpoint, the parity shards) into the reference configuration,
//! the reference's unused keys skipped and counted. Out: a network as a safetensors file or a
//! PyTorch checkpoint, under the reference's names and layouts where it has the reference's
//! architecture (loadable by the reference's `load_state_dict(strict=False)`), else under its
//! own Burn names with its configuration beside the file (`NAME.config.json`), which
//! [`load_own`] reads back.

use crate::error::{Error, Result};
use crate::net::model::{Opal, OpalConfig};
use crate::net::weights::pytorch::{self, Checkpoint, Record};
use crate::net::weights::{self, Format, RawTensor, StateDict};
use burn::prelude::*;
use burn::store::{BurnToPyTorchAdapter, ModuleSnapshot, PytorchStore, SafetensorsStore};
use std::path::{Path, PathBuf};

fn invalid(path: &Path, msg: impl Into<String>) -> Error {
    Error::Invalid { path: path.into(), msg: msg.into() }
}

/// A reference network read from a state-dict file.
#[derive(Debug)]
pub struct Imported {
    pub model: Opal,
    pub format: Format,
    pub checkpoint: Checkpoint,
    /// Tensors the network took.
    pub used: usize,
    /// Tensors of the file the network does not have (the reference's dead modules), by name.
    pub skipped: Vec<String>,
}

/// The reference configuration with the weights of the state dict at `path` (any format of
/// [`weights::read`]). A missing key or a shape mismatch is an error naming the key and both
/// shapes; a file with none of the reference's tensors is refused as another architecture.
pub fn import_reference(path: &Path, device: &Device) -> Result<Imported> {
    let loaded = weights::read(path)?;
    let w = &loaded.tensors;
    let (model, used) = Opal::import_reference(w, device).map_err(|e| {
        let reference = |k: &String| {
            ["pc_encoder.", "map_encoder.map_encoder.", "map_encoder.BEV_model."].iter().any(|p| k.starts_with(p))
        };
        if w.keys().any(reference) {
            return invalid(path, format!("not the reference's state dict: {e}"));
        }
        let example = w.keys().next().cloned().unwrap_or_default();
        invalid(
            path,
            format!(
                "a checkpoint of another architecture: none of its {} tensors (such as {example}) has a reference \
                 name; a network exported from this project under its own names loads with --model",
                w.len()
            ),
        )
    })?;
    let skipped = w.keys().filter(|k| !used.contains(*k)).cloned().collect();
    Ok(Imported { model, format: loaded.format, checkpoint: loaded.checkpoint, used: used.len(), skipped })
}

/// The names a network is exported under.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Names {
    /// The reference's state-dict names and layouts.
    Reference,
    /// The Burn module paths of this project, the configuration beside the file.
    Own,
}

/// What [`export`] wrote.
#[derive(Debug, Clone)]
pub struct Exported {
    pub names: Names,
    pub tensors: usize,
    /// Float32 values written (parameters and BatchNorm statistics).
    pub values: usize,
    /// The configuration file written beside an export under own names.
    pub config: Option<PathBuf>,
}

/// The configuration file beside an export under own names: `NAME.config.json` for
/// `NAME.safetensors`, `NAME.pth.tar`, ...
pub fn config_path(file: &Path) -> PathBuf {
    let name = file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let stem = name.split('.').next().filter(|s| !s.is_empty()).unwrap_or("model");
    file.with_file_name(format!("{stem}.config.json"))
}

/// The identity of a network: sha256 (hex) over every tensor under its own names (name, dtype,
/// shape, bytes, in name order) and the settings that change its descriptors without a tensor
/// (grid, visibility input, points kept). The same network read from a checkpoint folder or from
/// its export has the same identity.
pub fn fingerprint(model: &Opal) -> Result<String> {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    for (name, t) in own_state_dict(model, false)? {
        h.update(format!("{name} {} {:?} {}\n", t.dtype, t.shape, t.bytes.len()));
        h.update(&t.bytes);
    }
    let settings = (model.rings, model.sectors, model.visibility, model.max_points_per_voxel, model.points_per_scan);
    h.update(format!("{settings:?}"));
    Ok(format!("{:x}", h.finalize()))
}

/// The tensors of `model` under its own Burn names, in PyTorch's layouts where `pytorch`.
fn own_state_dict(model: &Opal, pytorch: bool) -> Result<StateDict> {
    let adapter = pytorch.then(|| Box::new(BurnToPyTorchAdapter) as Box<dyn burn::store::ModuleAdapter>);
    model
        .collect(None, adapter, true)
        .into_iter()
        .map(|t| {
            let bytes = t.to_bytes().map_err(|e| Error::Usage(format!("tensor {}: {e}", t.name)))?;
            let dtype = format!("{:?}", t.dtype).to_uppercase();
            Ok((t.name.clone(), RawTensor { dtype, shape: t.shape.to_vec(), bytes: bytes.to_vec() }))
        })
        .collect()
}

/// Write `model` (of configuration `config`) to `out` in `format` (a temporary file, then
/// renamed): under the reference's names where `config` is the reference architecture.
pub fn export(model: &Opal, config: &OpalConfig, format: Format, out: &Path, record: Record) -> Result<Exported> {
    let names = if config.is_reference() { Names::Reference } else { Names::Own };
    let tensors = match names {
        Names::Reference => model.to_reference()?,
        Names::Own => own_state_dict(model, format == Format::Pytorch)?,
    };
    let values = tensors.values().filter(|t| t.dtype == "F32").map(RawTensor::elements).sum();
    let tmp = crate::util::output::temp_name(out);
    let written = match format {
        Format::Pytorch => pytorch::write(&tmp, &tensors, record),
        Format::Safetensors => {
            let meta = [("format".to_string(), "pt".to_string())].into_iter().collect();
            weights::write_safetensors(&tmp, &tensors, meta)
        }
        Format::Sharded => Err(Error::Usage("export writes one file: safetensors or pytorch".into())),
    };
    let config_file = (names == Names::Own).then(|| config_path(out));
    let done = written.and_then(|()| {
        if let Some(c) = &config_file {
            let text = serde_json::to_string_pretty(config).expect("serialisable") + "\n";
            crate::util::output::write_atomic(c, |f| std::io::Write::write_all(f, text.as_bytes()))?;
        }
        std::fs::rename(&tmp, out).map_err(|e| Error::io(out, e))
    });
    if done.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    done?;
    Ok(Exported { names, tensors: tensors.len(), values, config: config_file })
}

/// A network exported under its own names: `file` (safetensors or a PyTorch checkpoint) and
/// the configuration beside it ([`config_path`]).
pub fn load_own(file: &Path, device: &Device) -> Result<(OpalConfig, Opal)> {
    let cfg_path = config_path(file);
    let text = std::fs::read_to_string(&cfg_path).map_err(|e| Error::io(&cfg_path, e))?;
    let config: OpalConfig =
        serde_json::from_str(&text).map_err(|e| invalid(&cfg_path, format!("not a network configuration: {e}")))?;
    let mut model = config.init(device).map_err(|e| e.in_file(&cfg_path))?;
    let result = match Format::of(file)? {
        Format::Pytorch => {
            let mut store =
                PytorchStore::from_file(file).with_top_level_key("model_state_dict").skip_enum_variants(true);
            model.load_from(&mut store).map_err(|e| e.to_string())
        }
        _ => {
            let mut store = SafetensorsStore::from_file(file).skip_enum_variants(true);
            model.load_from(&mut store).map_err(|e| e.to_string())
        }
    };
    result.map_err(|e| invalid(file, format!("does not fit {}: {e}", cfg_path.display())))?;
    Ok((config, model))
}
