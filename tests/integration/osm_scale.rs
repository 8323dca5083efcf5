//! Reading only a region of a large OSM file (issue 30): a file of many renumbered, shifted
//! copies of a real extract gives, for a region of the extract, exactly the mosaic and the tile
//! database the extract itself gives; an unsorted file and XML give what a sorted PBF gives.

use crate::util::{ok, opal_build, sample, scratch, shared};
use opal::geo::projection::Projection;
use opal::map::mosaic::Region;
use opal::map::osm::pbf_write::{MemberType, PbfWriter};
use opal::map::osm::{self, region, OsmData};
use opal::map::render::read_regions_of;
use std::path::Path;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

const VADUZ: &str = "47.1365,9.5215";
const BBOX: &str = "--bbox=-500,-500,500,500";

fn liechtenstein() -> std::path::PathBuf {
    shared("real/osm/other/liechtenstein-2013-08-03.osm.pbf")
}

/// The tiles of a database, in row order.
fn tiles_of(db: &Path) -> Vec<opal::tiledb::format::Tile> {
    let db = opal::tiledb::TileDb::open(db).unwrap();
    db.read_range(0..db.len()).unwrap()
}

#[test]
fn a_region_of_many_copies_of_an_extract_renders_and_builds_as_the_extract_itself() {
    let dir = scratch("osm-scale");
    // named to end in the extract's digits: a road database's sequence is the digits ending its
    // file's name, and the tiles' ids hash it
    let big = dir.join("copies-9-of-03.osm.pbf");
    let r = osm::replicate::replicate(&liechtenstein(), &big, 9).unwrap();
    assert_eq!(r.nodes, 9 * 65733, "{r:?}");
    for (name, file) in [("small", liechtenstein()), ("big", big.clone())] {
        let m = dir.join(format!("{name}.png"));
        ok(opal_build(&["tiles", "--osm", s(&file), "--origin", VADUZ, BBOX, "--mosaic", s(&m)]));
        let db = dir.join(format!("{name}_db"));
        let args = ["tiles", "--osm", s(&file), "--origin", VADUZ, BBOX, "--mode", "db", "--db-inset", "50"];
        ok(opal_build(&[&args[..], &["--out", s(&db)]].concat()));
    }
    let read = |f: &str| std::fs::read(dir.join(f)).unwrap();
    assert!(read("small.png") == read("big.png"), "the mosaics differ");
    let (small, large) = (tiles_of(&dir.join("small_db")), tiles_of(&dir.join("big_db")));
    assert!(small.len() > 100, "{} road tiles", small.len());
    assert!(small == large, "the road databases differ");
    // what the region read holds: ways and multipolygons that cross the region's edge, whole
    let proj = Projection::new(47.1365, 9.5215);
    let region = Region::new(-500.0, -500.0, 500.0, 500.0).unwrap();
    let regions = read_regions_of(&proj, &region);
    let data = osm::read_regions(&big, &regions).unwrap();
    let whole = osm::read(&liechtenstein()).unwrap();
    assert_eq!(data.counts.nodes, 9 * whole.counts.nodes, "every node of the file is seen");
    assert!(data.ways.len() * 10 < whole.ways.len(), "{} of {} ways kept", data.ways.len(), whole.ways.len());
    let inside = |id: &i64| data.coords.get(id).is_some_and(|c| regions.contains(c[0], c[1]));
    let crossing = |refs: &[i64]| refs.iter().any(inside) && !refs.iter().all(inside);
    assert!(data.ways.iter().any(|w| w.classes.drawable() && crossing(&w.refs)), "no way crosses the edge");
    let ways: std::collections::HashMap<i64, &osm::Way> = data.ways.iter().map(|w| (w.id, w)).collect();
    let crossing_relation = data.relations.iter().any(|r| {
        let refs: Vec<i64> = r.members.iter().flat_map(|m| ways[&m.0].refs.clone()).collect();
        crossing(&refs)
    });
    assert!(crossing_relation, "no multipolygon crosses the edge");
    for w in &data.ways {
        assert!(w.refs.iter().all(|id| data.coords.contains_key(id)), "way {}: a node is missing", w.id);
    }
    // one read serving two regions (Vaduz in copy 0 and in copy 4, the next row's middle copy)
    // keeps what the two reads keep
    let [vaduz] = regions.boxes() else { panic!("one region") };
    // 3 x 3 copies: the span is 3 extents and 2 gaps of 0.01°, a step one extent and a gap
    let step = |span: f64| (span + 0.01) / 3.0;
    let (slat, slon) = (step(r.bounds.max_lat - r.bounds.min_lat), step(r.bounds.max_lon - r.bounds.min_lon));
    let shifted = osm::GeoBox {
        min_lat: vaduz.min_lat + slat,
        max_lat: vaduz.max_lat + slat,
        min_lon: vaduz.min_lon + slon,
        max_lon: vaduz.max_lon + slon,
    };
    let ids = |d: &OsmData| d.ways.iter().map(|w| w.id).collect::<std::collections::BTreeSet<_>>();
    let other = osm::read_regions(&big, &region::Regions::new(vec![shifted]).unwrap()).unwrap();
    let both = osm::read_regions(&big, &region::Regions::new(vec![*vaduz, shifted]).unwrap()).unwrap();
    assert!(!ids(&other).is_empty() && ids(&other).is_disjoint(&ids(&data)), "copy 4's ways are its own");
    assert_eq!(ids(&both), ids(&data).union(&ids(&other)).copied().collect());
}

