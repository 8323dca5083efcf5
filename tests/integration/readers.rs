//! OSM readers: PBF and XML of the same content give the same map data and mosaics; ids of
//! different element types never collide; absent node references are dropped and counted.

use crate::util::{sample, scratch, shared};
use opal::geo::projection::Projection;
use opal::map::mosaic::Region;
use opal::map::osm::{self, OsmData};
use opal::map::render::render_data;
use opal::util::progress::Progress;
use std::collections::BTreeMap;
use std::path::Path;

/// The content of `OsmData` in a canonical order (readers may differ in element order when
/// the files do: `osmium sort` reorders).
fn canonical(d: &OsmData) -> String {
    let mut nodes = d.nodes.clone();
    nodes.sort_by_key(|n| n.id);
    let mut ways = d.ways.clone();
    ways.sort_by_key(|w| w.id);
    let mut rels = d.relations.clone();
    rels.sort_by_key(|r| r.id);
    let coords: BTreeMap<i64, [u64; 2]> =
        d.coords.iter().map(|(k, v)| (*k, [v[0].to_bits(), v[1].to_bits()])).collect();
    format!("{:?}\n{nodes:?}\n{ways:?}\n{rels:?}\n{coords:?}", d.counts)
}

fn check_same(pbf: &Path, xml: &Path, origin: (f64, f64), region: Region) {
    let (a, b) = (osm::read(pbf).unwrap(), osm::read(xml).unwrap());
    assert!(!a.ways.is_empty() && !a.coords.is_empty());
    assert_eq!(canonical(&a), canonical(&b), "{} vs {}", pbf.display(), xml.display());
    let proj = Projection::new(origin.0, origin.1);
    let (ma, _) = render_data(&a, &proj, &region, Default::default(), &Progress::hidden()).unwrap();
    let (mb, _) = render_data(&b, &proj, &region, Default::default(), &Progress::hidden()).unwrap();
    assert!(ma.data.iter().any(|&v| v > 0), "the mosaic is not empty");
    assert_eq!(ma, mb, "mosaics of {} and {}", pbf.display(), xml.display());
}

#[test]
fn pbf_and_xml_of_karlsruhe_with_buildings_agree() {
    check_same(
        &sample("osm/ira_2011_09_26_drive_0005_sync.osm.pbf"),
        &sample("osm/ira_2011_09_26_drive_0005_sync.osm"),
        (49.0113, 8.4231),
        Region::new(-400.0, -400.0, 400.0, 400.0).unwrap(),
    );
}

#[test]
fn pbf_and_xml_of_kitti_00_roads_agree() {
    check_same(
        &shared("real/osm/karlsruhe/ira_kitti_00.osm.pbf"),
        &shared("real/osm/karlsruhe/ira_kitti_00.osm"),
        (48.98399076, 8.39246072),
        Region::new(-400.0, -400.0, 400.0, 400.0).unwrap(),
    );
}

/// A tiny OSM XML document around (48.0, 8.0).
pub fn write_xml(path: &Path, body: &str) {
    let doc = format!("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<osm version=\"0.6\">\n{body}\n</osm>\n");
    std::fs::write(path, doc).unwrap();
}

/// Four nodes of a ~40 m square near (48, 8), ids base..base+3.
pub fn square(base: i64, dlat: f64) -> String {
    let (lat, lon) = (48.0 + dlat, 8.0);
    let d = 0.0004;
    [(0.0, 0.0), (0.0, d), (d, d), (d, 0.0)]
        .iter()
        .enumerate()
        .map(|(i, (a, b))| format!("<node id=\"{}\" lat=\"{:.7}\" lon=\"{:.7}\"/>", base + i as i64, lat + a, lon + b))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The mosaic and map data of the 200 m square around (48, 8) of the file `f`.
fn render_square(f: &Path) -> (opal::map::mosaic::Mosaic, opal::map::mapdata::MapData) {
    let data = osm::read(f).unwrap();
    let proj = Projection::new(48.0, 8.0);
    let region = Region::new(-100.0, -100.0, 100.0, 100.0).unwrap();
    render_data(&data, &proj, &region, Default::default(), &Progress::hidden()).unwrap()
}

#[test]
fn way_and_relation_with_the_same_id_are_both_drawn() {
    let dir = scratch("same-id");
    let f = dir.join("same_id.osm");
    let body = format!(
        "{}\n{}\n\
         <way id=\"52\"><nd ref=\"1\"/><nd ref=\"2\"/><nd ref=\"3\"/><nd ref=\"4\"/><nd ref=\"1\"/><tag k=\"natural\" v=\"water\"/></way>\n\
         <way id=\"60\"><nd ref=\"11\"/><nd ref=\"12\"/><nd ref=\"13\"/><nd ref=\"14\"/><nd ref=\"11\"/></way>\n\
         <relation id=\"52\"><member type=\"way\" ref=\"60\" role=\"outer\"/><tag k=\"type\" v=\"multipolygon\"/><tag k=\"building\" v=\"yes\"/></relation>",
        square(1, 0.0),
        square(11, -0.0008)
    );
    write_xml(&f, &body);
    let (m, map) = render_square(&f);
    assert_eq!(map.areas.len(), 2);
    let h = m.histogram();
    assert!(h[0][1] > 0, "the relation's building is drawn");
    assert!(h[0][7] > 0, "the way's water is drawn");
    assert!(h[1][5] > 0, "the building outline is drawn");
}

#[test]
fn absent_node_references_are_dropped_and_counted() {
    let dir = scratch("absent-refs");
    let f = dir.join("absent.osm");
    let body = format!(
        "{}\n<way id=\"7\"><nd ref=\"1\"/><nd ref=\"999\"/><nd ref=\"2\"/><nd ref=\"3\"/><tag k=\"highway\" v=\"residential\"/></way>",
        square(1, 0.0)
    );
    write_xml(&f, &body);
    let (m, map) = render_square(&f);
    assert_eq!((map.stats.absent_refs, map.stats.ways_with_absent_refs), (1, 1));
    assert_eq!(map.lines.len(), 1);
    assert_eq!(map.lines[0].xy.len(), 3);
    assert!(m.histogram()[1][8] > 0, "the road is drawn");
}
