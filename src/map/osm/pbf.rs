//! `.osm.pbf` reader: blobs are decoded in parallel (rayon), in chunks so memory stays bounded,
//! and results are kept in file order.
//!
//! Pass 1 decodes every blob, keeps drawable ways and drawable multipolygons, and learns which
//! blobs hold nodes and ways. Pass 1b (only when a multipolygon uses ways that are not drawable
//! themselves) re-reads the way blobs for those member ways. Pass 2 reads only the node blobs,
//! keeping classified tagged nodes and the coordinates of the nodes the kept ways reference.

use super::pbf_blob::{Framing, StoredBlob};
use super::physical::{Physical, Prop};
use super::{Collector, GeoBox, Multipolygon, OsmData, PoiNode, Way};
use crate::error::{Error, Result};
use crate::map::classes::{relation_class, WayClasses};
use crate::util::progress::Progress;
use osmpbf::{BlobDecode, PrimitiveBlock};
use rayon::prelude::*;
use rustc_hash::{FxHashMap as HashMap, FxHashSet as HashSet};
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

/// Blobs decoded together per thread: memory holds about this many decompressed blocks per
/// thread, enough to keep every thread busy.
const BLOBS_PER_THREAD: usize = 2;

/// Blobs decoded together.
fn chunk_len() -> usize {
    BLOBS_PER_THREAD * rayon::current_num_threads().max(2)
}

/// What a blob holds, learnt in the first pass.
#[derive(Debug, Clone, Copy, Default)]
struct BlobKinds {
    nodes: bool,
    ways: bool,
}

/// Files up to this size keep their decoded blocks in memory between passes, so each blob is
/// inflated and parsed once; larger files are streamed again for every pass.
const CACHE_LIMIT: u64 = 64 << 20;

/// The blocks of a PBF file, decoded in parallel and handed out in file order.
pub(super) struct Blocks<'p> {
    path: &'p Path,
    /// The header's bbox, once the header blob has been read.
    pub(super) bounds: Option<GeoBox>,
    keep: bool,
    cache: Option<Vec<(usize, PrimitiveBlock)>>,
    /// Where a streamed pass reports the MiB of the file it has read.
    progress: Option<&'p Progress>,
}

/// A decoded block and the index of its blob in the file.
pub(super) type Numbered<'b> = (usize, &'b PrimitiveBlock);

/// One decoded blob.
enum Decoded {
    Data(usize, PrimitiveBlock),
    Header(Option<GeoBox>),
    Other,
}

impl<'p> Blocks<'p> {
    pub(super) fn new(path: &'p Path) -> Result<Blocks<'p>> {
        let size = std::fs::metadata(path).map_err(|e| Error::io(path, e))?.len();
        Ok(Blocks { path, bounds: None, keep: size <= CACHE_LIMIT, cache: None, progress: None })
    }

    /// Blocks that are never kept between passes (a reader whose later passes read few blobs);
    /// each pass reports the MiB it has read to `progress`.
    pub(super) fn streamed(path: &'p Path, progress: &'p Progress) -> Blocks<'p> {
        Blocks { path, bounds: None, keep: false, cache: None, progress: Some(progress) }
    }

    /// Map the blocks for which `wanted(blob_index)` holds with `f`, in parallel; results in
    /// file order.
    pub(super) fn map<T: Send>(
        &mut self,
        wanted: &(dyn Fn(usize) -> bool + Sync),
        f: &(dyn Fn(&PrimitiveBlock) -> T + Sync),
    ) -> Result<Vec<(usize, T)>> {
        let mut out = Vec::new();
        self.each_chunk(wanted, &mut |blocks| {
            out.extend(blocks.par_iter().map(|&(i, b)| (i, f(b))).collect::<Vec<_>>());
            Ok(())
        })?;
        Ok(out)
    }

