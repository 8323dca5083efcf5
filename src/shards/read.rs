//! Reading a shard set: where every scan and training tile lives, and the records the trainer
//! and the evaluator take, with columns chosen by name. Bad data is an error naming the file and
//! column, never a panic: a raster with a class beyond its group's table is rejected here.

use super::manifest::{read_manifest, Manifest, Set, ShardKind};
use crate::consts::{BUILDING_RAYS, POLAR_SECTORS, TILE_BYTES, TILE_PX};
use crate::error::{Error, Result};
use crate::map::classes::Channel;
use crate::scan::lidar;
use crate::tiledb::Kind;
use crate::util::hash::verify_sha256;
use crate::util::parquet::{self, column, items};
use ::parquet::arrow::arrow_reader::{ArrowReaderMetadata, ParquetRecordBatchReaderBuilder};
use ::parquet::arrow::ProjectionMask;
use arrow_array::{FixedSizeBinaryArray, Float64Array, Int32Array, RecordBatch, StringArray};
use std::fs::File;
use std::path::{Path, PathBuf};

/// A scan as the trainer needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanRecord {
    pub seq: String,
    pub frame: i32,
    /// Polar cell per point (ρ index * 360 + φ index), sorted.
    pub cells: Vec<u32>,
    /// 8 features per point.
    pub features: Vec<[f32; 8]>,
    pub labels: Vec<u8>,
    pub vis_max_range: Vec<f32>,
    /// WGS84 position of the frame, when the shard set was built with a trajectory.
    pub lat_lon: Option<[f64; 2]>,
    /// East/north of the frame in the projection of its database, when known.
    pub east_north: Option<[f64; 2]>,
}

impl ScanRecord {
    /// A scan pre-processed here, as its shard row reads back: the points sorted by cell
    /// ([`lidar::Processed::sort_by_cell`]) first.
    pub fn from_processed(
        seq: &str,
        frame: i32,
        data: lidar::Processed,
        lat_lon: Option<[f64; 2]>,
        east_north: Option<[f64; 2]>,
    ) -> ScanRecord {
        ScanRecord {
            seq: seq.into(),
            frame,
            cells: data.grid.iter().map(lidar::polar_cell).collect(),
            features: data.features,
            labels: data.labels,
            vis_max_range: data.vis_max_range.to_vec(),
            lat_lon,
            east_north,
        }
    }
}

/// A tile of a shard set as the trainer and evaluator need it.
#[derive(Debug, Clone, PartialEq)]
pub struct TileRecord {
    pub tile_id: u64,
    pub seq: String,
    pub frame: i32,
    pub lat: f64,
    pub lon: f64,
    /// Metres in the database's projection.
    pub east_north: [f64; 2],
    /// `[3, 200, 200]` class raster.
    pub raster: Vec<u8>,
    pub vis_first_ring: [u16; POLAR_SECTORS],
    /// The Building descriptor's map side at the tile's exact position, from the footprints.
    pub building_rays: [f32; BUILDING_RAYS],
}

/// Where a tile lives in a shard set: its shard, row group and row within the group.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct TileLoc {
    pub path: PathBuf,
    pub group: usize,
    pub row: usize,
}

/// A database tile's WGS84 position and where it lives (what picking a training positive among
/// a road database's tiles needs, without their rasters).
#[derive(Debug, Clone, PartialEq)]
pub struct TilePlace {
    pub lat_lon: [f64; 2],
    pub loc: TileLoc,
}

/// A shard set opened for reading: which file and row group holds every scan and training tile.
pub struct ShardSet {
    pub dir: PathBuf,
    pub manifest: Manifest,
    /// (seq, frame) -> (scan shard, row group, row in group).
    scans: rustc_hash::FxHashMap<(String, i32), (PathBuf, usize, usize)>,
    /// (db, seq, frame) -> (tile shard, row group, row in group), for training tiles.
    tiles: rustc_hash::FxHashMap<(String, String, i32), (PathBuf, usize, usize)>,
    /// Parsed footers of the shards, so a read does not parse them again.
    footers: rustc_hash::FxHashMap<PathBuf, ArrowReaderMetadata>,
}

