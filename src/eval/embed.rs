//! Descriptors of a set's scans and tiles to Parquet, for use outside this tool.

use crate::error::{Error, Result};
use crate::ranking::method::{Describer, Method};
use crate::ranking::{database, queries, set_members, shard_rows, Members, ScanPosition};
use crate::shards::{ShardSet, TileRecord};
use crate::util::output::write_atomic;
use crate::util::parquet::{self, fixed_size_list};
use crate::util::progress::Progress;
use ::parquet::basic::Compression;
use ::parquet::file::metadata::KeyValue;
use std::path::Path;
use std::sync::Arc;

/// Write a method's descriptors of a set's scans and tiles to a Parquet file: one row per scan
/// and per tile (`kind`, `seq`, `frame`, `tile_id`, `lat`, `lon`, `east`, `north` (null for a
/// scan without a position), `descriptor` FixedSizeList<Float32, D>; the file's metadata names
/// the method and its parameters). Returns (scans, tiles) written.
pub fn embed(method: &Method, shards_dir: &Path, set: &str, out: &Path, verbose: bool) -> Result<(usize, usize)> {
    use arrow_array::types::Float32Type;
    use arrow_array::{ArrayRef, Float64Array, Int32Array, RecordBatch, StringArray, UInt64Array};
    use arrow_schema::{DataType, Field, Schema};
    let shards = ShardSet::open(shards_dir)?;
    shards.verify()?;
    let Members { seq, frames, files, db, seq_filter } = set_members(&shards, set)?;
    let describer = Describer::new(method);
    let bar = |label: &str, n: usize| if verbose { Progress::new(label, n as u64) } else { Progress::hidden() };
    let p = bar("tiles", shard_rows(&shards, &files));
    let (tiles, t_desc) = database(Some(&describer), &shards, &files, &db, seq_filter.as_deref(), &p)?;
    p.finish();
    let p = bar("scans", frames.len());
    let (positions, mut s_desc) = queries(&[&describer], &shards, &seq, &frames, None, &p)?;
    let s_desc = s_desc.pop().expect("one describer");
    p.finish();
    let dim = s_desc.dim.max(t_desc.dim);
    if dim == 0 {
        return Err(Error::Invalid { path: shards_dir.into(), msg: format!("set {set:?} has no scans or tiles") });
    }
    let item = Arc::new(Field::new("item", DataType::Float32, false));
    let schema = Arc::new(Schema::new(vec![
        Field::new("kind", DataType::Utf8, false),
        Field::new("seq", DataType::Utf8, false),
        Field::new("frame", DataType::Int32, false),
        Field::new("tile_id", DataType::UInt64, true),
        Field::new("lat", DataType::Float64, true),
        Field::new("lon", DataType::Float64, true),
        Field::new("east", DataType::Float64, true),
        Field::new("north", DataType::Float64, true),
        Field::new("descriptor", DataType::FixedSizeList(item.clone(), dim as i32), false),
    ]));
    let list = fixed_size_list::<Float32Type>([s_desc.values, t_desc.values].concat(), dim);
    let kinds = StringArray::from_iter_values(
        std::iter::repeat_n("scan", frames.len()).chain(std::iter::repeat_n("tile", tiles.len())),
    );
    let seqs = StringArray::from_iter_values(
        std::iter::repeat_n(seq.as_str(), frames.len()).chain(tiles.iter().map(|t| t.seq.as_str())),
    );
    let frame_col = Int32Array::from_iter_values(frames.iter().copied().chain(tiles.iter().map(|t| t.frame)));
    let ids =
        UInt64Array::from_iter(std::iter::repeat_n(None, frames.len()).chain(tiles.iter().map(|t| Some(t.tile_id))));
    // positions: the scans' (when known), then the tiles'
    let coordinate = |scan: &dyn Fn(&ScanPosition) -> Option<f64>, tile: &dyn Fn(&TileRecord) -> f64| {
        let v: Vec<Option<f64>> = positions.iter().map(scan).chain(tiles.iter().map(|t| Some(tile(t)))).collect();
        Arc::new(Float64Array::from(v)) as ArrayRef
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(kinds),
        Arc::new(seqs),
        Arc::new(frame_col),
        Arc::new(ids),
        coordinate(&|p| p.0.map(|l| l[0]), &|t| t.lat),
        coordinate(&|p| p.0.map(|l| l[1]), &|t| t.lon),
        coordinate(&|p| p.1.map(|e| e[0]), &|t| t.east_north[0]),
        coordinate(&|p| p.1.map(|e| e[1]), &|t| t.east_north[1]),
        Arc::new(list),
    ];
    let batch = RecordBatch::try_new(schema.clone(), columns).map_err(parquet::arrow_error(out))?;
    let (_, parameters) = method.provenance();
    let metadata = vec![
        KeyValue::new("opal:set".into(), set.to_string()),
        KeyValue::new("opal:method".into(), method.name().to_string()),
        KeyValue::new("opal:parameters".into(), parameters.to_string()),
        KeyValue::new("opal:descriptor_dim".into(), dim.to_string()),
    ];
    let props = parquet::properties(Compression::UNCOMPRESSED, Some(metadata))
        .set_max_row_group_row_count(Some(1024))
        .set_dictionary_enabled(false)
        .build();
    write_atomic(out, |w| {
        let mut writer =
            ::parquet::arrow::ArrowWriter::try_new(w, schema, Some(props)).map_err(std::io::Error::other)?;
        writer.write(&batch).map_err(std::io::Error::other)?;
        writer.close().map_err(std::io::Error::other)?;
        Ok(())
    })?;
    Ok((frames.len(), tiles.len()))
}
