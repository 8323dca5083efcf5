//! OSM ingestion: `.osm.pbf` and `.osm` XML into [`OsmData`], the drawable subset of a file.
//!
//! Both readers classify elements by their tags while they read (see [`crate::map::classes`]) and
//! keep only what can be drawn: classified tagged nodes, drawable ways, drawable multipolygon
//! relations with their member ways, and the coordinates of the nodes those ways reference. So
//! memory follows the drawable content of the file, not its size, and both readers give the
//! same [`OsmData`] for the same content.

mod pbf;
mod pbf_blob;
mod pbf_region;
pub mod pbf_write;
pub mod region;
pub mod replicate;
pub use pbf::quiet_reader_panics;
pub mod physical;
mod xml;
mod xml_region;

use crate::error::{Error, Result};
use crate::map::classes::{node_class, relation_class, Class, Tags, WayClasses};
use physical::{prop_kind, Physical, Prop};
use rustc_hash::{FxHashMap as HashMap, FxHashSet as HashSet};
use std::io::Read;
use std::path::{Path, PathBuf};

/// A latitude/longitude box in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoBox {
    pub min_lat: f64,
    pub min_lon: f64,
    pub max_lat: f64,
    pub max_lon: f64,
}

impl GeoBox {
    /// The smallest box holding all points; `None` for no points.
    pub fn around(points: impl IntoIterator<Item = (f64, f64)>) -> Option<GeoBox> {
        let b = crate::geo::bbox::bounds_xy(points.into_iter().map(|(lat, lon)| [lon, lat]))?;
        Some(GeoBox { min_lat: b.min().y, min_lon: b.min().x, max_lat: b.max().y, max_lon: b.max().x })
    }

    /// `b` grown to hold the point (the point's own box when `b` is `None`).
    pub fn including(b: Option<GeoBox>, lat: f64, lon: f64) -> GeoBox {
        match b {
            None => GeoBox { min_lat: lat, min_lon: lon, max_lat: lat, max_lon: lon },
            Some(b) => GeoBox {
                min_lat: b.min_lat.min(lat),
                min_lon: b.min_lon.min(lon),
                max_lat: b.max_lat.max(lat),
                max_lon: b.max_lon.max(lon),
            },
        }
    }

    pub fn intersects(&self, o: &GeoBox) -> bool {
        self.min_lat <= o.max_lat && o.min_lat <= self.max_lat && self.min_lon <= o.max_lon && o.min_lon <= self.max_lon
    }

    pub fn contains(&self, o: &GeoBox) -> bool {
        self.min_lat <= o.min_lat && o.max_lat <= self.max_lat && self.min_lon <= o.min_lon && o.max_lon <= self.max_lon
    }
}

impl std::fmt::Display for GeoBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "lat {:.7}..{:.7}, lon {:.7}..{:.7}", self.min_lat, self.max_lat, self.min_lon, self.max_lon)
    }
}

/// A tagged node that has a class: drawn as one pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct PoiNode {
    pub id: i64,
    pub lat: f64,
    pub lon: f64,
    pub class: Class,
}

/// A way: a drawable one, or a member of a drawable multipolygon.
#[derive(Debug, Clone, PartialEq)]
pub struct Way {
    pub id: i64,
    /// Node references in order, as in the file (absent nodes are dropped later).
    pub refs: Vec<i64>,
    pub classes: WayClasses,
    /// Heights, widths and lanes, for the simulator's 3-D world.
    pub physical: Physical,
}

/// The role of a multipolygon member way.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Outer,
    Inner,
    /// An empty role: ignored by the reference, an outer ring for OSM (`--areas osmium`).
    Empty,
}

/// A `type=multipolygon` relation that may be drawn: one with an area class, or an old-style one
/// (no area tags of its own; drawn with `--areas osmium` only).
#[derive(Debug, Clone, PartialEq)]
pub struct Multipolygon {
    pub id: i64,
    /// `None` for an old-style multipolygon: no area tags of its own, its outer ways carry them.
    pub class: Option<Class>,
    /// Way members with role `outer`, `inner` or an empty one, in order. Members with other
    /// roles are ignored, as in the reference.
    pub members: Vec<(i64, Role)>,
    pub physical: Physical,
}

/// How many elements of each type the file held.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    pub nodes: u64,
    pub ways: u64,
    pub relations: u64,
}

/// The drawable content of an OSM file.
#[derive(Debug, Clone, Default)]
pub struct OsmData {
    /// The file it was read from.
    pub path: PathBuf,
    /// The file's declared bounds (PBF header bbox or XML `<bounds>`), if any.
    pub bounds: Option<GeoBox>,
    /// Classified tagged nodes, in file order.
    pub nodes: Vec<PoiNode>,
    /// Kept ways, in file order.
    pub ways: Vec<Way>,
    /// Multipolygons that may be drawn ([`Multipolygon`]), in file order.
    pub relations: Vec<Multipolygon>,
    /// Street furniture nodes (trees, poles, signs), in file order.
    pub props: Vec<Prop>,
    /// `[lat, lon]` of every node that a kept way references and the file has.
    pub coords: HashMap<i64, [f64; 2]>,
    /// Elements in the file.
    pub counts: Counts,
    /// The box of the file's data where the coordinates kept are a region's only (region reads).
    pub file_extent: Option<GeoBox>,
}

impl OsmData {
    /// The extent of the data: the declared bounds, or else the box of the file's nodes (region
    /// reads) or of the kept coordinates.
    pub fn extent(&self) -> Option<GeoBox> {
        self.bounds.or(self.file_extent).or_else(|| {
            GeoBox::around(self.coords.values().map(|c| (c[0], c[1])).chain(self.nodes.iter().map(|n| (n.lat, n.lon))))
        })
    }
}