/// Read `columns` (by name) of the rows of row group `group` (all of the file's row groups when
/// `None`), with the file's already parsed footer if given.
fn read_columns(
    path: &Path,
    footer: Option<&ArrowReaderMetadata>,
    group: Option<usize>,
    columns: &[&str],
) -> Result<Vec<RecordBatch>> {
    let b = match footer {
        Some(m) => ParquetRecordBatchReaderBuilder::new_with_metadata(
            File::open(path).map_err(|e| Error::io(path, e))?,
            m.clone(),
        ),
        None => parquet::open(path)?,
    };
    let mask = ProjectionMask::columns(b.parquet_schema(), columns.iter().copied());
    let b = b.with_projection(mask).with_batch_size(1 << 20);
    let b = match group {
        Some(g) => b.with_row_groups(vec![g]),
        None => b,
    };
    let reader = b.build().map_err(parquet::error(path))?;
    reader.map(|r| r.map_err(parquet::arrow_error(path))).collect()
}

/// The one batch of a row group read by [`read_columns`].
fn one_batch(mut batches: Vec<RecordBatch>, path: &Path, group: usize) -> Result<RecordBatch> {
    if batches.is_empty() {
        return Err(Error::Invalid { path: path.into(), msg: format!("row group {group} is empty") });
    }
    Ok(batches.swap_remove(0))
}

/// Check a tile raster read from `path`: `[3, 200, 200]`, each channel's values within its class
/// group (0 is the background, `1..=n` the group's `n` classes), as the network's embeddings need.
fn check_raster(raster: &[u8], path: &Path, row: usize) -> Result<()> {
    if raster.len() != TILE_BYTES {
        return Err(Error::Invalid {
            path: path.into(),
            msg: format!("row {row}: column \"raster\" holds {} bytes, not {TILE_BYTES}", raster.len()),
        });
    }
    for (ch, plane) in Channel::ALL.iter().zip(raster.chunks_exact(TILE_PX * TILE_PX)) {
        let classes = ch.table().len();
        if let Some(&v) = plane.iter().find(|&&v| v as usize > classes) {
            return Err(Error::Invalid {
                path: path.into(),
                msg: format!(
                    "row {row}: column \"raster\", channel {}: class {v}, beyond the group's {classes} classes",
                    ch.name()
                ),
            });
        }
    }
    Ok(())
}

/// A `vis_first_ring` value (360 rings) of row `row` of `path`.
fn first_rings(r: &[u16], path: &Path, row: usize) -> Result<[u16; POLAR_SECTORS]> {
    r.try_into().map_err(|_| Error::Invalid {
        path: path.into(),
        msg: format!("row {row}: vis_first_ring has {} values, not {POLAR_SECTORS}", r.len()),
    })
}

/// (row group, row within it) of file row `row`.
fn locate(groups: &[usize], row: usize) -> (usize, usize) {
    let mut start = 0;
    for (g, &n) in groups.iter().enumerate() {
        if row < start + n {
            return (g, row - start);
        }
        start += n;
    }
    (groups.len(), 0)
}

