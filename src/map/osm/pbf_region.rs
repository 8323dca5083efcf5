//! Region-first `.osm.pbf` reading ([`super::region`]): memory bounded by what the regions
//! hold, not by the file.
//!
//! Pass 1 streams the file once in its sorted order: node blocks give every node's outcode
//! (kept as runs) and the coordinates, tagged nodes and props inside a region; way blocks give
//! every way's outcode (the AND of its nodes') and keep the ways that meet a region; relation
//! blocks keep the drawable multipolygons whose member ways meet one. Pass 2 reads the way
//! blocks that may hold member ways of a kept multipolygon not yet held, pass 3 the node blocks
//! that may hold nodes of kept ways outside every region (by the id ranges pass 1 saw). A file
//! not sorted (nodes, ways, relations, each by ascending id) is read whole and then cut to the
//! regions ([`super::region::retain`]): the same output, without the memory bound.

use super::pbf::{corrupt_block, degrees, each_node, guarded, way_members, Blocks, Numbered};
use super::physical::{Physical, Prop};
use super::region::{Code, Regions, Runs};
use super::{GeoBox, Multipolygon, OsmData, PoiNode, Way};
use crate::error::{Error, Result};
use crate::map::classes::{relation_class, WayClasses};
use crate::util::progress::Progress;
use osmpbf::PrimitiveBlock;
use rayon::prelude::*;
use rustc_hash::{FxHashMap as HashMap, FxHashSet as HashSet};
use std::path::Path;

/// The id ranges of a blob's nodes and ways, learnt in pass 1.
#[derive(Debug, Clone, Copy, Default)]
struct Spans {
    nodes: Option<(i64, i64)>,
    ways: Option<(i64, i64)>,
}

fn widen(span: &mut Option<(i64, i64)>, id: i64) {
    *span = Some(span.map_or((id, id), |(a, b)| (a.min(id), b.max(id))));
}

/// What one block's nodes give.
#[derive(Default)]
struct Nodes {
    codes: Vec<(i64, Code)>,
    inside: Vec<(i64, [f64; 2])>,
    pois: Vec<PoiNode>,
    props: Vec<Prop>,
    span: Option<(i64, i64)>,
    /// The box of the block's nodes.
    extent: Option<GeoBox>,
    off_globe: Option<(i64, f64, f64)>,
}

fn block_nodes(block: &PrimitiveBlock, regions: &Regions) -> Nodes {
    let mut out = Nodes::default();
    let visit = |id: i64, nlat: i64, nlon: i64, tags: &[(&str, &str)], out: &mut Nodes| {
        let (lat, lon) = (degrees(nlat), degrees(nlon));
        if !(lat.abs() <= 90.0 && lon.abs() <= 180.0) {
            out.off_globe.get_or_insert((id, lat, lon));
            return;
        }
        widen(&mut out.span, id);
        out.extent = Some(GeoBox::including(out.extent, lat, lon));
        let code = regions.code(lat, lon);
        out.codes.push((id, code));
        if regions.meets(code) {
            out.inside.push((id, [lat, lon]));
            let (poi, prop) = super::tagged_node(id, lat, lon, tags);
            out.pois.extend(poi);
            out.props.extend(prop);
        }
    };
    each_node(block, |id, lat, lon, tags| visit(id, lat, lon, tags, &mut out));
    out
}

/// What one block's ways give: every way's code, and the ways that meet a region.
#[derive(Default)]
struct Ways {
    codes: Vec<(i64, Code)>,
    kept: Vec<Way>,
    span: Option<(i64, i64)>,
}

fn way_of(way: &osmpbf::Way) -> Way {
    let tags: Vec<(&str, &str)> = way.tags().collect();
    Way { id: way.id(), refs: way.refs().collect(), classes: WayClasses::of(&tags), physical: Physical::of(&tags) }
}