    /// Hand the blocks for which `wanted(blob_index)` holds to `sink` in file order, a chunk of
    /// up to [`chunk_len`] blocks at a time (decoded in parallel), so that what `sink` learns from
    /// one chunk can decide how it treats the next.
    pub(super) fn each_chunk(
        &mut self,
        wanted: &(dyn Fn(usize) -> bool + Sync),
        sink: &mut dyn FnMut(&[Numbered]) -> Result<()>,
    ) -> Result<()> {
        if let Some(cache) = &self.cache {
            let blocks: Vec<(usize, &PrimitiveBlock)> =
                cache.iter().filter(|(i, _)| wanted(*i)).map(|(i, b)| (*i, b)).collect();
            return blocks.chunks(chunk_len()).try_for_each(sink);
        }
        let path = self.path;
        let file = File::open(path).map_err(|e| Error::io(path, e))?;
        let reader = Framing::new(BufReader::with_capacity(1 << 20, file));
        let mut cache = Vec::new();
        let chunk_len = chunk_len();
        let mut chunk = Vec::with_capacity(chunk_len);
        let mut index = 0usize;
        let keep = self.keep;
        let mut decode_chunk = |chunk: &mut Vec<(usize, StoredBlob)>, bounds: &mut Option<GeoBox>| -> Result<()> {
            let decoded: Vec<Result<Decoded>> = chunk
                .par_iter()
                .map(|(i, stored)| {
                    if !stored.is_osm() {
                        return Ok(Decoded::Other);
                    }
                    let err = |(offset, msg)| Error::Pbf { path: path.into(), offset, msg };
                    let blob = stored.inflate().map_err(err)?;
                    Ok(match blob.decode().map_err(|e| err((stored.offset, e.to_string())))? {
                        BlobDecode::OsmData(block) => Decoded::Data(*i, block),
                        // osmpbf's `top` is the minimum latitude; order the fields ourselves.
                        BlobDecode::OsmHeader(h) => Decoded::Header(h.bbox().map(|b| GeoBox {
                            min_lat: b.top.min(b.bottom),
                            max_lat: b.top.max(b.bottom),
                            min_lon: b.left.min(b.right),
                            max_lon: b.left.max(b.right),
                        })),
                        BlobDecode::Unknown(_) => Decoded::Other,
                    })
                })
                .collect();
            chunk.clear();
            let mut blocks = Vec::with_capacity(decoded.len());
            for d in decoded {
                match d? {
                    Decoded::Data(i, block) => blocks.push((i, block)),
                    Decoded::Header(b) => *bounds = b,
                    Decoded::Other => {}
                }
            }
            sink(&blocks.iter().map(|(i, b)| (*i, b)).collect::<Vec<_>>())?;
            if keep {
                cache.extend(blocks);
            }
            Ok(())
        };
        let mut bounds = self.bounds;
        let mut reported = 0;
        for blob in reader {
            let blob = blob.map_err(|(offset, msg)| Error::Pbf { path: path.into(), offset, msg })?;
            if let Some(p) = self.progress.filter(|_| blob.offset >> 20 > reported) {
                p.inc((blob.offset >> 20) - reported);
                reported = blob.offset >> 20;
            }
            if wanted(index) {
                chunk.push((index, blob));
            }
            index += 1;
            if chunk.len() == chunk_len {
                decode_chunk(&mut chunk, &mut bounds)?;
            }
        }
        decode_chunk(&mut chunk, &mut bounds)?;
        if index == 0 {
            return Err(Error::NotOsm { path: path.into(), reason: "no PBF blob could be read".into() });
        }
        self.bounds = bounds;
        if keep {
            self.cache = Some(cache);
        }
        Ok(())
    }
}

/// What pass 1 extracts from one block.
#[derive(Default)]
struct WaysAndRelations {
    kinds: BlobKinds,
    ways: Vec<Way>,
    relations: Vec<Multipolygon>,
    n_ways: u64,
    n_relations: u64,
    /// A relation with a member of unknown type, by id.
    bad_relation: Option<i64>,
}