impl ShardSet {
    /// Open a complete shard set: the schema version must match and every shard must exist.
    pub fn open(dir: &Path) -> Result<ShardSet> {
        let manifest = read_manifest(dir)?;
        if !manifest.complete {
            return Err(Error::Invalid {
                path: dir.join("manifest.json"),
                msg: "the shard set is incomplete (rerun opal-build shards)".into(),
            });
        }
        let (mut scans, mut tiles) = (rustc_hash::FxHashMap::default(), rustc_hash::FxHashMap::default());
        let mut footers = rustc_hash::FxHashMap::default();
        for e in &manifest.shards {
            let path = dir.join(&e.name);
            let file = File::open(&path).map_err(|e| Error::io(&path, e))?;
            let meta = ArrowReaderMetadata::load(&file, Default::default()).map_err(parquet::error(&path))?;
            let groups: Vec<usize> = meta.metadata().row_groups().iter().map(|g| g.num_rows() as usize).collect();
            footers.insert(path.clone(), meta);
            let mut row = 0usize;
            match e.kind {
                ShardKind::Scan => {
                    for b in read_columns(&path, footers.get(&path), None, &["seq", "frame"])? {
                        let (seq, frame) =
                            (column::<StringArray>(&b, "seq", &path)?, column::<Int32Array>(&b, "frame", &path)?);
                        for i in 0..b.num_rows() {
                            let (g, k) = locate(&groups, row);
                            scans.insert((seq.value(i).to_string(), frame.value(i)), (path.clone(), g, k));
                            row += 1;
                        }
                    }
                }
                ShardKind::Tile => {
                    for b in read_columns(&path, footers.get(&path), None, &["db", "kind", "seq", "frame"])? {
                        let (db, kind) =
                            (column::<StringArray>(&b, "db", &path)?, column::<StringArray>(&b, "kind", &path)?);
                        let (seq, frame) =
                            (column::<StringArray>(&b, "seq", &path)?, column::<Int32Array>(&b, "frame", &path)?);
                        for i in 0..b.num_rows() {
                            if kind.value(i) == Kind::Train.name() {
                                let (g, k) = locate(&groups, row);
                                tiles.insert(
                                    (db.value(i).into(), seq.value(i).into(), frame.value(i)),
                                    (path.clone(), g, k),
                                );
                            }
                            row += 1;
                        }
                    }
                }
                ShardKind::Table => {}
            }
        }
        Ok(ShardSet { dir: dir.into(), manifest, scans, tiles, footers })
    }

    /// The frames of `seq` that have a scan, sorted.
    pub fn frames(&self, seq: &str) -> Vec<i32> {
        let mut f: Vec<i32> = self.scans.keys().filter(|k| k.0 == seq).map(|k| k.1).collect();
        f.sort();
        f
    }

    /// The WGS84 position of every scan of `seq` (`None` where the set has none), by frame,
    /// read without the points.
    pub fn scan_positions(&self, seq: &str) -> Result<rustc_hash::FxHashMap<i32, Option<[f64; 2]>>> {
        use arrow_array::Array;
        let mut paths: Vec<&PathBuf> = self.scans.iter().filter(|(k, _)| k.0 == seq).map(|(_, v)| &v.0).collect();
        paths.sort();
        paths.dedup();
        let mut out = rustc_hash::FxHashMap::default();
        for path in paths {
            for b in read_columns(path, self.footers.get(path), None, &["seq", "frame", "lat", "lon"])? {
                let (seqs, frame) = (column::<StringArray>(&b, "seq", path)?, column::<Int32Array>(&b, "frame", path)?);
                let (lat, lon) = (column::<Float64Array>(&b, "lat", path)?, column::<Float64Array>(&b, "lon", path)?);
                for i in (0..b.num_rows()).filter(|&i| seqs.value(i) == seq) {
                    let ll = (lat.is_valid(i) && lon.is_valid(i)).then(|| [lat.value(i), lon.value(i)]);
                    out.insert(frame.value(i), ll);
                }
            }
        }
        Ok(out)
    }

    /// The scan of (seq, frame).
    pub fn scan(&self, seq: &str, frame: i32) -> Result<ScanRecord> {
        use arrow_array::{Array, FixedSizeListArray, Float32Array, ListArray, UInt32Array, UInt8Array};
        let (path, g, k) = self.scans.get(&(seq.to_string(), frame)).ok_or_else(|| Error::Invalid {
            path: self.dir.clone(),
            msg: format!("no scan of seq {seq} frame {frame}"),
        })?;
        let columns = ["lat", "lon", "east", "north", "cell", "features", "labels", "vis_max_range"];
        let b = one_batch(read_columns(path, self.footers.get(path), Some(*g), &columns)?, path, *g)?;
        let pair = |x: &str, y: &str| -> Result<Option<[f64; 2]>> {
            let (x, y) = (column::<Float64Array>(&b, x, path)?, column::<Float64Array>(&b, y, path)?);
            Ok((x.is_valid(*k) && y.is_valid(*k)).then(|| [x.value(*k), y.value(*k)]))
        };
        let (lat_lon, east_north) = (pair("lat", "lon")?, pair("east", "north")?);
        let list = |name: &str| -> Result<_> { Ok(column::<ListArray>(&b, name, path)?.value(*k)) };
        let cells = list("cell")?;
        let cells = items::<UInt32Array>(cells.as_ref(), "cell", path)?.values().to_vec();
        let feats = list("features")?;
        let values = items::<Float32Array>(feats.as_ref(), "features", path)?.values();
        let (features, rest) = values.as_chunks::<8>();
        let labels = list("labels")?;
        let labels = items::<UInt8Array>(labels.as_ref(), "labels", path)?.values().to_vec();
        if !rest.is_empty() || features.len() != cells.len() || labels.len() != cells.len() {
            return Err(Error::Invalid {
                path: path.clone(),
                msg: format!(
                    "seq {seq} frame {frame}: {} cells, {} feature values and {} labels (8 features per point)",
                    cells.len(),
                    values.len(),
                    labels.len()
                ),
            });
        }
        let features = features.to_vec();
        let vis = column::<FixedSizeListArray>(&b, "vis_max_range", path)?.value(*k);
        let vis_max_range = items::<Float32Array>(vis.as_ref(), "vis_max_range", path)?.values().to_vec();
        Ok(ScanRecord { seq: seq.into(), frame, cells, features, labels, vis_max_range, lat_lon, east_north })
    }

