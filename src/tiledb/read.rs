//! Reading a tile database: positions in memory, rasters by row group on demand, columns chosen
//! by name.

use super::format::{building_rays, read_manifest, Kind, Manifest, Tile, TileMeta, ROW_GROUP};
use crate::consts::BUILDING_RAYS;
use crate::error::{Error, Result};
use crate::util::hash::verify_sha256;
use crate::util::parquet;
use ::parquet::arrow::ProjectionMask;
use arrow_array::{
    FixedSizeBinaryArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array, StringArray, UInt64Array,
};
use rustc_hash::FxHashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// The columns of a tile's position and identity (all but `raster`, `building_rays` and
/// `geometry`).
const META_COLUMNS: [&str; 8] = ["tile_id", "kind", "seq", "frame", "lat", "lon", "east", "north"];

/// One file of an open database: where its rows and row groups start.
struct Part {
    path: PathBuf,
    first_row: usize,
    /// First row (within the file) of each row group.
    group_starts: Vec<usize>,
}

/// A tile database opened for reading: positions in memory, rasters read by row group on demand.
pub struct TileDb {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub metadata: FxHashMap<String, String>,
    metas: Vec<TileMeta>,
    by_id: FxHashMap<u64, usize>,
    parts: Vec<Part>,
    /// The last row group read: (part, group, its rasters and rays).
    cache: Mutex<Option<(usize, usize, Arc<Group>)>>,
}

/// The rasters and building rays of one row group.
struct Group {
    path: PathBuf,
    /// The group's first row within its file, for errors.
    first: usize,
    rasters: FixedSizeBinaryArray,
    rays: FixedSizeListArray,
}

impl Group {
    fn tile(&self, meta: &TileMeta, i: usize) -> Result<Tile> {
        let rays = self.rays.value(i);
        let values = parquet::items::<Float32Array>(rays.as_ref(), "building_rays", &self.path)?.values();
        let building_rays = building_rays(values, &self.path, self.first + i)?;
        Ok(Tile { meta: meta.clone(), raster: self.rasters.value(i).to_vec(), building_rays })
    }
}

impl TileDb {
    /// Open the database in `dir`: the manifest must have this tool's schema version and every
    /// file it lists must exist with the listed row count.
    pub fn open(dir: &Path) -> Result<TileDb> {
        let manifest = read_manifest(dir)?;
        let (mut metas, mut parts, mut metadata) = (Vec::new(), Vec::new(), FxHashMap::default());
        for f in &manifest.files {
            let path = dir.join(&f.name);
            let builder = parquet::open(&path)?;
            let md = builder.metadata().clone();
            if let Some(kv) = md.file_metadata().key_value_metadata() {
                metadata.extend(kv.iter().map(|k| (k.key.clone(), k.value.clone().unwrap_or_default())));
            }
            let mut group_starts = Vec::new();
            let mut n = 0usize;
            for rg in md.row_groups() {
                group_starts.push(n);
                n += rg.num_rows() as usize;
            }
            if n != f.rows {
                return Err(Error::Invalid { path, msg: format!("{n} rows, the manifest says {}", f.rows) });
            }
            let mask = ProjectionMask::columns(builder.parquet_schema(), META_COLUMNS);
            let reader = builder.with_projection(mask).with_batch_size(8192).build().map_err(parquet::error(&path))?;
            for b in reader {
                let b = b.map_err(parquet::arrow_error(&path))?;
                let ids = parquet::column::<UInt64Array>(&b, "tile_id", &path)?;
                let kinds = parquet::column::<StringArray>(&b, "kind", &path)?;
                let seqs = parquet::column::<StringArray>(&b, "seq", &path)?;
                let frames = parquet::column::<Int32Array>(&b, "frame", &path)?;
                let f64s = ["lat", "lon", "east", "north"].map(|c| parquet::column::<Float64Array>(&b, c, &path));
                let [lat, lon, east, north] = f64s;
                let (lat, lon, east, north) = (lat?, lon?, east?, north?);
                for i in 0..b.num_rows() {
                    let kind = match kinds.value(i) {
                        "train" => Kind::Train,
                        "db" => Kind::Db,
                        k => return Err(Error::Invalid { path, msg: format!("unknown kind {k:?}") }),
                    };
                    metas.push(TileMeta {
                        tile_id: ids.value(i),
                        kind,
                        seq: seqs.value(i).to_string(),
                        frame: frames.value(i),
                        lat: lat.value(i),
                        lon: lon.value(i),
                        east: east.value(i),
                        north: north.value(i),
                    });
                }
            }
            parts.push(Part { path, first_row: metas.len() - n, group_starts });
        }
        if metas.len() != manifest.rows {
            return Err(Error::Invalid {
                path: dir.join("manifest.json"),
                msg: format!("rows: {}, but its files hold {} tiles", manifest.rows, metas.len()),
            });
        }
        let by_id = metas.iter().enumerate().map(|(i, m)| (m.tile_id, i)).collect();
        Ok(TileDb { dir: dir.into(), manifest, metadata, metas, by_id, parts, cache: Mutex::new(None) })
    }

    pub fn len(&self) -> usize {
        self.metas.len()
    }

    pub fn is_empty(&self) -> bool {
        self.metas.is_empty()
    }