/// The way members of a relation with their roles; `None` when a member's type is none of node,
/// way and relation: osmpbf's member iterator panics on such a member (it unwraps the enum).
pub(super) fn way_members(rel: &osmpbf::Relation) -> Option<Vec<(i64, super::Role)>> {
    guarded(|| {
        rel.members()
            .filter(|m| m.member_type == osmpbf::RelMemberType::Way)
            .filter_map(|m| super::role(m.role().unwrap_or("")).map(|r| (m.member_id, r)))
            .collect()
    })
}

/// `f()`, or `None` where it panics: osmpbf's iterators panic on some corrupt blocks (an enum
/// they unwrap; delta-coded ids and coordinates that overflow, where overflow checks are on, as
/// in the `ci` profile). [`quiet_reader_panics`] keeps the caught panic off stderr.
pub(super) fn guarded<T>(f: impl FnOnce() -> T) -> Option<T> {
    let outer = GUARDED.replace(true);
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    GUARDED.set(outer);
    r.ok()
}

/// The error of a block whose decoding panicked (see [`guarded`]).
pub(super) fn corrupt_block(path: &Path, blob: usize) -> Error {
    Error::Invalid {
        path: path.into(),
        msg: format!(
            "PBF blob {blob} (from 0, the header's first): a corrupt block (an id, coordinate or delta beyond 64 bits)"
        ),
    }
}

thread_local! {
    /// This thread is in a call [`guarded`] guards.
    static GUARDED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Keep the panics that [`guarded`] catches off stderr (every other panic is reported as
/// before). For binaries: the hook is process-wide.
pub fn quiet_reader_panics() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !GUARDED.get() {
            default(info)
        }
    }));
}

fn pass_ways(block: &PrimitiveBlock) -> WaysAndRelations {
    let mut out = WaysAndRelations::default();
    let mut tags = Vec::new();
    for group in block.groups() {
        if group.nodes().len() > 0 || group.dense_nodes().len() > 0 {
            out.kinds.nodes = true;
        }
        for way in group.ways() {
            out.kinds.ways = true;
            out.n_ways += 1;
            tags.clear();
            tags.extend(way.tags());
            let classes = WayClasses::of(&tags);
            if classes.drawable() {
                out.ways.push(Way { id: way.id(), refs: way.refs().collect(), classes, physical: Physical::of(&tags) });
            }
        }
        for rel in group.relations() {
            out.n_relations += 1;
            tags.clear();
            tags.extend(rel.tags());
            if let Some(class) = relation_class(&tags) {
                let Some(members) = way_members(&rel) else {
                    out.bad_relation = Some(rel.id());
                    return out;
                };
                out.relations.push(Multipolygon { id: rel.id(), class, members, physical: Physical::of(&tags) });
            }
        }
    }
    out
}

/// What pass 2 extracts from one block.
#[derive(Default)]
struct Nodes {
    pois: Vec<PoiNode>,
    props: Vec<Prop>,
    coords: Vec<(i64, [f64; 2])>,
    n_nodes: u64,
    /// The first node whose coordinates are not a latitude and longitude: id, lat, lon.
    off_globe: Option<(i64, f64, f64)>,
}

/// Every node of a block (dense and plain) with its id, nanodegrees and tags, in order.
pub(super) fn each_node(block: &PrimitiveBlock, mut f: impl FnMut(i64, i64, i64, &[(&str, &str)])) {
    let mut tags = Vec::new();
    for group in block.groups() {
        for n in group.dense_nodes() {
            tags.clear();
            tags.extend(n.tags());
            f(n.id(), n.nano_lat(), n.nano_lon(), &tags);
        }
        for n in group.nodes() {
            tags.clear();
            tags.extend(n.tags());
            f(n.id(), n.nano_lat(), n.nano_lon(), &tags);
        }
    }
}

/// Degrees from nanodegrees, correctly rounded: the same double as parsing the decimal text
/// (`47.1365000`) the XML writer prints, so PBF and XML inputs give identical coordinates.
pub(super) fn degrees(nano: i64) -> f64 {
    nano as f64 / 1e9
}