fn block_ways(block: &PrimitiveBlock, regions: &Regions, nodes: &Runs) -> Ways {
    let mut out = Ways::default();
    for way in block.groups().flat_map(|g| g.ways()) {
        widen(&mut out.span, way.id());
        let code = nodes.and(way.refs());
        out.codes.push((way.id(), code));
        if regions.meets(code) {
            out.kept.push(way_of(&way));
        }
    }
    out
}

/// What one block's relations give: the drawable multipolygons that meet a region, their
/// count, and a relation with a member of unknown type.
#[derive(Default)]
struct Relations {
    kept: Vec<Multipolygon>,
    count: u64,
    bad: Option<i64>,
}

fn block_relations(block: &PrimitiveBlock, regions: &Regions, ways: &Runs) -> Relations {
    let mut out = Relations::default();
    let mut tags = Vec::new();
    for rel in block.groups().flat_map(|g| g.relations()) {
        out.count += 1;
        tags.clear();
        tags.extend(rel.tags());
        let Some(class) = relation_class(&tags) else { continue };
        let Some(members) = way_members(&rel) else {
            out.bad = Some(rel.id());
            return out;
        };
        if regions.meets(ways.and(members.iter().map(|m| m.0))) {
            out.kept.push(Multipolygon { id: rel.id(), class, members, physical: Physical::of(&tags) });
        }
    }
    out
}

/// Pass 1's state, carried from chunk to chunk.
#[derive(Default)]
struct Stream {
    nodes: Runs,
    ways: Runs,
    coords: HashMap<i64, [f64; 2]>,
    data: OsmData,
    kept_ways: Vec<Way>,
    spans: Vec<Spans>,
    seen_ways: bool,
    seen_relations: bool,
    unsorted: bool,
}

impl Stream {
    fn chunk(&mut self, path: &Path, regions: &Regions, blocks: &[Numbered]) -> Result<()> {
        if self.unsorted {
            return Ok(());
        }
        let max = blocks.iter().map(|b| b.0 + 1).max().unwrap_or(0);
        if self.spans.len() < max {
            self.spans.resize(max, Spans::default());
        }
        let nodes: Vec<_> = blocks.par_iter().map(|&(i, b)| (i, guarded(|| block_nodes(b, regions)))).collect();
        for (i, n) in nodes {
            let n = n.ok_or_else(|| corrupt_block(path, i))?;
            if let Some((id, lat, lon)) = n.off_globe {
                return Err(Error::Element {
                    path: path.into(),
                    element: format!("node {id}"),
                    msg: format!("latitude {lat}, longitude {lon}: not on the globe"),
                });
            }
            if n.span.is_some() && self.seen_ways {
                self.unsorted = true;
            }
            self.data.counts.nodes += n.codes.len() as u64;
            self.unsorted |= !n.codes.iter().all(|&(id, code)| self.nodes.push(id, code));
            self.spans[i].nodes = n.span;
            if let Some(b) = n.extent {
                let e = GeoBox::including(self.data.file_extent, b.min_lat, b.min_lon);
                self.data.file_extent = Some(GeoBox::including(Some(e), b.max_lat, b.max_lon));
            }
            self.coords.extend(n.inside);
            self.data.nodes.extend(n.pois);
            self.data.props.extend(n.props);
        }
        let nodes = &self.nodes;
        let ways: Vec<_> = blocks.par_iter().map(|&(i, b)| (i, guarded(|| block_ways(b, regions, nodes)))).collect();
        for (i, w) in ways {
            let w = w.ok_or_else(|| corrupt_block(path, i))?;
            if w.span.is_some() {
                self.unsorted |= self.seen_relations;
                self.seen_ways = true;
            }
            self.data.counts.ways += w.codes.len() as u64;
            self.unsorted |= !w.codes.iter().all(|&(id, code)| self.ways.push(id, code));
            self.spans[i].ways = w.span;
            self.kept_ways.extend(w.kept);
        }
        let ways = &self.ways;
        let rels: Vec<_> =
            blocks.par_iter().map(|&(i, b)| (i, guarded(|| block_relations(b, regions, ways)))).collect();
        for (i, r) in rels {
            let r = r.ok_or_else(|| corrupt_block(path, i))?;
            if let Some(id) = r.bad {
                return Err(Error::Element {
                    path: path.into(),
                    element: format!("relation {id}"),
                    msg: "a member of unknown type (a member is a node, a way or a relation)".into(),
                });
            }
            self.seen_relations |= r.count > 0;
            self.data.counts.relations += r.count;
            self.data.relations.extend(r.kept);
        }
        Ok(())
    }
}

