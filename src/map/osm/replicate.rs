//! Large PBF files from a real extract, for tests and benchmarks of reading at scale: `copies`
//! copies of every element, copy `c` renumbered by `c` times the largest id plus one and shifted
//! on a grid of copies (copy 0 where the extract is), written sorted (nodes, ways, relations by
//! ascending id) with [`PbfWriter`].

use super::pbf_write::{MemberType, PbfWriter};
use super::GeoBox;
use crate::error::{Error, Result};
use osmpbf::{Element, ElementReader, RelMemberType};
use std::path::Path;

/// Degrees between neighbouring copies beyond the extract's own extent.
const GAP_DEG: f64 = 0.01;

type Tags = Vec<(String, String)>;

/// A relation member: its type, id and role.
type Member = (MemberType, i64, String);

/// Every element of an extract, coordinates in 1e-7 degree.
#[derive(Default)]
struct Extract {
    nodes: Vec<(i64, i64, i64, Tags)>,
    ways: Vec<(i64, Vec<i64>, Tags)>,
    relations: Vec<(i64, Vec<Member>, Tags)>,
}

fn owned<'a>(tags: impl Iterator<Item = (&'a str, &'a str)>) -> Tags {
    tags.map(|(k, v)| (k.to_string(), v.to_string())).collect()
}

fn borrowed(tags: &Tags) -> Vec<(&str, &str)> {
    tags.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect()
}

/// What [`replicate`] wrote.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Replicated {
    pub nodes: u64,
    pub ways: u64,
    pub relations: u64,
    pub bytes: u64,
    /// The box of every copy.
    pub bounds: GeoBox,
}

/// Write `copies` renumbered, shifted copies of the PBF `input` to `output` (a temporary file,
/// then renamed).
pub fn replicate(input: &Path, output: &Path, copies: usize) -> Result<Replicated> {
    if copies == 0 {
        return Err(Error::Usage("copies: at least 1".into()));
    }
    let mut x = Extract::default();
    let e7 = |nano: i64| (nano as f64 / 100.0).round() as i64;
    let reader =
        ElementReader::from_path(input).map_err(|e| Error::Invalid { path: input.into(), msg: e.to_string() })?;
    reader
        .for_each(|e| match e {
            Element::Node(n) => x.nodes.push((n.id(), e7(n.nano_lat()), e7(n.nano_lon()), owned(n.tags()))),
            Element::DenseNode(n) => x.nodes.push((n.id(), e7(n.nano_lat()), e7(n.nano_lon()), owned(n.tags()))),
            Element::Way(w) => x.ways.push((w.id(), w.refs().collect(), owned(w.tags()))),
            Element::Relation(r) => {
                let members = r
                    .members()
                    .map(|m| {
                        let kind = match m.member_type {
                            RelMemberType::Node => MemberType::Node,
                            RelMemberType::Way => MemberType::Way,
                            RelMemberType::Relation => MemberType::Relation,
                        };
                        (kind, m.member_id, m.role().unwrap_or("").to_string())
                    })
                    .collect();
                x.relations.push((r.id(), members, owned(r.tags())))
            }
        })
        .map_err(|e| Error::Invalid { path: input.into(), msg: e.to_string() })?;
    let (lats, lons): (Vec<i64>, Vec<i64>) = x.nodes.iter().map(|n| (n.1, n.2)).unzip();
    let (Some(&lat0), Some(&lat1), Some(&lon0), Some(&lon1)) =
        (lats.iter().min(), lats.iter().max(), lons.iter().min(), lons.iter().max())
    else {
        return Err(Error::NotOsm { path: input.into(), reason: "it holds no nodes".into() });
    };
    let ids = x.nodes.iter().map(|n| n.0).chain(x.ways.iter().map(|w| w.0)).chain(x.relations.iter().map(|r| r.0));
    let (min_id, max_id) = ids.fold((i64::MAX, 0), |(a, b), id| (a.min(id), b.max(id)));
    if min_id < 1 {
        return Err(Error::Invalid {
            path: input.into(),
            msg: format!("id {min_id}: copies are renumbered from ids above 0"),
        });
    }
    let stride = max_id + 1;
    let cols = (copies as f64).sqrt().ceil() as usize;
    let rows = copies.div_ceil(cols) as i64;
    let gap = (GAP_DEG * super::pbf_write::E7) as i64;
    let (step_lat, step_lon) = (lat1 - lat0 + gap, lon1 - lon0 + gap);
    let shift = |c: usize| ((c / cols) as i64 * step_lat, (c % cols) as i64 * step_lon);
    let deg = |v: i64| v as f64 / super::pbf_write::E7;
    let bounds = GeoBox {
        min_lat: deg(lat0),
        min_lon: deg(lon0),
        max_lat: deg(lat1 + (rows - 1) * step_lat),
        max_lon: deg(lon1 + (cols as i64 - 1) * step_lon),
    };
    if !(bounds.max_lat <= 90.0 && bounds.max_lon <= 180.0) {
        return Err(Error::Usage(format!("{copies} copies of {} do not fit on the globe ({bounds})", input.display())));
    }
    crate::util::output::write_atomic(output, |file| {
        let mut w = PbfWriter::new(file, Some(bounds))?;
        for c in 0..copies {
            let (off, (dlat, dlon)) = (c as i64 * stride, shift(c));
            for (id, lat, lon, tags) in &x.nodes {
                w.node(id + off, lat + dlat, lon + dlon, &borrowed(tags))?;
            }
        }
        for c in 0..copies {
            let off = c as i64 * stride;
            for (id, refs, tags) in &x.ways {
                let refs: Vec<i64> = refs.iter().map(|r| r + off).collect();
                w.way(id + off, &refs, &borrowed(tags))?;
            }
        }
        for c in 0..copies {
            let off = c as i64 * stride;
            for (id, members, tags) in &x.relations {
                let members: Vec<(MemberType, i64, &str)> =
                    members.iter().map(|m| (m.0, m.1 + off, m.2.as_str())).collect();
                w.relation(id + off, &members, &borrowed(tags))?;
            }
        }
        w.finish().map(|_| ())
    })?;
    let bytes = std::fs::metadata(output).map_err(|e| Error::io(output, e))?.len();
    let n = copies as u64;
    Ok(Replicated {
        nodes: n * x.nodes.len() as u64,
        ways: n * x.ways.len() as u64,
        relations: n * x.relations.len() as u64,
        bytes,
        bounds,
    })
}
