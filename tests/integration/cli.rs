//! The `opal-build` command line: help, argument forms, and one clear error line, a non-zero
//! exit and no output file for every kind of bad input.

use crate::readers::{square, write_xml};
use crate::util::{opal_build, sample, scratch};
use std::path::{Path, PathBuf};
use std::process::Output;

const KA_PBF: &str = "osm/ira_2011_09_26_drive_0005_sync.osm.pbf";
const KA_ORIGIN: &str = "49.0113,8.4231";

fn tiles(osm: &Path, origin: &str, bbox: &str, mosaic: &Path) -> Output {
    opal_build(&[
        "tiles",
        "--osm",
        osm.to_str().unwrap(),
        "--origin",
        origin,
        "--bbox",
        bbox,
        "--mosaic",
        mosaic.to_str().unwrap(),
    ])
}

/// Assert a failed run: exit ≠ 0, exactly one stderr line containing every `needle`, and no
/// file left in `dir` but the inputs.
fn assert_fails(out: &Output, dir: &Path, inputs: &[&Path], needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "expected failure, got success; stderr: {stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one error line, got: {stderr}");
    assert!(lines[0].starts_with("opal-build: error: "), "{stderr}");
    for n in needles {
        assert!(lines[0].contains(n), "error line lacks {n:?}: {stderr}");
    }
    let left: Vec<PathBuf> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).filter(|p| !inputs.iter().any(|i| i == p)).collect();
    assert!(left.is_empty(), "files left behind: {left:?}");
}

#[test]
fn every_command_has_help() {
    for args in [&["--help"][..], &["tiles", "--help"], &["help", "tiles"]] {
        let out = opal_build(args);
        assert!(out.status.success(), "{args:?}");
        assert!(String::from_utf8_lossy(&out.stdout).contains("Usage"), "{args:?}");
    }
}

#[test]
fn negative_bbox_is_accepted_in_both_forms_and_output_is_deterministic() {
    let dir = scratch("cli-bbox");
    let (a, b) = (dir.join("a.png"), dir.join("b.png"));
    let osm = sample(KA_PBF);
    let o1 = tiles(&osm, KA_ORIGIN, "-300,-300,300,300", &a);
    assert!(o1.status.success(), "{}", String::from_utf8_lossy(&o1.stderr));
    let o2 = opal_build(&[
        "tiles",
        "--osm",
        osm.to_str().unwrap(),
        &format!("--origin={KA_ORIGIN}"),
        "--bbox=-300,-300,300,300",
        "--mosaic",
        b.to_str().unwrap(),
    ]);
    assert!(o2.status.success(), "{}", String::from_utf8_lossy(&o2.stderr));
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap(), "same input, same bytes");
    let summary = String::from_utf8_lossy(&o1.stdout);
    assert!(summary.contains("read 2163 nodes, 341 ways, 32 relations") && summary.contains("36 tiles"), "{summary}");
}