    /// The set named `name` of the manifest.
    pub fn set(&self, name: &str) -> Result<&Set> {
        self.manifest.sets.iter().find(|s| s.name == name).ok_or_else(|| Error::Invalid {
            path: self.dir.join("manifest.json"),
            msg: format!(
                "no set {name:?} (the shard set has {})",
                self.manifest.sets.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", ")
            ),
        })
    }

    /// The frames of a `pairs` set that have both a scan and a training tile, sorted.
    pub fn pair_frames(&self, set: &Set) -> Vec<i32> {
        self.frames(&set.seq)
            .into_iter()
            .filter(|&f| self.tiles.contains_key(&(set.tiles.clone(), set.seq.clone(), f)))
            .collect()
    }

    /// Check every shard's sha256 against the manifest.
    pub fn verify(&self) -> Result<()> {
        self.manifest.shards.iter().try_for_each(|e| verify_sha256(&self.dir.join(&e.name), &e.sha256))
    }

    /// The tile shards of database `db`, in order.
    pub fn tile_shards(&self, db: &str) -> Vec<PathBuf> {
        let prefix = format!("tiles-{db}-");
        self.manifest
            .shards
            .iter()
            .filter(|e| e.kind == ShardKind::Tile && e.name.starts_with(&prefix))
            .map(|e| self.dir.join(&e.name))
            .collect()
    }

    /// Every tile of one tile shard (of database `db`), in file order.
    pub fn read_tile_shard(&self, path: &Path, db: &str) -> Result<Vec<TileRecord>> {
        use arrow_array::{FixedSizeListArray, Float32Array, UInt16Array, UInt64Array};
        let mut out = Vec::new();
        let columns = [
            "db",
            "tile_id",
            "seq",
            "frame",
            "lat",
            "lon",
            "east",
            "north",
            "raster",
            "building_rays",
            "vis_first_ring",
        ];
        for b in read_columns(path, self.footers.get(path), None, &columns)? {
            let dbs = column::<StringArray>(&b, "db", path)?;
            let id = column::<UInt64Array>(&b, "tile_id", path)?;
            let (seq, frame) = (column::<StringArray>(&b, "seq", path)?, column::<Int32Array>(&b, "frame", path)?);
            let (lat, lon) = (column::<Float64Array>(&b, "lat", path)?, column::<Float64Array>(&b, "lon", path)?);
            let (east, north) = (column::<Float64Array>(&b, "east", path)?, column::<Float64Array>(&b, "north", path)?);
            let raster = column::<FixedSizeBinaryArray>(&b, "raster", path)?;
            let rings = column::<FixedSizeListArray>(&b, "vis_first_ring", path)?;
            let rays = column::<FixedSizeListArray>(&b, "building_rays", path)?;
            for i in 0..b.num_rows() {
                if dbs.value(i) != db {
                    continue;
                }
                let r = rings.value(i);
                let vis_first_ring =
                    first_rings(items::<UInt16Array>(r.as_ref(), "vis_first_ring", path)?.values(), path, i)?;
                check_raster(raster.value(i), path, i)?;
                let r = rays.value(i);
                let building_rays = crate::tiledb::format::building_rays(
                    items::<Float32Array>(r.as_ref(), "building_rays", path)?.values(),
                    path,
                    i,
                )?;
                out.push(TileRecord {
                    tile_id: id.value(i),
                    seq: seq.value(i).into(),
                    frame: frame.value(i),
                    lat: lat.value(i),
                    lon: lon.value(i),
                    east_north: [east.value(i), north.value(i)],
                    raster: raster.value(i).to_vec(),
                    vis_first_ring,
                    building_rays,
                });
            }
        }
        Ok(out)
    }

    /// The training tile of (seq, frame) in database `db`: raster and first invisible rings.
    pub fn train_tile(&self, db: &str, seq: &str, frame: i32) -> Result<(Vec<u8>, [u16; POLAR_SECTORS])> {
        let (path, group, row) =
            self.tiles.get(&(db.to_string(), seq.to_string(), frame)).ok_or_else(|| Error::Invalid {
                path: self.dir.clone(),
                msg: format!("no training tile of seq {seq} frame {frame} in {db}"),
            })?;
        self.tile_at(&TileLoc { path: path.clone(), group: *group, row: *row })
    }

    /// Every tile of database `db` (any kind): its position and where it lives, in file order.
    pub fn tile_places(&self, db: &str) -> Result<Vec<TilePlace>> {
        let mut out = Vec::new();
        for path in self.tile_shards(db) {
            let groups: Vec<usize> = self
                .footers
                .get(&path)
                .map_or_else(Vec::new, |m| m.metadata().row_groups().iter().map(|g| g.num_rows() as usize).collect());
            let mut row = 0usize;
            for b in read_columns(&path, self.footers.get(&path), None, &["db", "lat", "lon"])? {
                let dbs = column::<StringArray>(&b, "db", &path)?;
                let (lat, lon) = (column::<Float64Array>(&b, "lat", &path)?, column::<Float64Array>(&b, "lon", &path)?);
                for i in 0..b.num_rows() {
                    if dbs.value(i) == db {
                        let (group, r) = locate(&groups, row);
                        let loc = TileLoc { path: path.clone(), group, row: r };
                        out.push(TilePlace { lat_lon: [lat.value(i), lon.value(i)], loc });
                    }
                    row += 1;
                }
            }
        }
        Ok(out)
    }

    /// The raster and first invisible rings of the tile at `loc`.
    pub fn tile_at(&self, loc: &TileLoc) -> Result<(Vec<u8>, [u16; POLAR_SECTORS])> {
        use arrow_array::{FixedSizeListArray, UInt16Array};
        let (path, g, k) = (&loc.path, loc.group, loc.row);
        let b =
            one_batch(read_columns(path, self.footers.get(path), Some(g), &["raster", "vis_first_ring"])?, path, g)?;
        if k >= b.num_rows() {
            return Err(Error::Invalid { path: path.clone(), msg: format!("row group {g} has no row {k}") });
        }
        let raster = column::<FixedSizeBinaryArray>(&b, "raster", path)?.value(k).to_vec();
        check_raster(&raster, path, k)?;
        let rings = column::<FixedSizeListArray>(&b, "vis_first_ring", path)?.value(k);
        Ok((raster, first_rings(items::<UInt16Array>(rings.as_ref(), "vis_first_ring", path)?.values(), path, k)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rasters_with_a_class_beyond_their_group_are_rejected() {
        let path = Path::new("tiles-db-00000.parquet");
        let mut raster = vec![0u8; TILE_BYTES];
        // the last class of every group is fine
        for (ch, plane) in Channel::ALL.iter().zip(raster.chunks_exact_mut(TILE_PX * TILE_PX)) {
            plane[17] = ch.table().len() as u8;
        }
        check_raster(&raster, path, 5).unwrap();
        // one past the ways' classes is not
        raster[TILE_PX * TILE_PX + 3] = Channel::Ways.table().len() as u8 + 1;
        let e = check_raster(&raster, path, 5).unwrap_err().to_string();
        assert!(e.contains("tiles-db-00000.parquet") && e.contains("row 5") && e.contains("ways"), "{e}");
        let e = check_raster(&raster[1..], path, 0).unwrap_err().to_string();
        assert!(e.contains("119999 bytes"), "{e}");
    }
}
