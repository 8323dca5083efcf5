//! Writing a tile database: the tiles cropped from a mosaic into Parquet parts with GeoParquet
//! metadata, the pictures beside them and the manifest, staged under temporary names and renamed
//! into place, the manifest last.

use super::format::{
    groups_json, read_manifest, schema, tile_columns, FileEntry, Kind, Manifest, Provenance, TileMeta, PART_ROWS,
    ROW_GROUP, SCHEMA_VERSION,
};
use crate::consts::{BUILDING_RAYS, PPM, TILE_BYTES, TILE_PX, TILE_SIZE_M};
use crate::error::{Error, Result};
use crate::map::footprints::Footprints;
use crate::map::mosaic::Mosaic;
use crate::util::hash::sha256_file;
use crate::util::output::{temp_name, write_atomic};
use crate::util::progress::Progress;
use arrow_array::{BinaryArray, RecordBatch};
use parquet::arrow::ArrowWriter;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use rayon::prelude::*;
use rustc_hash::FxHashMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Key-value metadata of every file: GeoParquet `geo` and the `opal:*` keys. The command line is
/// in the manifest only, so that the data files depend on nothing but the inputs and options.
fn file_metadata(tiles: &[TileMeta], prov: &Provenance) -> Vec<KeyValue> {
    let kv = |k: &str, v: String| KeyValue::new(k.to_string(), v);
    vec![
        crate::util::parquet::geo_points_metadata(tiles.iter().map(|t| [t.lon, t.lat])),
        kv("opal:schema_version", SCHEMA_VERSION.to_string()),
        kv("opal:projection_origin", serde_json::to_string(&prov.projection_origin).unwrap()),
        kv("opal:region", serde_json::to_string(&prov.region).unwrap()),
        kv("opal:ppm", PPM.to_string()),
        kv("opal:tile_size_m", TILE_SIZE_M.to_string()),
        kv("opal:raster_shape", serde_json::json!([3, TILE_PX, TILE_PX]).to_string()),
        kv("opal:groups", groups_json().to_string()),
        kv("opal:osm_file", prov.osm_file.clone()),
        kv("opal:osm_sha256", prov.osm_sha256.clone()),
        kv("opal:tool", prov.tool.clone()),
    ]
}

fn writer_properties(kv: Vec<KeyValue>) -> WriterProperties {
    crate::util::parquet::properties(crate::util::parquet::zstd1(), Some(kv))
        .set_max_row_group_row_count(Some(ROW_GROUP))
        .set_column_dictionary_enabled(ColumnPath::from("raster"), false)
        .set_column_statistics_enabled(ColumnPath::from("raster"), EnabledStatistics::None)
        .set_column_dictionary_enabled(ColumnPath::from("geometry"), false)
        .build()
}

/// Crop the tiles of one row group from the mosaic, cast their building rays from the
/// footprints and make its record batch.
fn batch(tiles: &[TileMeta], mosaic: &Mosaic, footprints: &Footprints) -> RecordBatch {
    let mut raster = vec![0u8; tiles.len() * TILE_BYTES];
    raster.par_chunks_mut(TILE_BYTES).zip(tiles).for_each(|(buf, t)| {
        mosaic.crop_into([t.east, t.north], buf);
    });
    let mut rays = vec![0f32; tiles.len() * BUILDING_RAYS];
    rays.par_chunks_mut(BUILDING_RAYS).zip(tiles).for_each(|(buf, t)| {
        buf.copy_from_slice(&footprints.rays([t.east, t.north]));
    });
    let mut columns = tile_columns(tiles.iter(), raster, rays);
    columns.push(Arc::new(BinaryArray::from_iter_values(
        tiles.iter().map(|t| crate::util::parquet::wkb_point(t.lon, t.lat)),
    )));
    RecordBatch::try_new(Arc::new(schema()), columns).expect("columns match the schema")
}

/// What writing a database did.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteSummary {
    pub manifest: Manifest,
    pub bytes: u64,
}

/// The file names of a database of `rows` tiles.
fn part_names(rows: usize) -> Vec<String> {
    if rows <= PART_ROWS {
        vec!["tiles.parquet".into()]
    } else {
        (0..rows.div_ceil(PART_ROWS)).map(|i| format!("tiles-{i:05}.parquet")).collect()
    }
}

/// What a database holds: its kind, its tiles' positions, the mosaic they are cropped from, the
/// building footprints their rays are cast against, its provenance and the files (name,
/// contents) written beside the tiles.
#[derive(Clone, Copy)]
pub struct Contents<'a> {
    pub kind: Kind,
    pub tiles: &'a [TileMeta],
    pub mosaic: &'a Mosaic,
    pub footprints: &'a Footprints,
    pub prov: &'a Provenance,
    pub extras: &'a [(String, Vec<u8>)],
}

