//! Map data in the region's East-North frame: the classified nodes, lines and areas that the
//! rasteriser draws (`maploc/osm/data.py`, spec §2.5).
//!
//! Differences from the reference, on purpose:
//! - node references to nodes absent from the file are dropped and counted (the reference
//!   raises `KeyError`; its goldens were made by deleting those references);
//! - relation and way ids live in separate lists, so equal ids never collide;
//! - relation outers are outers and inners are inners (the reference swaps them; no pixel
//!   changes, since all rings are filled together and every building ring is outlined);
//! - rings are glued in member order (the reference pops from a Python set), which gives the
//!   same rings whenever the members form closed rings;
//! - an element that touches the region with a node outside the ±25 km projection domain is an
//!   error (the reference silently puts such nodes at (0, 0)); elements that do not touch the
//!   region are dropped before that check.

use crate::error::{Error, Result};
use crate::geo::projection::{in_domain, Projection};
use crate::map::classes::{Class, WayKind};
use crate::map::multipolygon::{self, Areas};
use crate::map::osm::{Multipolygon, OsmData, Role};
use geo::{coord, Coord, Intersects, Rect};
use rustc_hash::FxHashMap as HashMap;

/// A point element: one pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct MapNode {
    pub id: i64,
    pub class: Class,
    pub xy: Coord,
}

/// A line element: a 1-px polyline through its nodes.
#[derive(Debug, Clone, PartialEq)]
pub struct MapLine {
    pub id: i64,
    pub class: Class,
    /// The OSM node ids of the vertices (absent references removed).
    pub nodes: Vec<i64>,
    pub xy: Vec<Coord>,
}

/// An area: its rings filled together by even-odd (the reference), or as a polygon with holes.
#[derive(Debug, Clone, PartialEq)]
pub struct MapArea {
    /// The id of the closed way or of the multipolygon relation (see `relation`).
    pub id: i64,
    pub relation: bool,
    pub class: Class,
    /// How many of `rings` are outer rings.
    pub outers: usize,
    /// Outer rings first, then inner rings.
    pub rings: Vec<Vec<Coord>>,
    /// `--areas osmium`: each ring's nesting depth (even: filled, odd: a hole), drawn by
    /// [`crate::map::raster::fill_nested`]. `None`: all rings in one even-odd fill.
    pub nesting: Option<Vec<u32>>,
}

/// What building the map data did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MapStats {
    /// Node references of kept ways whose node is absent from the file (dropped).
    pub absent_refs: u64,
    /// Ways that had at least one absent reference.
    pub ways_with_absent_refs: u64,
    /// Drawable elements outside the region (dropped).
    pub outside_region: u64,
}

/// The drawable elements of a region, in metres East/North of the projection origin.
#[derive(Debug, Clone, Default)]
pub struct MapData {
    pub nodes: Vec<MapNode>,
    pub lines: Vec<MapLine>,
    pub areas: Vec<MapArea>,
    pub stats: MapStats,
}

/// `glue`: join open member ways that share end nodes into rings.
fn glue(ways: Vec<&[i64]>) -> Vec<Vec<i64>> {
    let mut result = Vec::new();
    let mut todo: Vec<Vec<i64>> = Vec::new();
    for w in ways {
        if w.first() == w.last() {
            result.push(w.to_vec());
        } else if !todo.iter().any(|t| t == w) {
            todo.push(w.to_vec());
        }
    }
    while !todo.is_empty() {
        let nodes = todo.remove(0);
        let found = todo.iter().enumerate().find_map(|(i, other)| try_to_glue(&nodes, other).map(|g| (i, g)));
        match found {
            Some((i, glued)) => {
                todo.remove(i);
                if glued.first() == glued.last() {
                    result.push(glued);
                } else if !todo.contains(&glued) {
                    todo.insert(0, glued);
                }
            }
            None => result.push(nodes),
        }
    }
    result
}

/// `try_to_glue`: the combined chain if the two chains share an end node.
fn try_to_glue(nodes: &[i64], other: &[i64]) -> Option<Vec<i64>> {
    let (n0, n1) = (nodes[0], nodes[nodes.len() - 1]);
    let (o0, o1) = (other[0], other[other.len() - 1]);
    let mut out = Vec::with_capacity(nodes.len() + other.len());
    if n0 == o0 {
        out.extend(other[1..].iter().rev());
        out.extend(nodes);
    } else if n0 == o1 {
        out.extend(&other[..other.len() - 1]);
        out.extend(nodes);
    } else if n1 == o1 {
        out.extend(nodes);
        out.extend(other[..other.len() - 1].iter().rev());
    } else if n1 == o0 {
        out.extend(nodes);
        out.extend(&other[1..]);
    } else {
        return None;
    }
    Some(out)
}

