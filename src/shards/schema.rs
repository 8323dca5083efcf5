//! The Arrow schemas of the shards (`schemas/scan_shard.json`, `schemas/tile_shard.json`) and of
//! `polar_table.parquet`.

use crate::consts::{POLAR_SECTORS, VIS_SECTORS};
use arrow_schema::{DataType, Field, Schema};
use std::sync::Arc;

/// The Arrow schema of scan shards.
pub fn scan_schema() -> Schema {
    let item = |t: DataType| Arc::new(Field::new("item", t, false));
    Schema::new(vec![
        Field::new("seq", DataType::Utf8, false),
        Field::new("frame", DataType::Int32, false),
        Field::new("lat", DataType::Float64, true),
        Field::new("lon", DataType::Float64, true),
        Field::new("east", DataType::Float64, true),
        Field::new("north", DataType::Float64, true),
        Field::new("heading", DataType::Float64, true),
        Field::new("n_points", DataType::UInt32, false),
        Field::new("cell", DataType::List(item(DataType::UInt32)), false),
        Field::new("features", DataType::List(item(DataType::Float32)), false),
        Field::new("labels", DataType::List(item(DataType::UInt8)), false),
        Field::new("vis_max_range", DataType::FixedSizeList(item(DataType::Float32), VIS_SECTORS as i32), false),
    ])
}

/// The Arrow schema of tile shards: the database's name, the tile fields, the visibility.
pub fn tile_schema() -> Schema {
    let item = Arc::new(Field::new("item", DataType::UInt16, false));
    let mut fields = vec![Field::new("db", DataType::Utf8, false)];
    fields.extend(crate::tiledb::format::tile_fields());
    fields.push(Field::new("vis_first_ring", DataType::FixedSizeList(item, POLAR_SECTORS as i32), false));
    Schema::new(fields)
}

/// The Arrow schema of `polar_table.parquet`: one row per polar cell (ring * 360 + angle).
pub fn table_schema() -> Schema {
    let item = |t: DataType| Arc::new(Field::new("item", t, false));
    Schema::new(vec![
        Field::new("taps", DataType::FixedSizeList(item(DataType::Int32), 4), false),
        Field::new("weights", DataType::FixedSizeList(item(DataType::Float32), 4), false),
    ])
}