/// The file formats the readers understand.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Pbf,
    Xml,
}

/// Tell PBF from XML by the first bytes of the file.
fn sniff(path: &Path) -> Result<Format> {
    let mut head = [0u8; 64];
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut n = 0;
    while n < head.len() {
        match f.read(&mut head[n..]).map_err(|e| Error::io(path, e))? {
            0 => break,
            k => n += k,
        }
    }
    let head = &head[..n];
    if head.is_empty() {
        return Err(Error::EmptyFile { path: path.into() });
    }
    // gzip or bzip2: compressed XML (`.osm.gz`, `.osm.bz2`), which the XML reader inflates
    if head.starts_with(&[0x1f, 0x8b]) || head.starts_with(b"BZh") {
        return Ok(Format::Xml);
    }
    let text = head.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(head);
    let first = text.iter().position(|b| !b.is_ascii_whitespace()).map(|i| text[i]);
    if first == Some(b'<') {
        return Ok(Format::Xml);
    }
    // A PBF file starts with a 4-byte big-endian header length and a BlobHeader whose type
    // string is "OSMHeader".
    if head.len() >= 4 {
        let len = u32::from_be_bytes([head[0], head[1], head[2], head[3]]);
        if len > 0 && len < 64 * 1024 && head.windows(9).any(|w| w == b"OSMHeader") {
            return Ok(Format::Pbf);
        }
    }
    Err(Error::NotOsm { path: path.into(), reason: "it starts with neither '<' nor a PBF OSMHeader block".into() })
}

/// Read the drawable content of an `.osm.pbf` or `.osm` XML file, plain or compressed
/// (`.osm.gz`, `.osm.bz2`; detected from the content). A valid file without data gives empty
/// data (the stages then say that the region holds nothing).
pub fn read(path: &Path) -> Result<OsmData> {
    match sniff(path)? {
        Format::Pbf => pbf::read(path),
        Format::Xml => xml::read(path),
    }
}

/// Read what `regions` need of an `.osm.pbf` or `.osm` XML file ([`region`]): the same
/// pixels in those regions as [`read`], in memory bounded by what they hold (for files sorted
/// by type and id; others are read whole and then cut to the regions).
pub fn read_regions(path: &Path, regions: &region::Regions) -> Result<OsmData> {
    Ok(match sniff(path)? {
        Format::Pbf => pbf_region::read(path, regions)?,
        Format::Xml => xml_region::read(path, regions)?,
    })
}

/// Accumulates elements as a reader streams them, with the same classification for both
/// formats. Readers that see every node before knowing which ones are needed (XML) keep all
/// coordinates and call [`Collector::finish`], which prunes them.
#[derive(Default)]
struct Collector {
    data: OsmData,
}

/// What a tagged node is: a classified node drawn as one pixel, a prop of the simulated world.
fn tagged_node(id: i64, lat: f64, lon: f64, tags: &Tags) -> (Option<PoiNode>, Option<Prop>) {
    if tags.is_empty() {
        return (None, None);
    }
    let poi = node_class(tags).map(|class| PoiNode { id, lat, lon, class });
    let prop = prop_kind(tags).map(|kind| Prop { id, lat, lon, kind, height: physical::height(tags) });
    (poi, prop)
}

impl Collector {
    fn node(&mut self, id: i64, lat: f64, lon: f64, tags: &Tags) {
        self.data.counts.nodes += 1;
        let (poi, prop) = tagged_node(id, lat, lon, tags);
        self.data.nodes.extend(poi);
        self.data.props.extend(prop);
    }

    fn way(&mut self, id: i64, refs: Vec<i64>, tags: &Tags) {
        self.data.counts.ways += 1;
        self.data.ways.push(Way { id, refs, classes: WayClasses::of(tags), physical: Physical::of(tags) });
    }

    /// `members` are (member type, ref, role) triples.
    fn relation<'a>(&mut self, id: i64, tags: &Tags, members: impl Iterator<Item = (&'a str, i64, &'a str)>) {
        self.data.counts.relations += 1;
        if let Some(class) = relation_class(tags) {
            let members =
                members.filter(|m| m.0 == "way").filter_map(|(_, r, rl)| role(rl).map(|rl| (r, rl))).collect();
            self.data.relations.push(Multipolygon { id, class, members, physical: Physical::of(tags) });
        }
    }

    /// Way ids that drawable multipolygons use as members.
    fn member_ways(&self) -> HashSet<i64> {
        self.data.relations.iter().flat_map(|r| r.members.iter().map(|m| m.0)).collect()
    }

    /// Keep the drawable ways in file order, then the other multipolygon member ways in file
    /// order (the order the PBF reader produces), and only the coordinates they reference.
    fn finish(mut self, all_coords: HashMap<i64, [f64; 2]>) -> OsmData {
        let members = self.member_ways();
        let (mut ways, others): (Vec<Way>, Vec<Way>) =
            std::mem::take(&mut self.data.ways).into_iter().partition(|w| w.classes.drawable());
        ways.extend(others.into_iter().filter(|w| members.contains(&w.id)));
        self.data.ways = ways;
        let mut coords =
            HashMap::with_capacity_and_hasher(self.data.ways.iter().map(|w| w.refs.len()).sum(), Default::default());
        for r in self.data.ways.iter().flat_map(|w| w.refs.iter()) {
            if let Some(c) = all_coords.get(r) {
                coords.insert(*r, *c);
            }
        }
        self.data.coords = coords;
        self.data
    }
}

/// Parse a relation member role; `None` for roles no area rule uses.
fn role(s: &str) -> Option<Role> {
    match s {
        "outer" => Some(Role::Outer),
        "inner" => Some(Role::Inner),
        "" => Some(Role::Empty),
        _ => None,
    }
}