    /// Position and identity of every tile, in row order.
    pub fn metas(&self) -> &[TileMeta] {
        &self.metas
    }

    /// The row of a tile id.
    pub fn row_of(&self, tile_id: u64) -> Option<usize> {
        self.by_id.get(&tile_id).copied()
    }

    /// Check every file's sha256 against the manifest.
    pub fn verify(&self) -> Result<()> {
        self.manifest.files.iter().try_for_each(|f| verify_sha256(&self.dir.join(&f.name), &f.sha256))
    }

    fn group(&self, part: usize, group: usize) -> Result<Arc<Group>> {
        let mut cache = self.cache.lock().expect("cache lock");
        if let Some((p, g, a)) = cache.as_ref() {
            if (*p, *g) == (part, group) {
                return Ok(a.clone());
            }
        }
        let rasters = self.read_group(part, group)?;
        *cache = Some((part, group, rasters.clone()));
        Ok(rasters)
    }

    /// The rasters and rays of one row group, read from disk.
    fn read_group(&self, part: usize, group: usize) -> Result<Arc<Group>> {
        let path = &self.parts[part].path;
        let builder = parquet::open(path)?;
        let mask = ProjectionMask::columns(builder.parquet_schema(), ["raster", "building_rays"]);
        let mut reader = builder
            .with_row_groups(vec![group])
            .with_projection(mask)
            .with_batch_size(ROW_GROUP.max(1 << 16))
            .build()
            .map_err(parquet::error(path))?;
        let batch = reader
            .next()
            .ok_or_else(|| Error::Invalid { path: path.clone(), msg: format!("row group {group} is empty") })?
            .map_err(parquet::arrow_error(path))?;
        Ok(Arc::new(Group {
            path: path.clone(),
            first: self.parts[part].group_starts[group],
            rasters: parquet::column::<FixedSizeBinaryArray>(&batch, "raster", path)?.clone(),
            rays: parquet::column::<FixedSizeListArray>(&batch, "building_rays", path)?.clone(),
        }))
    }

    /// Part and row group of a row, and the row's index within the group.
    fn locate(&self, row: usize) -> (usize, usize, usize) {
        let part = self.parts.partition_point(|p| p.first_row <= row) - 1;
        let local = row - self.parts[part].first_row;
        let starts = &self.parts[part].group_starts;
        let group = starts.partition_point(|&s| s <= local) - 1;
        (part, group, local - starts[group])
    }

    /// The tiles of `rows`, reading each row group they touch once (without the shared cache,
    /// so parallel readers of different ranges do not evict each other).
    pub fn read_range(&self, rows: std::ops::Range<usize>) -> Result<Vec<Tile>> {
        let mut out = Vec::with_capacity(rows.len());
        let mut current: Option<((usize, usize), Arc<Group>)> = None;
        for row in rows {
            let (part, group, i) = self.locate(row);
            if current.as_ref().is_none_or(|c| c.0 != (part, group)) {
                current = Some(((part, group), self.read_group(part, group)?));
            }
            out.push(current.as_ref().expect("read").1.tile(&self.metas[row], i)?);
        }
        Ok(out)
    }

    /// The raster of row `row`, `[3, 200, 200]`.
    pub fn raster(&self, row: usize) -> Result<Vec<u8>> {
        Ok(self.get(row)?.raster)
    }

    /// Tile of row `row`.
    pub fn get(&self, row: usize) -> Result<Tile> {
        let meta = self.metas.get(row).ok_or_else(|| Error::Invalid {
            path: self.dir.clone(),
            msg: format!("row {row} out of range ({} tiles)", self.len()),
        })?;
        let (part, group, i) = self.locate(row);
        self.group(part, group)?.tile(meta, i)
    }

    /// Tile with id `tile_id`, if any.
    pub fn get_by_id(&self, tile_id: u64) -> Result<Option<Tile>> {
        self.row_of(tile_id).map(|r| self.get(r)).transpose()
    }

    /// The building ranges of every tile in row order, handed to `each` one tile at a time; only
    /// their column is read (not the rasters).
    pub fn for_each_building_rays(&self, mut each: impl FnMut(&[f32; BUILDING_RAYS]) -> Result<()>) -> Result<()> {
        for part in &self.parts {
            let path = &part.path;
            let builder = parquet::open(path)?;
            let mask = ProjectionMask::columns(builder.parquet_schema(), ["building_rays"]);
            let reader = builder
                .with_projection(mask)
                .with_batch_size(ROW_GROUP.max(1))
                .build()
                .map_err(parquet::error(path))?;
            let mut row = 0;
            for b in reader {
                let b = b.map_err(parquet::arrow_error(path))?;
                let rays = parquet::column::<FixedSizeListArray>(&b, "building_rays", path)?;
                for i in 0..b.num_rows() {
                    let values = rays.value(i);
                    let values = parquet::items::<Float32Array>(values.as_ref(), "building_rays", path)?.values();
                    each(&building_rays(values, path, row)?)?;
                    row += 1;
                }
            }
        }
        Ok(())
    }

    /// All tiles in row order (each row group is read once).
    pub fn iter(&self) -> impl Iterator<Item = Result<Tile>> + '_ {
        (0..self.len()).map(|r| self.get(r))
    }
}
