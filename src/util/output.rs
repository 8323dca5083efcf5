//! Writing output files: atomically (a temporary name in the same folder, then a rename), so no
//! partial file is ever left under the final name, and PNG encoding.

use crate::error::{Error, Result};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The temporary name used while `path` (a file or a folder) is written: `.NAME.tmp-PID` beside
/// it, so a rename puts it in place and a stale one is recognised by its `.tmp-`.
pub fn temp_name(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

/// The process that wrote a temporary (`.NAME.tmp-PID`, or `.NAME.old-PID` of a folder being
/// replaced), from its name.
fn temporary_owner(name: &str) -> Option<u32> {
    let (_, pid) = name.rsplit_once(".tmp-").or_else(|| name.rsplit_once(".old-"))?;
    name.starts_with('.').then_some(())?;
    pid.parse().ok()
}

/// Remove the temporaries (files or folders, [`temp_name`]) that runs no longer alive left in
/// `dir`; a live process's are its own business. Returns how many were removed.
pub fn remove_stale_temporaries(dir: &Path) -> Result<usize> {
    let mut removed = 0;
    for e in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?.flatten() {
        let Some(pid) = temporary_owner(&e.file_name().to_string_lossy()) else { continue };
        if !crate::util::lock::process_alive(pid) {
            let p = e.path();
            let gone = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
            removed += gone.is_ok() as usize;
        }
    }
    Ok(removed)
}

/// `path` made absolute with its links resolved, as far as it exists (a missing tail is kept as
/// given), so that two spellings of one file compare equal.
fn resolved(path: &Path) -> PathBuf {
    if let Ok(p) = std::fs::canonicalize(path) {
        return p;
    }
    match (path.parent(), path.file_name()) {
        (Some(parent), Some(name)) => {
            resolved(if parent.as_os_str().is_empty() { Path::new(".") } else { parent }).join(name)
        }
        _ => path.to_path_buf(),
    }
}

/// Refuse an output that is one of the inputs or lies inside an input folder: writing it would
/// destroy what the command reads.
pub fn refuse_output_over_inputs(output: &Path, inputs: &[&Path]) -> Result<()> {
    let out = resolved(output);
    for input in inputs {
        let inp = resolved(input);
        if out == inp || (inp.is_dir() && out.starts_with(&inp)) {
            return Err(Error::Usage(format!(
                "the output {} would overwrite the input {}: choose another output",
                output.display(),
                input.display()
            )));
        }
    }
    Ok(())
}

/// Write the files of a folder all or nothing: `write` fills a staging folder beside `out`
/// (`.NAME.tmp-PID`), whose files are then renamed into `out` (renames take no space, so a full
/// disk fails the writing, never the moves). On any error the staging folder is removed and `out`
/// is as it was.
pub fn write_folder_atomic(out: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let staging = temp_name(out);
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    let _ = std::fs::remove_dir_all(&staging);
    let result = std::fs::create_dir(&staging)
        .map_err(|e| Error::io(&staging, e))
        .and_then(|()| write(&staging))
        .and_then(|()| {
            std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
            for e in std::fs::read_dir(&staging).map_err(|e| Error::io(&staging, e))? {
                let e = e.map_err(|e| Error::io(&staging, e))?;
                let to = out.join(e.file_name());
                std::fs::rename(e.path(), &to).map_err(|err| Error::io(&to, err))?;
            }
            Ok(())
        });
    let _ = std::fs::remove_dir_all(&staging);
    // an error in the staging folder names the output the user asked for
    result.map_err(|e| match e {
        Error::Io { path, err } if path.starts_with(&staging) => {
            Error::Io { path: out.join(path.strip_prefix(&staging).unwrap_or(&path)), err }
        }
        e => e,
    })
}

/// Write several files all or nothing: each to its temporary name, then every one renamed into
/// place; on any error the temporaries are removed and no file is replaced.
pub fn write_files_atomic(files: &[(&Path, &[u8])]) -> Result<()> {
    let temps: Vec<PathBuf> = files.iter().map(|(p, _)| temp_name(p)).collect();
    // errors name the file asked for, not its temporary name
    let written = files.iter().zip(&temps).try_for_each(|((path, bytes), tmp)| {
        let mut f = File::create(tmp).map_err(|e| Error::io(*path, e))?;
        f.write_all(bytes).and_then(|()| f.sync_all()).map_err(|e| Error::io(*path, e))
    });
    let result = written.and_then(|()| {
        files.iter().zip(&temps).try_for_each(|((p, _), tmp)| std::fs::rename(tmp, p).map_err(|e| Error::io(p, e)))
    });
    if result.is_err() {
        temps.iter().for_each(|t| drop(std::fs::remove_file(t)));
    }
    result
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

/// An 8-bit RGB image as PNG bytes (fast deflate, Sub filter), its rows of `3 * width` bytes
/// written by `row(y, buffer)` one at a time: no whole copy of a picture in another layout.
fn encode_png(width: usize, height: usize, mut row: impl FnMut(usize, &mut [u8])) -> std::io::Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, width as u32, height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    encoder.set_filter(png::Filter::Sub);
    let mut writer = encoder.write_header().map_err(std::io::Error::other)?;
    let mut stream = writer.stream_writer_with_size(1 << 20).map_err(std::io::Error::other)?;
    let mut buffer = vec![0u8; 3 * width];
    for y in 0..height {
        row(y, &mut buffer);
        stream.write_all(&buffer)?;
    }
    stream.finish().map_err(std::io::Error::other)?;
    drop(writer);
    Ok(out)
}

/// Encode an 8-bit RGB (interleaved, row-major) image as PNG bytes.
pub fn encode_rgb_png(width: usize, height: usize, rgb: &[u8]) -> std::io::Result<Vec<u8>> {
    if rgb.len() != 3 * width * height {
        return Err(std::io::Error::other(format!("{} bytes for a {width} x {height} RGB image", rgb.len())));
    }
    encode_png(width, height, |y, row| row.copy_from_slice(&rgb[3 * width * y..3 * width * (y + 1)]))
}

/// Write an 8-bit RGB image as a PNG file, atomically.
pub fn write_rgb_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    let png = encode_rgb_png(width, height, rgb).map_err(|e| Error::io(path, e))?;
    write_atomic(path, |w| w.write_all(&png))
}

