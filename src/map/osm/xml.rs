//! `.osm` XML reader (OSM API 0.6 format, as written by osmium, Overpass and JOSM), streaming,
//! plain or compressed (`.osm.gz`, `.osm.bz2`: inflated as they are read, no temporary copy).
//!
//! XML lists every node before the ways that need it, so the reader keeps all node
//! coordinates while it streams and prunes them to the referenced ones at the end.
//!
//! What it refuses, as libosmium's XML reader does (the cases of osmcode/osm-testdata): a root
//! other than `<osm version="0.6">` (an `<osmChange>` file is edits, not an extract), elements it
//! does not know in `<osm>` or inside an element, a member of unknown type, entity declarations.

use super::{Collector, GeoBox, OsmData};
use crate::error::{Error, Result};
use crate::map::classes::Tags;
use quick_xml::events::{BytesStart, Event};
use quick_xml::Reader;
use rustc_hash::FxHashMap as HashMap;
use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

/// Elements `<osm>` may hold: data, and what osmium, JOSM and Overpass write beside it.
const TOP_LEVEL: [&[u8]; 7] = [b"node", b"way", b"relation", b"bounds", b"changeset", b"note", b"meta"];

/// The file, inflated where it is gzip or bzip2 (by its first bytes; concatenated streams too).
fn open(path: &Path) -> Result<Box<dyn BufRead>> {
    let mut file = BufReader::with_capacity(1 << 20, File::open(path).map_err(|e| Error::io(path, e))?);
    let head = file.fill_buf().map_err(|e| Error::io(path, e))?;
    let inflated: Option<Box<dyn Read>> = if head.starts_with(&[0x1f, 0x8b]) {
        Some(Box::new(flate2::bufread::MultiGzDecoder::new(file)))
    } else if head.starts_with(b"BZh") {
        Some(Box::new(bzip2::bufread::MultiBzDecoder::new(file)))
    } else {
        return Ok(Box::new(file));
    };
    Ok(Box::new(BufReader::with_capacity(1 << 20, inflated.expect("a decoder"))))
}

/// The children an element may have.
fn children_of(cur: &Current) -> &'static [&'static [u8]] {
    match cur {
        Current::Node { .. } => &[b"tag"],
        Current::Way { .. } => &[b"nd", b"tag"],
        Current::Relation { .. } => &[b"member", b"tag"],
        Current::None => &[],
    }
}

/// The element being read, with its children so far.
enum Current {
    None,
    Node { id: i64, lat: f64, lon: f64 },
    Way { id: i64, refs: Vec<i64> },
    Relation { id: i64, members: Vec<(String, i64, String)> },
}

struct Parser<'p> {
    path: &'p Path,
    offset: u64,
}

