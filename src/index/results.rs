//! The results of `locate` as a file: one row per scan and rank (`seq`, `frame`, the scan's
//! `points` after the filter, `rank`, the
//! tile's `tile_id`, `db`, `lat`, `lon`, `east`, `north`, the `similarity`, and where the scan's
//! position is known `scan_lat`, `scan_lon` and `error_m`), as CSV, Parquet or GeoJSON (a point
//! feature per row, at the tile), chosen by the file's extension and written atomically.

use super::locate::{error_m, index_projection, Located};
use super::search::Index;
use crate::error::{Error, Result};
use crate::util::output::write_atomic;
use crate::util::parquet;
use arrow_array::{
    ArrayRef, Float32Array, Float64Array, Int32Array, RecordBatch, StringArray, UInt32Array, UInt64Array,
};
use arrow_schema::{DataType, Field, Schema};
use std::io::Write;
use std::path::Path;
use std::sync::Arc;

/// The file formats of the results.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResultFormat {
    Csv,
    Parquet,
    GeoJson,
}

impl ResultFormat {
    /// The format of `path` by its extension: `.csv`, `.parquet`, `.geojson` (or `.json`).
    pub fn of(path: &Path) -> Result<ResultFormat> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("csv") => Ok(ResultFormat::Csv),
            Some("parquet") => Ok(ResultFormat::Parquet),
            Some("geojson" | "json") => Ok(ResultFormat::GeoJson),
            _ => Err(Error::Usage(format!("{}: the results are .csv, .parquet or .geojson", path.display()))),
        }
    }
}

/// One row of the results.
struct Row<'a> {
    seq: &'a str,
    frame: i32,
    points: usize,
    rank: u32,
    tile: &'a super::format::IndexTile,
    db: &'a str,
    similarity: f32,
    scan: Option<[f64; 2]>,
    error_m: Option<f64>,
}

fn rows<'a>(index: &'a Index, located: &'a Located) -> Vec<Row<'a>> {
    let proj = index_projection(index);
    let mut out = Vec::new();
    for s in &located.scans {
        for (rank, &(row, similarity)) in s.top.iter().enumerate() {
            let tile = &index.tiles[row];
            out.push(Row {
                seq: &s.seq,
                frame: s.frame,
                points: s.points,
                rank: rank as u32 + 1,
                tile,
                db: &index.manifest.databases[tile.db].name,
                similarity,
                scan: s.lat_lon,
                error_m: error_m(tile, &proj, s),
            });
        }
    }
    out
}

/// Write the results to `path` in the format of its extension; returns the rows written.
pub fn write_results(path: &Path, index: &Index, located: &Located) -> Result<usize> {
    let format = ResultFormat::of(path)?;
    let rows = rows(index, located);
    let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v}"));
    match format {
        ResultFormat::Csv => write_atomic(path, |w| {
            writeln!(w, "seq,frame,points,rank,tile_id,db,lat,lon,east,north,similarity,scan_lat,scan_lon,error_m")?;
            for r in &rows {
                let t = r.tile;
                writeln!(
                    w,
                    "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                    r.seq,
                    r.frame,
                    r.points,
                    r.rank,
                    t.tile_id,
                    r.db,
                    t.lat,
                    t.lon,
                    t.east,
                    t.north,
                    r.similarity,
                    opt(r.scan.map(|s| s[0])),
                    opt(r.scan.map(|s| s[1])),
                    opt(r.error_m)
                )?;
            }
            Ok(())
        }),
        ResultFormat::GeoJson => {
            let features: Vec<serde_json::Value> = rows
                .iter()
                .map(|r| {
                    serde_json::json!({
                        "type": "Feature",
                        "geometry": {"type": "Point", "coordinates": [r.tile.lon, r.tile.lat]},
                        "properties": {
                            "seq": r.seq, "frame": r.frame, "points": r.points, "rank": r.rank, "tile_id": r.tile.tile_id,
                            "db": r.db, "east": r.tile.east, "north": r.tile.north, "similarity": r.similarity,
                            "scan_lat": r.scan.map(|s| s[0]), "scan_lon": r.scan.map(|s| s[1]), "error_m": r.error_m,
                        }
                    })
                })
                .collect();
            let doc = serde_json::json!({"type": "FeatureCollection", "features": features});
            write_atomic(path, |w| serde_json::to_writer(&mut *w, &doc).map_err(std::io::Error::other))
        }
        ResultFormat::Parquet => write_parquet(path, &rows),
    }?;
    Ok(rows.len())
}

fn write_parquet(path: &Path, rows: &[Row]) -> Result<()> {
    let f = |name: &str, t: DataType, nullable: bool| Field::new(name, t, nullable);
    let schema = Arc::new(Schema::new(vec![
        f("seq", DataType::Utf8, false),
        f("frame", DataType::Int32, false),
        f("points", DataType::UInt64, false),
        f("rank", DataType::UInt32, false),
        f("tile_id", DataType::UInt64, false),
        f("db", DataType::Utf8, false),
        f("lat", DataType::Float64, false),
        f("lon", DataType::Float64, false),
        f("east", DataType::Float64, false),
        f("north", DataType::Float64, false),
        f("similarity", DataType::Float32, false),
        f("scan_lat", DataType::Float64, true),
        f("scan_lon", DataType::Float64, true),
        f("error_m", DataType::Float64, true),
    ]));
    let f64s = |g: fn(&Row) -> f64| Arc::new(Float64Array::from_iter_values(rows.iter().map(g))) as ArrayRef;
    let opt =
        |g: fn(&Row) -> Option<f64>| Arc::new(Float64Array::from(rows.iter().map(g).collect::<Vec<_>>())) as ArrayRef;
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.seq))),
        Arc::new(Int32Array::from_iter_values(rows.iter().map(|r| r.frame))),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.points as u64))),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.rank))),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.tile.tile_id))),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.db))),
        f64s(|r| r.tile.lat),
        f64s(|r| r.tile.lon),
        f64s(|r| r.tile.east),
        f64s(|r| r.tile.north),
        Arc::new(Float32Array::from_iter_values(rows.iter().map(|r| r.similarity))),
        opt(|r| r.scan.map(|s| s[0])),
        opt(|r| r.scan.map(|s| s[1])),
        opt(|r| r.error_m),
    ];
    let batch = RecordBatch::try_new(schema.clone(), columns).map_err(parquet::arrow_error(path))?;
    let props = parquet::properties(parquet::zstd1(), None).build();
    write_atomic(path, |w| {
        let mut writer =
            ::parquet::arrow::ArrowWriter::try_new(w, schema, Some(props)).map_err(std::io::Error::other)?;
        writer.write(&batch).map_err(std::io::Error::other)?;
        writer.close().map_err(std::io::Error::other)?;
        Ok(())
    })
}