/// A `[3, H, W]` planar raster as an 8-bit RGB PNG, each row interleaved as it is written (a
/// 2000 x 2000 mosaic spent 6 ms and 12 MB of fresh pages on a whole interleaved copy).
pub fn encode_planar_png(width: usize, height: usize, chw: &[u8]) -> std::io::Result<Vec<u8>> {
    let plane = width * height;
    if chw.len() != 3 * plane {
        return Err(std::io::Error::other(format!("{} bytes for a 3 x {height} x {width} raster", chw.len())));
    }
    encode_png(width, height, |y, row| {
        let at = y * width;
        for (x, px) in row.chunks_exact_mut(3).enumerate() {
            px[0] = chw[at + x];
            px[1] = chw[plane + at + x];
            px[2] = chw[2 * plane + at + x];
        }
    })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temporaries_of_dead_processes_are_removed_and_a_live_ones_kept() {
        let dir = std::env::temp_dir().join(format!("opal-stale-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join(".epoch-0001.tmp-4000000000")).unwrap();
        std::fs::write(dir.join(".epoch-0001.tmp-4000000000/model.bpk"), b"x").unwrap();
        std::fs::write(dir.join(".tiles.parquet.tmp-4000000001"), b"x").unwrap();
        std::fs::create_dir_all(dir.join(".epoch-0002.old-4000000002")).unwrap();
        let mine = temp_name(&dir.join("tiles.parquet"));
        std::fs::write(&mine, b"x").unwrap();
        std::fs::write(dir.join("tiles.parquet"), b"x").unwrap();
        std::fs::write(dir.join(".hidden.tmp-notapid"), b"x").unwrap();
        assert_eq!(remove_stale_temporaries(&dir).unwrap(), 3);
        let mut left: Vec<String> =
            std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        left.sort();
        let mut want = vec![
            ".hidden.tmp-notapid".to_string(),
            mine.file_name().unwrap().to_string_lossy().into(),
            "tiles.parquet".into(),
        ];
        want.sort();
        assert_eq!(left, want);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