/// The reference's rings of a relation: its outer members glued, then its inner ones, and how
/// many are outer; `None` without outer members.
fn reference_rings(rel: &Multipolygon, resolved: &HashMap<i64, Vec<i64>>) -> Option<(Vec<Vec<i64>>, usize)> {
    let members = |role: Role| -> Vec<&[i64]> {
        rel.members
            .iter()
            .filter(|m| m.1 == role)
            .filter_map(|m| resolved.get(&m.0))
            .filter(|r| !r.is_empty())
            .map(|r| r.as_slice())
            .collect()
    };
    let (outer, inner) = (members(Role::Outer), members(Role::Inner));
    if outer.is_empty() {
        return None;
    }
    let outer = glue(outer);
    let outers = outer.len();
    Some((outer.into_iter().chain(glue(inner)).collect(), outers))
}

/// OSM's rings of a relation: every member way glued, whatever its role, each ring once (which
/// are holes, the geometry decides: [`nested_area`]).
fn osmium_rings(rel: &Multipolygon, resolved: &HashMap<i64, Vec<i64>>) -> Vec<Vec<i64>> {
    let ways: Vec<&[i64]> = multipolygon::ring_members(rel)
        .iter()
        .filter_map(|id| resolved.get(id))
        .filter(|r| !r.is_empty())
        .map(|r| r.as_slice())
        .collect();
    multipolygon::distinct_rings(glue(ways))
}

/// A relation's area with its rings in the order the geometry gives them: the filled rings (even
/// nesting depth) first, then the holes.
fn nested_area(id: i64, class: Class, rings: Vec<Vec<Coord>>) -> MapArea {
    let depth = multipolygon::nesting(&rings);
    let mut order: Vec<usize> = (0..rings.len()).collect();
    order.sort_by_key(|&i| depth[i] % 2);
    let outers = depth.iter().filter(|d| *d % 2 == 0).count();
    let nesting = Some(order.iter().map(|&i| depth[i]).collect());
    let mut rings: Vec<Option<Vec<Coord>>> = rings.into_iter().map(Some).collect();
    let rings = order.iter().map(|&i| rings[i].take().expect("each ring once")).collect();
    MapArea { id, relation: true, class, outers, rings, nesting }
}

/// Projects the nodes of elements and decides whether they belong to the region.
struct Placer<'a> {
    osm: &'a OsmData,
    proj: &'a Projection,
    region: Rect,
}

impl Placer<'_> {
    fn xy(&self, id: i64) -> Coord {
        let [lat, lon] = self.osm.coords[&id];
        let [x, y] = self.proj.project_unchecked(lat, lon);
        coord! { x: x, y: y }
    }

    /// The projected points if the element's bounding box touches the region, `None` if it does
    /// not, an error if it does and one of its nodes is outside the projection domain.
    fn place(&self, element: &str, ids: &[i64], pts: Vec<Coord>) -> Result<Option<Vec<Coord>>> {
        let Some(bbox) = bounding(&pts) else {
            return Ok(None);
        };
        if !bbox.intersects(&self.region) {
            return Ok(None);
        }
        if let Some(i) = pts.iter().position(|p| !in_domain(p.x, p.y)) {
            let [lat, lon] = self.osm.coords[&ids[i]];
            let cause = self.proj.project(lat, lon).expect_err("outside the domain");
            return Err(Error::OutOfDomain {
                path: self.osm.path.clone(),
                element: element.into(),
                node: ids[i],
                cause,
            });
        }
        Ok(Some(pts))
    }
}

/// The bounding rectangle of points; `None` for none.
pub fn bounding(pts: &[Coord]) -> Option<Rect> {
    crate::geo::bbox::bounds(pts.iter().copied())
}

impl MapData {
    /// Resolve, classify and project the drawable elements of `osm` that touch `region` (metres
    /// in the frame of `proj`), its multipolygons made into areas by `areas`' rules.
    pub fn build(osm: &OsmData, proj: &Projection, region: Rect, areas: Areas) -> Result<MapData> {
        let placer = Placer { osm, proj, region };
        let mut map = MapData::default();
        let resolved = map.resolve_refs(osm);
        let (old_style, replaced) = old_style_multipolygons(osm, areas);
        map.add_ways(&placer, &resolved, &replaced)?;
        map.add_relations(&placer, &resolved, &old_style, areas)?;
        map.add_nodes(&placer)?;
        Ok(map)
    }

    /// The references of every way to nodes the data holds (absent ones dropped and counted).
    fn resolve_refs(&mut self, osm: &OsmData) -> HashMap<i64, Vec<i64>> {
        let mut resolved: HashMap<i64, Vec<i64>> =
            HashMap::with_capacity_and_hasher(osm.ways.len(), Default::default());
        for w in &osm.ways {
            let refs: Vec<i64> = w.refs.iter().copied().filter(|r| osm.coords.contains_key(r)).collect();
            let absent = (w.refs.len() - refs.len()) as u64;
            if absent > 0 {
                self.stats.absent_refs += absent;
                self.stats.ways_with_absent_refs += 1;
            }
            resolved.entry(w.id).or_insert(refs);
        }
        resolved
    }