#[test]
fn preview_is_written() {
    let dir = scratch("cli-preview");
    let (m, p) = (dir.join("m.png"), dir.join("p.png"));
    let out = opal_build(&[
        "tiles",
        "--osm",
        sample(KA_PBF).to_str().unwrap(),
        "--origin",
        KA_ORIGIN,
        "--bbox=-200,-200,200,200",
        "--mosaic",
        m.to_str().unwrap(),
        "--preview",
        p.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let (w, h, _) = opal::util::output::read_rgb_png(&p).unwrap();
    assert!(w > 800 && h >= 800, "preview {w}x{h} has the map and a legend");
}

fn pbf_bytes() -> Vec<u8> {
    std::fs::read(sample(KA_PBF)).unwrap()
}

#[test]
fn truncated_pbf_is_an_error_with_offset() {
    let dir = scratch("bad-truncated");
    let f = dir.join("truncated.osm.pbf");
    let b = pbf_bytes();
    std::fs::write(&f, &b[..b.len() / 2]).unwrap();
    let out = tiles(&f, KA_ORIGIN, "-300,-300,300,300", &dir.join("m.png"));
    assert_fails(&out, &dir, &[&f], &["truncated.osm.pbf", "byte offset"]);
}

#[test]
fn corrupt_pbf_is_an_error_with_offset() {
    let dir = scratch("bad-corrupt");
    let f = dir.join("corrupt.osm.pbf");
    let mut b = pbf_bytes();
    let n = b.len();
    for v in &mut b[n / 2..n / 2 + 64] {
        *v ^= 0x5a;
    }
    std::fs::write(&f, &b).unwrap();
    let out = tiles(&f, KA_ORIGIN, "-300,-300,300,300", &dir.join("m.png"));
    assert_fails(&out, &dir, &[&f], &["corrupt.osm.pbf", "byte offset"]);
}

#[test]
fn empty_file_is_an_error() {
    let dir = scratch("bad-empty");
    let f = dir.join("empty.osm.pbf");
    std::fs::write(&f, b"").unwrap();
    let out = tiles(&f, KA_ORIGIN, "-300,-300,300,300", &dir.join("m.png"));
    assert_fails(&out, &dir, &[&f], &["empty.osm.pbf", "empty"]);
}

#[test]
fn file_that_is_not_osm_is_an_error() {
    let dir = scratch("bad-not-osm");
    let f = dir.join("notes.txt");
    std::fs::write(&f, b"these are not the nodes you are looking for\n").unwrap();
    let out = tiles(&f, KA_ORIGIN, "-300,-300,300,300", &dir.join("m.png"));
    assert_fails(&out, &dir, &[&f], &["notes.txt", "not an OSM file"]);
    let g = dir.join("other.xml");
    std::fs::write(&g, b"<?xml version=\"1.0\"?><gpx><trk/></gpx>").unwrap();
    let out = tiles(&g, KA_ORIGIN, "-300,-300,300,300", &dir.join("m.png"));
    assert_fails(&out, &dir, &[&f, &g], &["other.xml", "<gpx>"]);
}

#[test]
fn malformed_xml_is_an_error_with_offset() {
    let dir = scratch("bad-xml");
    let text = std::fs::read_to_string(sample("osm/ira_2011_09_26_drive_0005_sync.osm")).unwrap();
    let f = dir.join("mismatched.osm");
    std::fs::write(&f, text.replacen("</way>", "</wax>", 1)).unwrap();
    let out = tiles(&f, KA_ORIGIN, "-300,-300,300,300", &dir.join("m.png"));
    assert_fails(&out, &dir, &[&f], &["mismatched.osm", "byte offset"]);
    let g = dir.join("truncated.osm");
    let cut = text[..text.len() / 2].rfind('\n').unwrap();
    std::fs::write(&g, &text[..cut]).unwrap();
    let out = tiles(&g, KA_ORIGIN, "-300,-300,300,300", &dir.join("m.png"));
    assert_fails(&out, &dir, &[&f, &g], &["truncated.osm", "byte offset", "unclosed"]);
    let h = dir.join("badnumber.osm");
    write_xml(&h, "<node id=\"1\" lat=\"48.0\" lon=\"east\"/>");
    let out = tiles(&h, "48,8", "-300,-300,300,300", &dir.join("m.png"));
    assert_fails(&out, &dir, &[&f, &g, &h], &["badnumber.osm", "byte offset", "lon=\"east\""]);
}

#[test]
fn bbox_outside_the_data_is_an_error() {
    let dir = scratch("bad-outside");
    let out = tiles(&sample(KA_PBF), KA_ORIGIN, "5000,5000,5200,5200", &dir.join("m.png"));
    assert_fails(&out, &dir, &[], &["ira_2011_09_26_drive_0005_sync.osm.pbf", "outside the data"]);
}

#[test]
fn origin_more_than_25_km_from_the_region_is_an_error() {
    let dir = scratch("bad-far-origin");
    let out = tiles(&sample(KA_PBF), "49.3,8.4231", "-300,-31900,300,-31300", &dir.join("m.png"));
    assert_fails(&out, &dir, &[], &["25 km"]);
}

#[test]
fn bbox_size_not_a_multiple_of_100_m_is_an_error() {
    let dir = scratch("bad-bbox-size");
    let out = tiles(&sample(KA_PBF), KA_ORIGIN, "-300,-300,350,300", &dir.join("m.png"));
    assert_fails(&out, &dir, &[], &["not a multiple of 100 m"]);
    let out = tiles(&sample(KA_PBF), KA_ORIGIN, "-300,-300,300", &dir.join("m.png"));
    assert_fails(&out, &dir, &[], &["--bbox"]);
}

#[test]
fn element_with_a_node_beyond_25_km_is_an_error_naming_it() {
    let dir = scratch("bad-far-node");
    let f = dir.join("far.osm");
    let body = format!(
        "{}\n<node id=\"9\" lat=\"48.3\" lon=\"8.0\"/>\n\
         <way id=\"77\"><nd ref=\"1\"/><nd ref=\"2\"/><nd ref=\"9\"/><tag k=\"highway\" v=\"primary\"/></way>",
        square(1, 0.0)
    );
    write_xml(&f, &body);
    let out = tiles(&f, "48,8", "-300,-300,300,300", &dir.join("m.png"));
    assert_fails(&out, &dir, &[&f], &["far.osm", "way 77", "node 9", "25 km"]);
}

#[test]
fn unwritable_output_is_an_error_and_leaves_nothing() {
    let dir = scratch("bad-output");
    let out = tiles(&sample(KA_PBF), KA_ORIGIN, "-300,-300,300,300", &dir.join("missing/m.png"));
    assert_fails(&out, &dir, &[], &["missing/m.png"]);
}

/// `opal-build tiles --out DIR --mode ...` with extra arguments.
fn database(dir: &Path, args: &[&str]) -> Output {
    let mut all = vec!["tiles", "--out", dir.to_str().unwrap()];
    all.extend_from_slice(args);
    opal_build(&all)
}

#[test]
fn bad_csv_row_is_an_error_naming_file_and_line() {
    let dir = scratch("bad-csv-row");
    let csv = dir.join("traj_00.csv");
    std::fs::write(&csv, "frame,lat_deg,lon_deg\n0,48.98,8.39\n1,48.98x,8.39\n").unwrap();
    let out_dir = dir.join("db");
    let osm = sample("osm/ira_kitti_00.osm");
    let out =
        database(&out_dir, &["--osm", osm.to_str().unwrap(), "--mode", "train", "--trajectory", csv.to_str().unwrap()]);
    assert_fails(&out, &dir, &[&csv], &["traj_00.csv:3", "48.98x"]);
}

#[test]
fn trajectory_with_no_rows_is_an_error() {
    let dir = scratch("bad-csv-empty");
    let csv = dir.join("traj_00.csv");
    std::fs::write(&csv, "frame,lat_deg,lon_deg\n").unwrap();
    let osm = sample("osm/ira_kitti_00.osm");
    let out = database(
        &dir.join("db"),
        &["--osm", osm.to_str().unwrap(), "--mode", "train", "--trajectory", csv.to_str().unwrap()],
    );
    assert_fails(&out, &dir, &[&csv], &["traj_00.csv", "no position rows"]);
}

#[test]
fn positions_outside_the_region_are_an_error() {
    let dir = scratch("bad-positions-outside");
    let osm = sample("osm/ira_kitti_00.osm");
    let traj = sample("kitti/kitti_00.csv");
    let out = database(
        &dir.join("db"),
        &[
            "--osm",
            osm.to_str().unwrap(),
            "--mode",
            "train",
            "--trajectory",
            traj.to_str().unwrap(),
            "--origin",
            "48.98399076,8.39246072",
            "--bbox=-100,-100,100,100",
        ],
    );
    assert_fails(&out, &dir, &[], &["frame 0", "outside the region"]);
}

#[test]
fn positions_more_than_25_km_away_are_an_error() {
    let dir = scratch("bad-positions-far");
    let csv = dir.join("far.csv");
    std::fs::write(&csv, "lat,lon\n48.98,8.39\n49.30,8.39\n").unwrap();
    let osm = sample("osm/ira_kitti_00.osm");
    let out = database(
        &dir.join("db"),
        &[
            "--osm",
            osm.to_str().unwrap(),
            "--mode",
            "train",
            "--trajectory",
            csv.to_str().unwrap(),
            "--origin",
            "48.98,8.39",
            "--bbox=-300,-300,300,300",
        ],
    );
    assert_fails(&out, &dir, &[&csv], &["frame 1", "25 km"]);
}

#[test]
fn empty_road_database_is_an_error() {
    let dir = scratch("bad-empty-db");
    // a building and no roads
    let f = dir.join("no_roads.osm");
    let body = format!(
        "{}\n<way id=\"5\"><nd ref=\"1\"/><nd ref=\"2\"/><nd ref=\"3\"/><nd ref=\"4\"/><nd ref=\"1\"/><tag k=\"building\" v=\"yes\"/></way>",
        square(1, 0.0)
    );
    write_xml(&f, &body);
    let out = database(
        &dir.join("db"),
        &["--osm", f.to_str().unwrap(), "--mode", "db", "--origin", "48,8", "--bbox=-100,-100,100,100"],
    );
    assert_fails(&out, &dir, &[&f], &["no_roads.osm", "road database is empty"]);
}

#[test]
fn unwritable_database_folder_is_an_error() {
    let dir = scratch("bad-db-folder");
    let blocker = dir.join("file");
    std::fs::write(&blocker, b"not a folder").unwrap();
    let out = database(
        &blocker.join("db"),
        &[
            "--osm",
            sample(KA_PBF).to_str().unwrap(),
            "--mode",
            "db",
            "--origin",
            "49.0113,8.4231",
            "--bbox=-300,-300,300,300",
        ],
    );
    assert_fails(&out, &dir, &[&blocker], &["file/db"]);
}
