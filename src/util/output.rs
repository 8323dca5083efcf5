//! Writing output files: atomically (a temporary name in the same folder, then a rename), so no
//! partial file is ever left under the final name, and PNG encoding.

use crate::error::{Error, Result};
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The temporary name used while `path` (a file or a folder) is written: `.NAME.tmp-PID` beside
/// it, so a rename puts it in place and a stale one is recognised by its `.tmp-`.
pub fn temp_name(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

/// Remove the temporary files ([`temp_name`]) an interrupted run left in `dir`.
pub fn remove_stale_temporaries(dir: &Path) -> Result<()> {
    for e in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?.flatten() {
        if e.file_name().to_string_lossy().contains(".tmp-") {
            let _ = std::fs::remove_file(e.path());
        }
    }
    Ok(())
}

/// Write `path` through `write`, atomically: on any error the temporary file is removed and
/// `path` is untouched.
pub fn write_atomic(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>) -> Result<()> {
    let tmp = temp_name(path);
    let result = (|| {
        let mut w = BufWriter::new(File::create(&tmp)?);
        write(&mut w)?;
        let f = w.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// Encode an 8-bit RGB (interleaved, row-major) image as PNG bytes.
pub fn encode_rgb_png(width: usize, height: usize, rgb: &[u8]) -> std::io::Result<Vec<u8>> {
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub)
        .write_image(rgb, width as u32, height as u32, ExtendedColorType::Rgb8)
        .map_err(std::io::Error::other)?;
    Ok(out)
}

/// Write an 8-bit RGB image as a PNG file, atomically.
pub fn write_rgb_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    let png = encode_rgb_png(width, height, rgb).map_err(|e| Error::io(path, e))?;
    write_atomic(path, |w| w.write_all(&png))
}

/// Interleave a `[3, H, W]` planar raster into `H x W x 3`.
pub fn chw_to_hwc(chw: &[u8], width: usize, height: usize) -> Vec<u8> {
    let plane = width * height;
    let mut out = vec![0u8; 3 * plane];
    for (i, px) in out.chunks_exact_mut(3).enumerate() {
        px[0] = chw[i];
        px[1] = chw[plane + i];
        px[2] = chw[2 * plane + i];
    }
    out
}

/// Read a PNG as 8-bit RGB (`H x W x 3`), with its width and height.
pub fn read_rgb_png(path: &Path) -> Result<(usize, usize, Vec<u8>)> {
    let img = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?
        .decode()
        .map_err(|e| Error::Image { path: path.into(), msg: e.to_string() })?
        .to_rgb8();
    Ok((img.width() as usize, img.height() as usize, img.into_raw()))
}

/// Read `DIR/manifest.json` as `T`, requiring `version(&m) == expected`.
pub fn read_manifest<T: serde::de::DeserializeOwned>(
    dir: &Path,
    version: impl Fn(&T) -> u32,
    expected: u32,
) -> Result<T> {
    read_versioned_json(&dir.join("manifest.json"), version, expected)
}

/// Read the JSON file `path` as `T`, requiring `version(&m) == expected`.
pub fn read_versioned_json<T: serde::de::DeserializeOwned>(
    path: &Path,
    version: impl Fn(&T) -> u32,
    expected: u32,
) -> Result<T> {
    let path = path.to_path_buf();
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let m: T = serde_json::from_str(&text)
        .map_err(|e| Error::Invalid { path: path.clone(), msg: format!("bad manifest: {e}") })?;
    let v = version(&m);
    if v != expected {
        return Err(Error::Invalid { path, msg: format!("schema version {v} (this tool reads version {expected})") });
    }
    Ok(m)
}