/// Whether some id of `sorted` lies in `span`.
fn any_in(sorted: &[i64], span: Option<(i64, i64)>) -> bool {
    span.is_some_and(|(a, b)| sorted.get(sorted.partition_point(|&x| x < a)).is_some_and(|&x| x <= b))
}

/// Read what `regions` need of the PBF file `path`.
pub(super) fn read(path: &Path, regions: &Regions) -> Result<OsmData> {
    let size = std::fs::metadata(path).map_err(|e| Error::io(path, e))?.len();
    let progress = Progress::new("read MiB", size >> 20);
    let mut source = Blocks::streamed(path, &progress);
    let n = regions.boxes().len();
    let mut s = Stream { nodes: Runs::new(n), ways: Runs::new(n), ..Stream::default() };
    source.each_chunk(&|_| true, &mut |blocks| s.chunk(path, regions, blocks))?;
    progress.finish();
    s.data.bounds = source.bounds;
    // the later passes read few blobs
    let quiet = Progress::hidden();
    source = Blocks::streamed(path, &quiet);
    if s.unsorted {
        return Ok(super::region::retain(super::pbf::read(path)?, regions));
    }
    // pass 2: member ways of the kept multipolygons that pass 1 did not keep
    let held: HashSet<i64> = s.kept_ways.iter().map(|w| w.id).collect();
    let mut missing: Vec<i64> =
        s.data.relations.iter().flat_map(|r| r.members.iter().map(|m| m.0)).filter(|id| !held.contains(id)).collect();
    missing.sort_unstable();
    missing.dedup();
    if !missing.is_empty() {
        let wanted = |i: usize| s.spans.get(i).is_some_and(|sp| any_in(&missing, sp.ways));
        let members = |b: &PrimitiveBlock| -> Vec<Way> {
            let ways = b.groups().flat_map(|g| g.ways());
            ways.filter(|w| missing.binary_search(&w.id()).is_ok()).map(|w| way_of(&w)).collect()
        };
        for (i, ways) in source.map(&wanted, &|b| guarded(|| members(b)))? {
            s.kept_ways.extend(ways.ok_or_else(|| corrupt_block(path, i))?);
        }
    }
    let ways = super::region::in_reading_order(std::mem::take(&mut s.kept_ways), &s.data.relations);
    // pass 3: the nodes of the kept ways outside every region
    let mut outside: Vec<i64> =
        ways.iter().flat_map(|w| w.refs.iter().copied()).filter(|id| !s.coords.contains_key(id)).collect();
    outside.sort_unstable();
    outside.dedup();
    let mut coords = HashMap::with_capacity_and_hasher(s.coords.len() + outside.len(), Default::default());
    if !outside.is_empty() {
        let wanted = |i: usize| s.spans.get(i).is_some_and(|sp| any_in(&outside, sp.nodes));
        let fetch = |b: &PrimitiveBlock| -> Vec<(i64, [f64; 2])> {
            let mut out = Vec::new();
            each_node(b, |id, lat, lon, _| {
                if outside.binary_search(&id).is_ok() {
                    out.push((id, [degrees(lat), degrees(lon)]));
                }
            });
            out
        };
        for (i, found) in source.map(&wanted, &|b| guarded(|| fetch(b)))? {
            coords.extend(found.ok_or_else(|| corrupt_block(path, i))?);
        }
    }
    let used: HashSet<i64> = ways.iter().flat_map(|w| w.refs.iter().copied()).collect();
    coords.extend(s.coords.into_iter().filter(|(id, _)| used.contains(id)));
    s.data.ways = ways;
    s.data.coords = coords;
    s.data.path = path.into();
    Ok(s.data)
}
