//! Database descriptors kept between evaluations: describing a road database is most of an
//! evaluation's time, and evaluating one network several ways (plain, OPAL-Rot, re-ranked) or
//! on several drives of one town describes the same tiles each time. A cache file holds the
//! descriptors of one network (its weights' fingerprint) on one database (its shards' checksums
//! and the sequence filter); anything else is another file.

use crate::error::{Error, Result};
use crate::net::retrieval::Descriptors;
use crate::shards::ShardSet;
use sha2::{Digest, Sha256};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The cache file of the descriptors of `network` (a fingerprint) on the tiles of database `db`
/// in `files` (filtered to sequence `seq`) under `dir`.
pub fn entry(dir: &Path, network: &str, shards: &ShardSet, files: &[PathBuf], db: &str, seq: Option<&str>) -> PathBuf {
    let mut h = Sha256::new();
    h.update(format!("opal-rs descriptor cache 1\n{network}\n{db}\n{seq:?}\n"));
    for f in files {
        let name = f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let sha = shards.manifest.shards.iter().find(|e| e.name == name).map_or("", |e| e.sha256.as_str());
        h.update(format!("{name} {sha}\n"));
    }
    dir.join(format!("{:x}.f32", h.finalize()))
}

/// The descriptors in `path`, when it exists and holds `rows` of them.
pub fn read(path: &Path, rows: usize) -> Result<Option<Descriptors>> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(Error::io(path, e)),
    };
    let bad = |msg: String| Error::Invalid { path: path.into(), msg };
    let header = bytes.get(..8).ok_or_else(|| bad("shorter than its header".into()))?;
    let (dim, n) = (
        u32::from_le_bytes(header[..4].try_into().unwrap()) as usize,
        u32::from_le_bytes(header[4..].try_into().unwrap()) as usize,
    );
    if n != rows || bytes.len() != 8 + 4 * dim * n {
        return Err(bad(format!(
            "{n} descriptors of {dim} in {} bytes where the database has {rows} tiles: delete the file",
            bytes.len()
        )));
    }
    let values = bytes[8..].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
    Ok(Some(Descriptors { dim, values }))
}

/// Keep `desc` in `path` (written to a temporary file, then renamed).
pub fn write(path: &Path, desc: &Descriptors) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    crate::util::output::write_atomic(path, |w| {
        w.write_all(&(desc.dim as u32).to_le_bytes())?;
        w.write_all(&(desc.len() as u32).to_le_bytes())?;
        desc.values.iter().try_for_each(|v| w.write_all(&v.to_le_bytes()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptors_come_back_bit_for_bit_and_a_wrong_size_is_an_error() {
        let dir = std::env::temp_dir().join(format!("opal-cache-{}", std::process::id()));
        let path = dir.join("x.f32");
        assert!(read(&path, 2).unwrap().is_none(), "no file, no descriptors");
        let d = Descriptors { dim: 3, values: vec![1.0, -2.5, f32::MIN_POSITIVE, 0.0, 7.0, 1e-30] };
        write(&path, &d).unwrap();
        assert_eq!(read(&path, 2).unwrap().unwrap(), d);
        let e = read(&path, 3).unwrap_err().to_string();
        assert!(e.contains("x.f32") && e.contains("3 tiles"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
