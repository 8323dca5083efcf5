//! The stores of an index's descriptors: the float32 rows of `descriptors.f32`, read a row at
//! a time for re-ranking, and the compact codes with their projection (Parquet).

use super::compact::{Coder, Codes};
use super::format::{write_hashed, FileEntry, COMPACT_FILE, PROJECTION_FILE};
use crate::error::{Error, Result};
use crate::util::parquet::{self, fixed_size_list};
use ::parquet::arrow::ArrowWriter;
use ::parquet::basic::Compression;
use arrow_array::types::Float32Type;
use arrow_array::{Array, ArrayRef, FixedSizeBinaryArray, FixedSizeListArray, Float32Array, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// `descriptors.f32` opened for reading rows.
pub struct FloatStore {
    path: PathBuf,
    file: File,
    dim: usize,
    rows: usize,
}

impl FloatStore {
    /// Open the store of `rows` descriptors of `dim` values; its size must be exactly that.
    pub fn open(path: &Path, dim: usize, rows: usize) -> Result<FloatStore> {
        let file = File::open(path).map_err(|e| Error::io(path, e))?;
        let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
        let want = (rows * dim * 4) as u64;
        if len != want {
            return Err(Error::Invalid {
                path: path.into(),
                msg: format!("{len} bytes, index.json says {rows} descriptors of {dim} float32 ({want} bytes)"),
            });
        }
        Ok(FloatStore { path: path.into(), file, dim, rows })
    }

    /// The descriptors of `rows`, concatenated.
    pub fn rows(&self, rows: &[usize]) -> Result<Vec<f32>> {
        let mut out = vec![0f32; rows.len() * self.dim];
        for (&r, dst) in rows.iter().zip(out.chunks_exact_mut(self.dim)) {
            if r >= self.rows {
                return Err(Error::Invalid { path: self.path.clone(), msg: format!("row {r} of {}", self.rows) });
            }
            let bytes: &mut [u8] = bytemuck::cast_slice_mut(dst);
            self.file.read_exact_at(bytes, (r * self.dim * 4) as u64).map_err(|e| Error::io(&self.path, e))?;
        }
        if cfg!(target_endian = "big") {
            out.iter_mut().for_each(|v| *v = f32::from_bits(u32::from_le(v.to_bits())));
        }
        Ok(out)
    }

    /// Every descriptor, in row order.
    pub fn all(&self) -> Result<Vec<f32>> {
        self.rows(&(0..self.rows).collect::<Vec<_>>())
    }
}

/// Write the codes (`compact.parquet`: `code` FixedSizeBinary(dims)) and the projection
/// (`projection.parquet`: `vector` FixedSizeList<Float32, dim> and `step`; the mean in its first
/// row, step 0, then each axis and its quantisation step) into `dir`.
pub fn write_compact(dir: &Path, coder: &Coder, codes: &Codes) -> Result<(FileEntry, FileEntry)> {
    let code_schema =
        Arc::new(Schema::new(vec![Field::new("code", DataType::FixedSizeBinary(codes.dims as i32), false)]));
    let bytes: Vec<u8> = bytemuck::cast_slice(&codes.codes).to_vec();
    let code_cols: Vec<ArrayRef> =
        vec![Arc::new(FixedSizeBinaryArray::new(codes.dims as i32, arrow_buffer::Buffer::from_vec(bytes), None))];
    let item = Arc::new(Field::new("item", DataType::Float32, false));
    let axis_schema = Arc::new(Schema::new(vec![
        Field::new("vector", DataType::FixedSizeList(item, coder.dim as i32), false),
        Field::new("step", DataType::Float32, false),
    ]));
    let vectors = [coder.mean.clone(), coder.axes.clone()].concat();
    let steps: Vec<f32> = std::iter::once(0.0).chain(coder.steps.iter().copied()).collect();
    let axis_cols: Vec<ArrayRef> =
        vec![Arc::new(fixed_size_list::<Float32Type>(vectors, coder.dim)), Arc::new(Float32Array::from(steps))];
    let mut entries = Vec::new();
    for (name, schema, cols, rows) in
        [(COMPACT_FILE, code_schema, code_cols, codes.len()), (PROJECTION_FILE, axis_schema, axis_cols, coder.dims + 1)]
    {
        let path = dir.join(name);
        let batch = RecordBatch::try_new(schema.clone(), cols).map_err(parquet::arrow_error(&path))?;
        let props = parquet::properties(Compression::UNCOMPRESSED, None).set_dictionary_enabled(false).build();
        let (bytes, sha256) = write_hashed(&path, |w| {
            let mut writer = ArrowWriter::try_new(w, schema, Some(props)).map_err(std::io::Error::other)?;
            writer.write(&batch).map_err(std::io::Error::other)?;
            writer.close().map_err(std::io::Error::other)?;
            Ok(())
        })?;
        entries.push(FileEntry { name: name.into(), rows, bytes, sha256 });
    }
    let projection = entries.pop().expect("two files");
    Ok((entries.pop().expect("two files"), projection))
}

/// Read the codes and the projection of `dir` (`dims` axes of `dim`-D descriptors, `rows` tiles).
pub fn read_compact(dir: &Path, dim: usize, dims: usize, rows: usize) -> Result<(Coder, Codes)> {
    let path = dir.join(PROJECTION_FILE);
    let (mut axes, mut steps) = (Vec::with_capacity((dims + 1) * dim), Vec::with_capacity(dims + 1));
    for b in parquet::open(&path)?.build().map_err(parquet::error(&path))? {
        let b = b.map_err(parquet::arrow_error(&path))?;
        steps.extend_from_slice(parquet::column::<Float32Array>(&b, "step", &path)?.values());
        let list = parquet::column::<FixedSizeListArray>(&b, "vector", &path)?;
        let v = parquet::items::<Float32Array>(list.values().as_ref(), "vector", &path)?;
        axes.extend_from_slice(&v.values()[list.offset() * dim..(list.offset() + list.len()) * dim]);
    }
    if axes.len() != (dims + 1) * dim {
        let msg = format!("{} values, index.json says a mean and {dims} axes of {dim}", axes.len());
        return Err(Error::Invalid { path, msg });
    }
    let mean = axes.drain(..dim).collect();
    steps.remove(0);
    let path = dir.join(COMPACT_FILE);
    let mut codes = Codes { dims, codes: Vec::with_capacity(rows * dims) };
    for b in parquet::open(&path)?.with_batch_size(1 << 16).build().map_err(parquet::error(&path))? {
        let b = b.map_err(parquet::arrow_error(&path))?;
        let code = parquet::column::<FixedSizeBinaryArray>(&b, "code", &path)?;
        if code.value_length() as usize != dims {
            let msg = format!("codes of {} bytes, index.json says {dims}", code.value_length());
            return Err(Error::Invalid { path, msg });
        }
        (0..code.len()).for_each(|i| codes.codes.extend(bytemuck::cast_slice::<u8, i8>(code.value(i))));
    }
    if codes.len() != rows {
        return Err(Error::Invalid { path, msg: format!("{} codes, index.json says {rows} tiles", codes.len()) });
    }
    Ok((Coder { dim, dims, mean, axes, steps }, codes))
}