impl Parser<'_> {
    fn err(&self, msg: impl Into<String>) -> Error {
        Error::Xml { path: self.path.into(), offset: self.offset, msg: msg.into() }
    }

    /// All attributes of an element as owned (key, value) pairs, unescaped.
    fn attrs(&self, e: &BytesStart) -> Result<Vec<(String, String)>> {
        e.attributes()
            .map(|a| {
                let a = a.map_err(|x| self.err(x.to_string()))?;
                let key = String::from_utf8_lossy(a.key.as_ref()).into_owned();
                let value = a.unescape_value().map_err(|x| self.err(x.to_string()))?.into_owned();
                Ok((key, value))
            })
            .collect()
    }

    fn attr<'a>(&self, attrs: &'a [(String, String)], elem: &str, key: &str) -> Result<&'a str> {
        attrs
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
            .ok_or_else(|| self.err(format!("<{elem}> has no '{key}' attribute")))
    }

    fn number<T: std::str::FromStr>(&self, attrs: &[(String, String)], elem: &str, key: &str) -> Result<T> {
        let v = self.attr(attrs, elem, key)?;
        v.parse().map_err(|_| self.err(format!("<{elem}> attribute {key}=\"{v}\" is not a number")))
    }

    /// The root element: `<osm version="0.6">`, or an error saying what the file is instead.
    fn root(&self, e: &BytesStart) -> Result<()> {
        let name = e.name();
        if name.as_ref() == b"osmChange" {
            return Err(Error::NotOsm {
                path: self.path.into(),
                reason: "an osmChange file holds edits to apply to a map, not a map: apply it to an extract \
                         (osmium apply-changes) and read the result"
                    .into(),
            });
        }
        if name.as_ref() != b"osm" {
            let shown = String::from_utf8_lossy(name.as_ref()).into_owned();
            return Err(Error::NotOsm {
                path: self.path.into(),
                reason: format!("the root element is <{shown}>, not <osm>"),
            });
        }
        let a = self.attrs(e)?;
        match a.iter().find(|(k, _)| k == "version").map(|(_, v)| v.as_str()) {
            Some("0.6") => Ok(()),
            Some(v) => Err(self.err(format!("<osm version=\"{v}\">: this reader reads OSM XML 0.6"))),
            None => Err(self.err("<osm> has no 'version' attribute (OSM XML 0.6 has version=\"0.6\")")),
        }
    }

    /// A top-level element of `<osm>` as it starts: the element it begins (`<bounds>` sets
    /// `bounds` and begins none).
    fn top_level(&self, e: &BytesStart, bounds: &mut Option<GeoBox>) -> Result<Current> {
        let a = self.attrs(e)?;
        Ok(match e.name().as_ref() {
            b"node" => {
                let id = self.number(&a, "node", "id")?;
                let (lat, lon): (f64, f64) = (self.number(&a, "node", "lat")?, self.number(&a, "node", "lon")?);
                // NaN fails both comparisons
                if !(lat.abs() <= 90.0 && lon.abs() <= 180.0) {
                    return Err(Error::Element {
                        path: self.path.into(),
                        element: format!("node {id}"),
                        msg: format!("({lat:?}, {lon:?}) is not a latitude/longitude"),
                    });
                }
                Current::Node { id, lat, lon }
            }
            b"way" => Current::Way { id: self.number(&a, "way", "id")?, refs: Vec::new() },
            b"relation" => Current::Relation { id: self.number(&a, "relation", "id")?, members: Vec::new() },
            b"bounds" => {
                *bounds = Some(GeoBox {
                    min_lat: self.number(&a, "bounds", "minlat")?,
                    min_lon: self.number(&a, "bounds", "minlon")?,
                    max_lat: self.number(&a, "bounds", "maxlat")?,
                    max_lon: self.number(&a, "bounds", "maxlon")?,
                });
                Current::None
            }
            _ => Current::None,
        })
    }

    /// A child of the current element: a tag, a way's node reference or a relation's member.
    fn child(&self, e: &BytesStart, cur: &mut Current, tags: &mut Vec<(String, String)>) -> Result<()> {
        match (e.name().as_ref(), cur) {
            (b"tag", Current::Node { .. } | Current::Way { .. } | Current::Relation { .. }) => {
                let a = self.attrs(e)?;
                let k = self.attr(&a, "tag", "k")?.to_string();
                let v = self.attr(&a, "tag", "v")?.to_string();
                tags.push((k, v));
            }
            (b"nd", Current::Way { refs, .. }) => {
                let a = self.attrs(e)?;
                refs.push(self.number(&a, "nd", "ref")?);
            }
            (b"member", Current::Relation { members, .. }) => {
                let a = self.attrs(e)?;
                let ty = self.attr(&a, "member", "type")?.to_string();
                if !matches!(ty.as_str(), "node" | "way" | "relation") {
                    return Err(self.err(format!("<member type=\"{ty}\">: a member is a node, a way or a relation")));
                }
                let r = self.number(&a, "member", "ref")?;
                let role = a.iter().find(|(k, _)| k == "role").map(|(_, v)| v.clone()).unwrap_or_default();
                members.push((ty, r, role));
            }
            _ => {}
        }
        Ok(())
    }
}

/// Where the parser hands each finished element.
pub(super) trait Sink {
    fn node(&mut self, id: i64, lat: f64, lon: f64, tags: &Tags) -> Flow;
    fn way(&mut self, id: i64, refs: Vec<i64>, tags: &Tags) -> Flow;
    /// `members`: (type, ref, role).
    fn relation(&mut self, id: i64, tags: &Tags, members: &[(String, i64, String)]) -> Flow;
}

/// Whether the parser goes on after an element.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Flow {
    Go,
    /// The sink has what it wants: the rest of the file is not read (nor checked).
    Stop,
}

/// The whole file's drawable content.
#[derive(Default)]
struct Whole {
    col: Collector,
    coords: HashMap<i64, [f64; 2]>,
}