pub(super) fn read(path: &Path) -> Result<OsmData> {
    let mut source = Blocks::new(path)?;
    // Pass 1: ways and relations.
    let blocks = source.map(&|_| true, &|b| guarded(|| pass_ways(b)))?;
    let n_blobs = blocks.iter().map(|(i, _)| i + 1).max().unwrap_or(0);
    let mut kinds = vec![BlobKinds::default(); n_blobs];
    let mut col = Collector::default();
    for (i, b) in blocks {
        let b = b.ok_or_else(|| corrupt_block(path, i))?;
        if let Some(id) = b.bad_relation {
            return Err(Error::Element {
                path: path.into(),
                element: format!("relation {id}"),
                msg: "a member of unknown type (a member is a node, a way or a relation)".into(),
            });
        }
        kinds[i] = b.kinds;
        col.data.counts.ways += b.n_ways;
        col.data.counts.relations += b.n_relations;
        col.data.ways.extend(b.ways);
        col.data.relations.extend(b.relations);
    }
    // Pass 1b: member ways that are not drawable themselves, appended in file order.
    let have: HashSet<i64> = col.data.ways.iter().map(|w| w.id).collect();
    let missing: HashSet<i64> = col.member_ways().into_iter().filter(|id| !have.contains(id)).collect();
    if !missing.is_empty() {
        let members = |block: &PrimitiveBlock| -> Vec<Way> {
            let mut tags = Vec::new();
            let mut out = Vec::new();
            for way in block.groups().flat_map(|g| g.ways().collect::<Vec<_>>()) {
                if missing.contains(&way.id()) {
                    tags.clear();
                    tags.extend(way.tags());
                    out.push(Way {
                        id: way.id(),
                        refs: way.refs().collect(),
                        classes: WayClasses::of(&tags),
                        physical: Physical::of(&tags),
                    });
                }
            }
            out
        };
        let wanted = |i: usize| kinds.get(i).is_none_or(|k| k.ways);
        for (i, ways) in source.map(&wanted, &|b| guarded(|| members(b)))? {
            col.data.ways.extend(ways.ok_or_else(|| corrupt_block(path, i))?);
        }
    }

    // Pass 2: nodes, only in the blocks that have any.
    let needed: HashSet<i64> = col.data.ways.iter().flat_map(|w| w.refs.iter().copied()).collect();
    let node_pass = |block: &PrimitiveBlock| {
        let mut out = Nodes::default();
        let visit = |id: i64, nlat: i64, nlon: i64, tags: &[(&str, &str)], out: &mut Nodes| {
            out.n_nodes += 1;
            let (lat, lon) = (degrees(nlat), degrees(nlon));
            if !(lat.abs() <= 90.0 && lon.abs() <= 180.0) {
                out.off_globe.get_or_insert((id, lat, lon));
                return;
            }
            if needed.contains(&id) {
                out.coords.push((id, [lat, lon]));
            }
            let (poi, prop) = super::tagged_node(id, lat, lon, tags);
            out.pois.extend(poi);
            out.props.extend(prop);
        };
        each_node(block, |id, lat, lon, tags| visit(id, lat, lon, tags, &mut out));
        out
    };
    let wanted = |i: usize| kinds.get(i).is_none_or(|k| k.nodes);
    let mut coords = HashMap::with_capacity_and_hasher(needed.len(), Default::default());
    for (i, b) in source.map(&wanted, &|b| guarded(|| node_pass(b)))? {
        let b = b.ok_or_else(|| corrupt_block(path, i))?;
        if let Some((id, lat, lon)) = b.off_globe {
            return Err(Error::Element {
                path: path.into(),
                element: format!("node {id}"),
                msg: format!("latitude {lat}, longitude {lon}: not on the globe"),
            });
        }
        col.data.counts.nodes += b.n_nodes;
        col.data.nodes.extend(b.pois);
        col.data.props.extend(b.props);
        coords.extend(b.coords);
    }
    col.data.coords = coords;
    col.data.bounds = source.bounds;
    col.data.path = path.into();
    Ok(col.data)
}