    /// The ways that touch the region: areas (but the outer ways an old-style multipolygon
    /// replaces) and lines.
    fn add_ways(
        &mut self,
        placer: &Placer,
        resolved: &HashMap<i64, Vec<i64>>,
        replaced: &rustc_hash::FxHashSet<i64>,
    ) -> Result<()> {
        for w in &placer.osm.ways {
            let refs = &resolved[&w.id];
            if refs.is_empty() {
                continue;
            }
            let Some(kind) = w.classes.resolve(refs.first() == refs.last()) else {
                continue;
            };
            if matches!(kind, WayKind::Area(_)) && replaced.contains(&w.id) {
                continue;
            }
            let element = format!("way {}", w.id);
            let pts = refs.iter().map(|&r| placer.xy(r)).collect();
            let Some(xy) = placer.place(&element, refs, pts)? else {
                self.stats.outside_region += 1;
                continue;
            };
            match kind {
                WayKind::Area(class) => self.areas.push(MapArea {
                    id: w.id,
                    relation: false,
                    class,
                    outers: 1,
                    rings: vec![xy],
                    nesting: None,
                }),
                WayKind::Line(class) => self.lines.push(MapLine { id: w.id, class, nodes: refs.clone(), xy }),
            }
        }
        Ok(())
    }

    /// The multipolygon relations that touch the region, their rings by `areas`' rules.
    fn add_relations(
        &mut self,
        placer: &Placer,
        resolved: &HashMap<i64, Vec<i64>>,
        old_style: &HashMap<i64, Class>,
        areas: Areas,
    ) -> Result<()> {
        for rel in &placer.osm.relations {
            // the rings, and how many are outer where the roles say (the reference)
            let area = match areas {
                Areas::Reference => {
                    rel.class.and_then(|c| reference_rings(rel, resolved).map(|(rings, n)| (c, rings, Some(n))))
                }
                Areas::Osmium => rel
                    .class
                    .or_else(|| old_style.get(&rel.id).copied())
                    .map(|c| (c, osmium_rings(rel, resolved), None)),
            };
            let Some((class, rings, outers)) = area else { continue };
            let ids: Vec<i64> = rings.iter().flatten().copied().collect();
            let pts = ids.iter().map(|&r| placer.xy(r)).collect();
            let element = format!("relation {}", rel.id);
            let Some(xy) = placer.place(&element, &ids, pts)? else {
                self.stats.outside_region += 1;
                continue;
            };
            let mut rest = xy.as_slice();
            let rings: Vec<Vec<Coord>> = rings
                .iter()
                .map(|r| {
                    let (ring, tail) = rest.split_at(r.len());
                    rest = tail;
                    ring.to_vec()
                })
                .collect();
            self.areas.push(match outers {
                Some(outers) => MapArea { id: rel.id, relation: true, class, outers, rings, nesting: None },
                None => nested_area(rel.id, class, rings),
            });
        }
        Ok(())
    }

    /// The point features inside the region; a node outside the projection's domain is an error.
    fn add_nodes(&mut self, placer: &Placer) -> Result<()> {
        let (osm, proj) = (placer.osm, placer.proj);
        for n in &osm.nodes {
            let [x, y] = proj.project_unchecked(n.lat, n.lon);
            if !placer.region.intersects(&coord! { x: x, y: y }) {
                self.stats.outside_region += 1;
                continue;
            }
            if !in_domain(x, y) {
                let cause = proj.project(n.lat, n.lon).expect_err("outside the domain");
                return Err(Error::OutOfDomain {
                    path: osm.path.clone(),
                    element: format!("node {}", n.id),
                    node: n.id,
                    cause,
                });
            }
            self.nodes.push(MapNode { id: n.id, class: n.class, xy: coord! { x: x, y: y } });
        }
        Ok(())
    }
}

/// The old-style multipolygons (no area tags on the relation; with `--areas osmium` only): their
/// class from their outer ways, and those ways, which they replace.
fn old_style_multipolygons(osm: &OsmData, areas: Areas) -> (HashMap<i64, Class>, rustc_hash::FxHashSet<i64>) {
    let mut old_style: HashMap<i64, Class> = HashMap::default();
    let mut replaced: rustc_hash::FxHashSet<i64> = Default::default();
    if areas == Areas::Osmium {
        let ways: HashMap<i64, &crate::map::osm::Way> = osm.ways.iter().map(|w| (w.id, w)).collect();
        for rel in osm.relations.iter().filter(|r| r.class.is_none()) {
            if let Some((class, outers)) = multipolygon::old_style_class(rel, &ways) {
                old_style.insert(rel.id, class);
                replaced.extend(outers);
            }
        }
    }
    (old_style, replaced)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn glue_joins_open_chains_into_a_ring() {
        let a = [1, 2, 3];
        let b = [5, 4, 3];
        let c = [5, 6, 1];
        let rings = glue(vec![&a, &b, &c]);
        assert_eq!(rings.len(), 1);
        let r = &rings[0];
        assert_eq!(r.first(), r.last());
        let mut nodes = r[..r.len() - 1].to_vec();
        nodes.sort();
        assert_eq!(nodes, vec![1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn glue_keeps_closed_and_unmatched_chains() {
        let closed = [1, 2, 3, 1];
        let open = [7, 8];
        let rings = glue(vec![&closed, &open]);
        assert_eq!(rings, vec![vec![1, 2, 3, 1], vec![7, 8]]);
    }
}