/// `data` as comparable text: ways (id, refs), relations (id, members), coordinates by id,
/// tagged nodes and props.
fn content(data: &OsmData) -> String {
    let mut coords: Vec<(i64, [f64; 2])> = data.coords.iter().map(|(k, v)| (*k, *v)).collect();
    coords.sort_by_key(|c| c.0);
    let ways: Vec<(i64, &[i64])> = data.ways.iter().map(|w| (w.id, &w.refs[..])).collect();
    let relations: Vec<(i64, &[(i64, osm::Role)])> = data.relations.iter().map(|r| (r.id, &r.members[..])).collect();
    let nodes: Vec<i64> = data.nodes.iter().map(|n| n.id).collect();
    let props: Vec<i64> = data.props.iter().map(|p| p.id).collect();
    format!("{ways:?}\n{relations:?}\n{coords:?}\n{nodes:?}\n{props:?}")
}

#[test]
fn an_unsorted_file_and_xml_keep_what_a_sorted_pbf_keeps() {
    let dir = scratch("osm-scale-order");
    // a street across the region's edge, a building inside, a forest ring around the region with
    // no node inside, a tree inside and one outside; the region: 0.001° around (47, 9)
    let nodes = [
        (1, 470_000_000, 89_980_000),
        (2, 470_000_000, 90_020_000),
        (3, 470_000_500, 90_000_000),
        (4, 470_000_500, 90_000_500),
        (5, 470_001_000, 90_000_500),
        (6, 469_950_000, 89_950_000),
        (7, 469_950_000, 90_050_000),
        (8, 470_050_000, 90_050_000),
        (9, 470_050_000, 89_950_000),
        (10, 470_000_200, 90_000_200),
        (11, 471_000_000, 91_000_000),
    ];
    let tree: &[(&str, &str)] = &[("natural", "tree")];
    let write = |path: &Path, sorted: bool| {
        let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
        let mut w = PbfWriter::new(f, None).unwrap();
        let ways = |w: &mut PbfWriter<_>| {
            w.way(20, &[1, 2], &[("highway", "residential")]).unwrap();
            w.way(21, &[3, 4, 5, 3], &[("building", "yes")]).unwrap();
            w.way(22, &[6, 7, 8, 9, 6], &[]).unwrap();
        };
        if !sorted {
            ways(&mut w);
        }
        for (id, lat, lon) in nodes {
            w.node(id, lat, lon, if id >= 10 { tree } else { &[] }).unwrap();
        }
        if sorted {
            ways(&mut w);
        }
        w.relation(30, &[(MemberType::Way, 22, "outer")], &[("type", "multipolygon"), ("landuse", "forest")]).unwrap();
        w.finish().unwrap();
    };
    let (sorted, unsorted) = (dir.join("sorted.osm.pbf"), dir.join("unsorted.osm.pbf"));
    write(&sorted, true);
    write(&unsorted, false);
    let b = osm::GeoBox { min_lat: 46.9999, min_lon: 8.9999, max_lat: 47.0001, max_lon: 9.0001 };
    let regions = region::Regions::new(vec![b]).unwrap();
    let a = osm::read_regions(&sorted, &regions).unwrap();
    assert_eq!(a.ways.iter().map(|w| w.id).collect::<Vec<_>>(), [20, 21, 22], "the street, the building, the ring");
    assert_eq!(a.relations.len(), 1, "the forest around the region");
    assert_eq!(a.props.iter().map(|p| p.id).collect::<Vec<_>>(), [10], "the tree inside only");
    assert_eq!(content(&osm::read_regions(&unsorted, &regions).unwrap()), content(&a));
    // the same elements as XML, sorted and not
    let xml_nodes: String = nodes
        .iter()
        .map(|&(id, lat, lon)| {
            let (lat, lon) = (lat as f64 / 1e7, lon as f64 / 1e7);
            let tag = if id >= 10 { r#"<tag k="natural" v="tree"/>"# } else { "" };
            format!("<node id=\"{id}\" lat=\"{lat:.7}\" lon=\"{lon:.7}\">{tag}</node>\n")
        })
        .collect();
    let nd = |refs: &[i64]| refs.iter().map(|r| format!("<nd ref=\"{r}\"/>")).collect::<String>();
    let xml_ways = format!(
        "<way id=\"20\">{}<tag k=\"highway\" v=\"residential\"/></way>\n<way id=\"21\">{}<tag k=\"building\" \
         v=\"yes\"/></way>\n<way id=\"22\">{}</way>\n",
        nd(&[1, 2]),
        nd(&[3, 4, 5, 3]),
        nd(&[6, 7, 8, 9, 6])
    );
    let rel = r#"<relation id="30"><member type="way" ref="22" role="outer"/><tag k="type" v="multipolygon"/><tag k="landuse" v="forest"/></relation>"#;
    for (name, body) in
        [("sorted.osm", format!("{xml_nodes}{xml_ways}{rel}")), ("unsorted.osm", format!("{xml_ways}{xml_nodes}{rel}"))]
    {
        let f = dir.join(name);
        crate::readers::write_xml(&f, &body);
        assert_eq!(content(&osm::read_regions(&f, &regions).unwrap()), content(&a), "{name}");
    }
    // a region the forest does not reach keeps nothing of it
    let far = osm::GeoBox { min_lat: 47.2, min_lon: 9.2, max_lat: 47.3, max_lon: 9.3 };
    let none = osm::read_regions(&sorted, &region::Regions::new(vec![far]).unwrap()).unwrap();
    assert!(none.ways.is_empty() && none.relations.is_empty() && none.coords.is_empty());
    // the same data as XML and as PBF, cut to a region of the drive
    let (xml, pbf) =
        (sample("osm/ira_2011_09_26_drive_0005_sync.osm"), sample("osm/ira_2011_09_26_drive_0005_sync.osm.pbf"));
    let proj = Projection::new(49.0113, 8.4231);
    let regions = read_regions_of(&proj, &Region::new(-100.0, -100.0, 100.0, 100.0).unwrap());
    let (x, p) = (osm::read_regions(&xml, &regions).unwrap(), osm::read_regions(&pbf, &regions).unwrap());
    assert!(!p.ways.is_empty());
    assert_eq!(content(&x), content(&p));
}

#[test]
fn one_command_builds_a_database_per_trajectory_from_one_read() {
    let dir = scratch("osm-scale-several");
    let drive = |name: &str, pts: &[(f64, f64)]| {
        let p = dir.join(name);
        let rows: String = pts.iter().map(|(lat, lon)| format!("{lat},{lon}\n")).collect();
        std::fs::write(&p, format!("lat,lon\n{rows}")).unwrap();
        p
    };
    let vaduz = drive("drive_01.csv", &[(47.1365, 9.5215), (47.1370, 9.5220), (47.1375, 9.5226)]);
    let schaan = drive("drive_02.csv", &[(47.1660, 9.5100), (47.1664, 9.5106)]);
    let osm = liechtenstein();
    let tiles = |extra: &[&str]| opal_build(&[&["tiles", "--osm", s(&osm)][..], extra].concat());
    for (mode, flag) in [("train", "--trajectory"), ("db", "--around")] {
        let out = dir.join(format!("{{seq}}_{mode}"));
        let ran = tiles(&["--mode", mode, flag, s(&vaduz), flag, s(&schaan), "--out", s(&out)]);
        assert!(ran.status.success(), "{}", ran.context());
        assert!(String::from_utf8_lossy(&ran.stdout).contains("2 databases from 1 read"), "{}", ran.context());
        // each as its own command would build it
        for (seq, track) in [("01", &vaduz), ("02", &schaan)] {
            let alone = dir.join(format!("alone_{seq}_{mode}"));
            ok(tiles(&["--mode", mode, flag, s(track), "--seq", seq, "--out", s(&alone)]));
            let together = dir.join(format!("{seq}_{mode}"));
            let (a, b) = (tiles_of(&alone), tiles_of(&together));
            assert!(!a.is_empty() && a == b, "{mode} {seq}: the databases differ");
            let png = |d: &Path| std::fs::read(d.join("mosaic.png")).unwrap();
            assert!(png(&alone) == png(&together), "{mode} {seq}: the mosaics differ");
        }
    }
    // several need {seq} in --out, and distinct sequences
    let ran =
        tiles(&["--mode", "train", "--trajectory", s(&vaduz), "--trajectory", s(&schaan), "--out", s(&dir.join("x"))]);
    assert!(!ran.status.success() && String::from_utf8_lossy(&ran.stderr).contains("{seq}"), "{}", ran.context());
    let out = dir.join("{seq}_twice");
    let ran = tiles(&["--mode", "train", "--trajectory", s(&vaduz), "--trajectory", s(&vaduz), "--out", s(&out)]);
    assert!(!ran.status.success() && String::from_utf8_lossy(&ran.stderr).contains("01_twice"), "{}", ran.context());
}
