//! Region-first `.osm` XML reading ([`super::region`]), as [`super::pbf_region`] reads PBF: one
//! streamed pass keeps the nodes' and ways' outcodes (as runs) and what meets a region; a second
//! pass, up to the relations, fetches the member ways of kept multipolygons it lacks; a third,
//! up to the ways, the nodes of kept ways outside every region. A file not sorted (nodes, ways,
//! relations, each by ascending id) is read whole and cut to the regions instead.

use super::physical::Physical;
use super::region::{Regions, Runs};
use super::xml::{parse, Flow, Sink};
use super::{GeoBox, Multipolygon, OsmData, Way};
use crate::error::Result;
use crate::map::classes::{relation_class, Tags, WayClasses};
use rustc_hash::{FxHashMap as HashMap, FxHashSet as HashSet};
use std::path::Path;

/// Pass 1's state.
struct Stream<'r> {
    regions: &'r Regions,
    nodes: Runs,
    ways: Runs,
    coords: HashMap<i64, [f64; 2]>,
    kept_ways: Vec<Way>,
    data: OsmData,
    seen_ways: bool,
    seen_relations: bool,
    unsorted: bool,
}

fn way_of(id: i64, refs: Vec<i64>, tags: &Tags) -> Way {
    Way { id, refs, classes: WayClasses::of(tags), physical: Physical::of(tags) }
}

impl Sink for Stream<'_> {
    fn node(&mut self, id: i64, lat: f64, lon: f64, tags: &Tags) -> Flow {
        self.data.counts.nodes += 1;
        self.data.file_extent = Some(GeoBox::including(self.data.file_extent, lat, lon));
        let code = self.regions.code(lat, lon);
        if self.seen_ways || !self.nodes.push(id, code) {
            self.unsorted = true;
            return Flow::Stop;
        }
        if self.regions.meets(code) {
            self.coords.insert(id, [lat, lon]);
            let (poi, prop) = super::tagged_node(id, lat, lon, tags);
            self.data.nodes.extend(poi);
            self.data.props.extend(prop);
        }
        Flow::Go
    }

    fn way(&mut self, id: i64, refs: Vec<i64>, tags: &Tags) -> Flow {
        self.data.counts.ways += 1;
        self.seen_ways = true;
        let code = self.nodes.and(refs.iter().copied());
        if self.seen_relations || !self.ways.push(id, code) {
            self.unsorted = true;
            return Flow::Stop;
        }
        if self.regions.meets(code) {
            self.kept_ways.push(way_of(id, refs, tags));
        }
        Flow::Go
    }

    fn relation(&mut self, id: i64, tags: &Tags, members: &[(String, i64, String)]) -> Flow {
        self.data.counts.relations += 1;
        self.seen_relations = true;
        let Some(class) = relation_class(tags) else { return Flow::Go };
        let members: Vec<(i64, super::Role)> = members
            .iter()
            .filter(|m| m.0 == "way")
            .filter_map(|(_, r, role)| super::role(role).map(|rl| (*r, rl)))
            .collect();
        if self.regions.meets(self.ways.and(members.iter().map(|m| m.0))) {
            self.data.relations.push(Multipolygon { id, class, members, physical: Physical::of(tags) });
        }
        Flow::Go
    }
}

/// Pass 2 and 3: the ways of `ways`, then the coordinates of the nodes of `nodes`, stopping
/// where a sorted file has no more of what is asked.
struct Fetch<'w> {
    ways: &'w HashSet<i64>,
    nodes: &'w HashSet<i64>,
    found_ways: Vec<Way>,
    found_nodes: HashMap<i64, [f64; 2]>,
}

impl Sink for Fetch<'_> {
    fn node(&mut self, id: i64, lat: f64, lon: f64, _: &Tags) -> Flow {
        if self.nodes.contains(&id) {
            self.found_nodes.insert(id, [lat, lon]);
        }
        Flow::Go
    }

    fn way(&mut self, id: i64, refs: Vec<i64>, tags: &Tags) -> Flow {
        if self.ways.is_empty() {
            return Flow::Stop;
        }
        if self.ways.contains(&id) {
            self.found_ways.push(way_of(id, refs, tags));
        }
        Flow::Go
    }

    fn relation(&mut self, _: i64, _: &Tags, _: &[(String, i64, String)]) -> Flow {
        Flow::Stop
    }
}

/// Read what `regions` need of the XML file `path`.
pub(super) fn read(path: &Path, regions: &Regions) -> Result<OsmData> {
    let mut s = Stream {
        regions,
        nodes: Runs::new(regions.boxes().len()),
        ways: Runs::new(regions.boxes().len()),
        coords: HashMap::default(),
        kept_ways: Vec::new(),
        data: OsmData::default(),
        seen_ways: false,
        seen_relations: false,
        unsorted: false,
    };
    let bounds = parse(path, &mut s)?;
    if s.unsorted {
        return Ok(super::region::retain(super::xml::read(path)?, regions));
    }
    let none = HashSet::default();
    let held: HashSet<i64> = s.kept_ways.iter().map(|w| w.id).collect();
    let missing: HashSet<i64> =
        s.data.relations.iter().flat_map(|r| r.members.iter().map(|m| m.0)).filter(|id| !held.contains(id)).collect();
    if !missing.is_empty() {
        let mut f = Fetch { ways: &missing, nodes: &none, found_ways: Vec::new(), found_nodes: HashMap::default() };
        parse(path, &mut f)?;
        s.kept_ways.extend(f.found_ways);
    }
    let ways = super::region::in_reading_order(std::mem::take(&mut s.kept_ways), &s.data.relations);
    let outside: HashSet<i64> =
        ways.iter().flat_map(|w| w.refs.iter().copied()).filter(|id| !s.coords.contains_key(id)).collect();
    let mut coords = HashMap::default();
    if !outside.is_empty() {
        let mut f = Fetch { ways: &none, nodes: &outside, found_ways: Vec::new(), found_nodes: HashMap::default() };
        parse(path, &mut f)?;
        coords = f.found_nodes;
    }
    let used: HashSet<i64> = ways.iter().flat_map(|w| w.refs.iter().copied()).collect();
    coords.extend(s.coords.into_iter().filter(|(id, _)| used.contains(id)));
    s.data.ways = ways;
    s.data.coords = coords;
    s.data.bounds = bounds;
    s.data.path = path.into();
    Ok(s.data)
}