impl Sink for Whole {
    fn node(&mut self, id: i64, lat: f64, lon: f64, tags: &Tags) -> Flow {
        self.coords.insert(id, [lat, lon]);
        self.col.node(id, lat, lon, tags);
        Flow::Go
    }

    fn way(&mut self, id: i64, refs: Vec<i64>, tags: &Tags) -> Flow {
        self.col.way(id, refs, tags);
        Flow::Go
    }

    fn relation(&mut self, id: i64, tags: &Tags, members: &[(String, i64, String)]) -> Flow {
        self.col.relation(id, tags, members.iter().map(|(ty, r, role)| (ty.as_str(), *r, role.as_str())));
        Flow::Go
    }
}

pub(super) fn read(path: &Path) -> Result<OsmData> {
    let mut whole = Whole::default();
    let bounds = parse(path, &mut whole)?;
    let mut data = whole.col.finish(whole.coords);
    data.bounds = bounds;
    data.path = path.into();
    Ok(data)
}

/// Stream the elements of `path` to `sink`; the file's `<bounds>`, if any.
pub(super) fn parse(path: &Path, sink: &mut dyn Sink) -> Result<Option<GeoBox>> {
    let mut reader = Reader::from_reader(open(path)?);
    reader.config_mut().trim_text(true);
    let mut p = Parser { path, offset: 0 };
    let mut bounds = None;
    let mut cur = Current::None;
    let mut tags: Vec<(String, String)> = Vec::new();
    let mut depth = 0usize;
    let mut seen_root = false;
    let mut buf = Vec::new();
    loop {
        p.offset = reader.buffer_position();
        let event = reader.read_event_into(&mut buf).map_err(|e| {
            let offset = reader.error_position();
            Error::Xml { path: path.into(), offset, msg: e.to_string() }
        })?;
        let (e, empty) = match &event {
            Event::Start(e) => (e, false),
            Event::Empty(e) => (e, true),
            Event::End(_) => {
                depth = depth.saturating_sub(1);
                if depth == 1 && finish(sink, &mut cur, &mut tags) == Flow::Stop {
                    return Ok(bounds);
                }
                buf.clear();
                continue;
            }
            Event::Eof => break,
            Event::DocType(_) => return Err(p.err("a DOCTYPE declaration (OSM XML declares no entities)")),
            Event::Text(t) if depth == 0 && !t.iter().all(|b| b.is_ascii_whitespace()) => {
                return Err(Error::NotOsm { path: path.into(), reason: "text outside the <osm> element".into() });
            }
            _ => {
                buf.clear();
                continue;
            }
        };
        let name = e.name();
        let name = name.as_ref();
        let shown = String::from_utf8_lossy(name).into_owned();
        if depth == 0 {
            p.root(e)?;
            seen_root = true;
        } else if depth == 1 {
            if !TOP_LEVEL.contains(&name) {
                return Err(p.err(format!("<{shown}> in <osm>: not an OSM element")));
            }
            tags.clear();
            cur = p.top_level(e, &mut bounds)?;
            if empty && finish(sink, &mut cur, &mut tags) == Flow::Stop {
                return Ok(bounds);
            }
        } else if depth == 2 {
            if !children_of(&cur).contains(&name) {
                return Err(p.err(format!("<{shown}> inside an element that does not hold it")));
            }
            p.child(e, &mut cur, &mut tags)?;
        } else {
            return Err(p.err(format!("<{shown}> nested too deep (OSM elements hold only <tag>, <nd>, <member>)")));
        }
        if !empty {
            depth += 1;
        }
        buf.clear();
    }
    if !seen_root {
        return Err(Error::NotOsm { path: path.into(), reason: "no <osm> root element".into() });
    }
    if depth != 0 {
        p.offset = reader.buffer_position();
        return Err(p.err("unexpected end of file: unclosed elements (truncated?)"));
    }
    Ok(bounds)
}

/// Hand a finished top-level element to the sink.
fn finish(sink: &mut dyn Sink, cur: &mut Current, tags: &mut Vec<(String, String)>) -> Flow {
    let t: Vec<(&str, &str)> = tags.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
    let flow = match std::mem::replace(cur, Current::None) {
        Current::None => Flow::Go,
        Current::Node { id, lat, lon } => sink.node(id, lat, lon, &t),
        Current::Way { id, refs } => sink.way(id, refs, &t),
        Current::Relation { id, members } => sink.relation(id, &t, &members),
    };
    tags.clear();
    flow
}