/// Write a tile database into `dir` (claimed by the caller, [`crate::util::job::claim`]): the
/// tiles cropped from the mosaic at their east/north, the extras beside them, and the manifest.
/// Everything is staged under temporary names and renamed into place at the end, the manifest
/// last; `abort_after` stops the write ([`Error::Interrupted`]) once that many parts are in
/// place (the kill tests' fault injection).
pub fn write(dir: &Path, contents: Contents, progress: &Progress, abort_after: Option<usize>) -> Result<WriteSummary> {
    let Contents { kind, tiles, mosaic, footprints, prov, extras } = contents;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut ids = FxHashMap::default();
    for t in tiles {
        if let Some(other) = ids.insert(t.tile_id, t) {
            return Err(Error::Usage(format!("tile_id {} is not unique: {:?} and {:?}", t.tile_id, other, t)));
        }
    }
    let names = part_names(tiles.len());
    let kv = file_metadata(tiles, prov);
    let staged: Vec<(PathBuf, PathBuf, usize)> = names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let rows = tiles.len().saturating_sub(i * PART_ROWS).min(PART_ROWS);
            (temp_name(&dir.join(name)), dir.join(name), rows)
        })
        .collect();
    let result = staged.par_iter().enumerate().try_for_each(|(i, (tmp, _, _))| -> Result<()> {
        let part = &tiles[i * PART_ROWS..(i * PART_ROWS + PART_ROWS).min(tiles.len())];
        let file = File::create(tmp).map_err(|e| Error::io(tmp, e))?;
        let pq = |e: parquet::errors::ParquetError| Error::io(tmp, std::io::Error::other(e));
        let mut w = ArrowWriter::try_new(file, Arc::new(schema()), Some(writer_properties(kv.clone()))).map_err(pq)?;
        for chunk in part.chunks(ROW_GROUP) {
            w.write(&batch(chunk, mosaic, footprints)).map_err(pq)?;
            progress.inc(chunk.len() as u64);
        }
        w.close().map_err(pq)?;
        Ok(())
    });
    let extra_tmp: Vec<(PathBuf, PathBuf)> =
        extras.iter().map(|(name, _)| (temp_name(&dir.join(name)), dir.join(name))).collect();
    let result = result.and_then(|()| {
        extras
            .iter()
            .zip(&extra_tmp)
            .try_for_each(|((_, bytes), (tmp, _))| std::fs::write(tmp, bytes).map_err(|e| Error::io(tmp, e)))
    });
    if let Err(e) = result {
        for tmp in staged.iter().map(|s| &s.0).chain(extra_tmp.iter().map(|e| &e.0)) {
            let _ = std::fs::remove_file(tmp);
        }
        return Err(e);
    }
    // An earlier database in the folder: its manifest goes first, so that a kill during the
    // renames below leaves no manifest naming a mix of old and new parts (the folder is then no
    // database until a rerun), and its files this one does not reuse go too.
    if let Ok(old) = read_manifest(dir) {
        std::fs::remove_file(dir.join("manifest.json")).map_err(|e| Error::io(dir.join("manifest.json"), e))?;
        for f in old.files.iter().filter(|f| !names.contains(&f.name)) {
            let _ = std::fs::remove_file(dir.join(&f.name));
        }
    }
    for (tmp, path) in &extra_tmp {
        std::fs::rename(tmp, path).map_err(|e| Error::io(path, e))?;
    }
    let mut files = Vec::new();
    let mut bytes = 0;
    for (k, (tmp, path, rows)) in staged.iter().enumerate() {
        crate::util::job::abort_point(abort_after, k, "parts")?;
        let size = std::fs::metadata(tmp).map_err(|e| Error::io(tmp, e))?.len();
        let sha256 = sha256_file(tmp)?;
        std::fs::rename(tmp, path).map_err(|e| Error::io(path, e))?;
        bytes += size;
        files.push(FileEntry {
            name: path.file_name().unwrap().to_string_lossy().into(),
            rows: *rows,
            bytes: size,
            sha256,
        });
    }
    let manifest = Manifest {
        schema_version: SCHEMA_VERSION,
        kind,
        rows: tiles.len(),
        files,
        ppm: PPM,
        tile_size_m: TILE_SIZE_M,
        tile_px: TILE_PX,
        provenance: prov.clone(),
        extras: extras.iter().map(|e| e.0.clone()).collect(),
    };
    let json = serde_json::to_string_pretty(&manifest).expect("serialisable");
    write_atomic(&dir.join("manifest.json"), |w| w.write_all(json.as_bytes()))?;
    Ok(WriteSummary { manifest, bytes })
}
