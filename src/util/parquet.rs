//! Parquet and Arrow plumbing shared by the tile databases, the shards and the descriptors:
//! opening a file, typed columns by name, and errors that keep their source.

use crate::error::{Error, Result};
use arrow_array::types::ArrowPrimitiveType;
use arrow_array::{Array, FixedSizeListArray, PrimitiveArray, RecordBatch};
use arrow_schema::Field;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{WriterProperties, WriterPropertiesBuilder};
use std::fs::File;
use std::path::Path;
use std::sync::Arc;

/// The writer settings every Parquet file of the project starts from: `compression` for every
/// column and the file's key-value metadata; each format adds its per-column choices (tile
/// databases: `tiledb::write`, shards: `shards::write`, descriptors: `eval::embed`).
pub fn properties(compression: Compression, metadata: Option<Vec<KeyValue>>) -> WriterPropertiesBuilder {
    WriterProperties::builder().set_compression(compression).set_key_value_metadata(metadata)
}

/// zstd at level 1: the tile databases' and the shards' compression (fast to write and read;
/// higher levels saved little on rasters and features).
pub fn zstd1() -> Compression {
    Compression::ZSTD(ZstdLevel::try_new(1).expect("1 is a zstd level"))
}

/// A Parquet error in `path`, kept as the error's source.
pub fn error(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> Error + '_ {
    move |e| Error::Parquet { path: path.into(), err: e }
}

/// An Arrow error in `path`, kept as the error's source.
pub fn arrow_error(path: &Path) -> impl Fn(arrow_schema::ArrowError) -> Error + '_ {
    move |e| Error::Arrow { path: path.into(), err: e }
}

/// A reader of `path`, its footer parsed.
pub fn open(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    let f = File::open(path).map_err(|e| Error::io(path, e))?;
    ParquetRecordBatchReaderBuilder::try_new(f).map_err(error(path))
}

/// Column `name` of `batch` as an array of type `T`.
pub fn column<'a, T: Array + 'static>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a T> {
    batch.column_by_name(name).and_then(|c| c.as_any().downcast_ref::<T>()).ok_or_else(|| Error::Invalid {
        path: path.into(),
        msg: format!("column {name:?} is missing or of the wrong type"),
    })
}

/// The items of a list value of column `name` as an array of type `T`.
pub fn items<'a, T: Array + 'static>(list: &'a dyn Array, name: &str, path: &Path) -> Result<&'a T> {
    list.as_any().downcast_ref::<T>().ok_or_else(|| Error::Invalid {
        path: path.into(),
        msg: format!("column {name:?}: items of the wrong type ({})", list.data_type()),
    })
}

/// Rows of `size` values each (concatenated in `values`) as a fixed-size list column of
/// non-null `item`s.
pub fn fixed_size_list<T: ArrowPrimitiveType>(values: Vec<T::Native>, size: usize) -> FixedSizeListArray {
    let item = Arc::new(Field::new("item", T::DATA_TYPE, false));
    FixedSizeListArray::new(item, size as i32, Arc::new(PrimitiveArray::<T>::from_iter_values(values)), None)
}

/// A WKB point (little endian), x = lon, y = lat: the GeoParquet `geometry` of a position.
pub fn wkb_point(lon: f64, lat: f64) -> [u8; 21] {
    let mut b = [0u8; 21];
    b[0] = 1;
    b[1..5].copy_from_slice(&1u32.to_le_bytes());
    b[5..13].copy_from_slice(&lon.to_le_bytes());
    b[13..21].copy_from_slice(&lat.to_le_bytes());
    b
}

/// The GeoParquet `geo` key of a file whose `geometry` column holds the WKB points of these
/// `[lon, lat]` positions (their bounding box included).
pub fn geo_points_metadata(lon_lat: impl IntoIterator<Item = [f64; 2]>) -> KeyValue {
    let (lo, hi) = match crate::geo::bbox::bounds_xy(lon_lat) {
        Some(b) => ([b.min().x, b.min().y], [b.max().x, b.max().y]),
        None => ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]),
    };
    // No "crs" member: GeoParquet's default is OGC:CRS84 (lon/lat on WGS84).
    let geo = serde_json::json!({
        "version": "1.1.0",
        "primary_column": "geometry",
        "columns": {"geometry": {"encoding": "WKB", "geometry_types": ["Point"], "bbox": [lo[0], lo[1], hi[0], hi[1]]}}
    });
    KeyValue::new("geo".into(), geo.to_string())
}
