//! Tile databases: written by `opal-build tiles --out`, read back by `TileDb` and by pyarrow,
//! checked against `schemas/tiles.json`, byte-identical for the same input.

use crate::util::{json, ok, opal_build, root, sample, scratch};
use opal::map::mapdata::MapData;
use opal::tiledb::{read_manifest, Kind, TileDb};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The Karlsruhe road database (buildings sample), 50 m inset.
fn build_roads(dir: &Path) -> String {
    ok(opal_build(&[
        "tiles",
        "--osm",
        sample("osm/ira_2011_09_26_drive_0005_sync.osm.pbf").to_str().unwrap(),
        "--origin",
        "49.0113,8.4231",
        "--bbox=-400,-400,400,400",
        "--db-inset",
        "50",
        "--out",
        dir.to_str().unwrap(),
        "--mode",
        "db",
    ]))
}

/// Training tiles along KITTI 00 on the roads-only extract.
pub fn build_train(dir: &Path) -> String {
    ok(opal_build(&[
        "tiles",
        "--osm",
        sample("osm/ira_kitti_00.osm").to_str().unwrap(),
        "--trajectory",
        sample("kitti/kitti_00.csv").to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
        "--mode",
        "train",
    ]))
}

#[test]
fn road_database_reads_back_and_matches_the_mosaic() {
    let dir = scratch("db-roads");
    let summary = build_roads(&dir);
    assert!(summary.contains("db tiles"), "{summary}");
    let db = TileDb::open(&dir).unwrap();
    db.verify().unwrap();
    assert_eq!(db.manifest.kind, Kind::Db);
    assert!(db.len() > 3000, "{} tiles", db.len());
    // every tile lies 50 m inside the region, is a db tile, and its raster is the mosaic crop
    let (_, _, mosaic) = crate::util::png_chw(&dir.join("mosaic.png"));
    let region = opal::tiledb::region_of(&db.manifest).unwrap();
    let m = opal::map::mosaic::Mosaic { region, width: region.width_px(), height: region.height_px(), data: mosaic };
    for row in [0, 1, db.len() / 2, db.len() - 1] {
        let t = db.get(row).unwrap();
        assert_eq!((t.meta.kind, t.meta.frame, t.meta.seq.as_str()), (Kind::Db, -1, "ira_2011_09_26_drive_0005_sync"));
        assert!(t.meta.east.abs() <= 350.0 && t.meta.north.abs() <= 350.0);
        assert_eq!(t.raster, m.crop([t.meta.east, t.meta.north]).raster, "row {row}");
        assert_eq!(db.get_by_id(t.meta.tile_id).unwrap().unwrap(), t);
    }
    // road tiles are centred on roads: a ways pixel within 1 px of the centre (the centre lies in
    // pixels 99..=100 after snapping; the spec measured 93-99.9 % for the reference's databases)
    let near_way = |r: &[u8]| (98..=101).any(|y| (98..=101).any(|x| r[40_000 + y * 200 + x] != 0));
    let on_road = db.iter().filter(|t| near_way(&t.as_ref().unwrap().raster)).count();
    assert!(on_road as f64 > 0.95 * db.len() as f64, "{on_road} of {}", db.len());
}

#[test]
fn training_database_has_one_tile_per_frame_in_parts() {
    let dir = scratch("db-train");
    let summary = build_train(&dir);
    let db = TileDb::open(&dir).unwrap();
    assert_eq!(db.len(), 4541, "{summary}");
    assert!(db.manifest.files.len() >= 2, "split into parts");
    assert_eq!(db.manifest.files.iter().map(|f| f.rows).sum::<usize>(), 4541);
    let frames: Vec<i32> = db.metas().iter().map(|m| m.frame).collect();
    assert_eq!(frames, (0..4541).collect::<Vec<_>>());
    assert!(db.metas().iter().all(|m| m.kind == Kind::Train && m.seq == "00"));
    // the region and origin are the reference's: the trajectory's lat/lon midpoint, 100 m grid + 100 m
    let p = &db.manifest.provenance;
    assert_eq!(p.region, [-400.0, -400.0, 400.0, 400.0]);
    assert!((p.projection_origin[0] - 48.98399076).abs() < 1e-8 && (p.projection_origin[1] - 8.39246072).abs() < 1e-8);
    // east/north are the trajectory CSV's train-projection columns (1e-4 m rounding)
    let csv = std::fs::read_to_string(sample("kitti/kitti_00.csv")).unwrap();
    let row: Vec<f64> = csv.lines().nth(1001).unwrap().split(',').map(|v| v.parse().unwrap()).collect();
    let t = db.get(1000).unwrap();
    assert!((t.meta.east - row[4]).abs() < 1e-4 && (t.meta.north - row[5]).abs() < 1e-4);
    assert!(t.raster[40_000..80_000].contains(&8), "a road near frame 1000");
    // reading the last row crosses into the second part
    assert_eq!(db.get(4540).unwrap().meta.frame, 4540);
}

#[test]
fn same_input_gives_byte_identical_files() {
    let dir = scratch("db-determinism");
    build_roads(&dir);
    let first: Vec<(PathBuf, Vec<u8>)> = files(&dir);
    build_roads(&dir);
    let second = files(&dir);
    assert_eq!(first.len(), second.len());
    for ((p, a), (_, b)) in first.iter().zip(&second) {
        assert!(a == b, "{} differs between two runs", p.display());
    }
}

fn files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    v.sort();
    v.into_iter().map(|p| (p.clone(), std::fs::read(&p).unwrap())).collect()
}

#[test]
fn written_file_follows_the_published_schema() {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let dir = scratch("db-schema");
    build_roads(&dir);
    let schema = json(&root().join("schemas/tiles.json"));
    let m = read_manifest(&dir).unwrap();
    assert_eq!(schema["schema_version"].as_u64().unwrap() as u32, m.schema_version);
    crate::util::check_schema(&dir.join(&m.files[0].name), &root().join("schemas/tiles.json"));
    let pq = SerializedFileReader::new(std::fs::File::open(dir.join(&m.files[0].name)).unwrap()).unwrap();
    let kv: Vec<String> =
        pq.metadata().file_metadata().key_value_metadata().unwrap().iter().map(|k| k.key.clone()).collect();
    for key in schema["metadata"].as_object().unwrap().keys() {
        assert!(kv.contains(key), "metadata key {key} missing: {kv:?}");
    }
    // row groups bounded, zstd, no statistics on the raster
    for rg in pq.metadata().row_groups() {
        assert!(rg.num_rows() <= 256);
        let raster = rg.column(8);
        assert_eq!(raster.compression().to_string(), "ZSTD(ZstdLevel(1))");
        assert!(raster.statistics().is_none());
    }
}

#[test]
fn pyarrow_reads_the_database() {
    let dir = scratch("db-pyarrow");
    build_roads(&dir);
    let db = TileDb::open(&dir).unwrap();
    let out = Command::new(crate::util::python())
        .arg(root().join("scripts/read_tiles.py"))
        .arg(&dir)
        .args(["--json", "--check"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(s["rows"].as_u64().unwrap() as usize, db.len());
    assert_eq!(s["raster_shapes"], serde_json::json!([[3, 200, 200]]));
    assert_eq!(s["kinds"], serde_json::json!(["db"]));
    assert_eq!((s["geo_version"].as_str(), s["geo_encoding"].as_str()), (Some("1.1.0"), Some("WKB")));
    assert_eq!(s["geo_types"], serde_json::json!(["Point"]));
    assert!(s["geometry_matches_lat_lon"].as_bool().unwrap());
    let first = &db.metas()[0];
    assert_eq!(s["first"]["lat"].as_f64().unwrap(), first.lat);
    assert_eq!(s["first"]["east"].as_f64().unwrap(), first.east);
    assert_eq!(s["max_class"][1].as_u64().unwrap(), 8, "roads and their outlines in the ways channel");
}

#[test]
fn tiles_at_given_east_north_positions_equal_the_golden_crops() {
    let golden = crate::util::shared("golden-raster/liechtenstein_vaduz");
    let g = json(&golden.join("golden.json"));
    let dir = scratch("db-positions");
    let csv = dir.join("queries.csv");
    let queries = g["queries"].as_array().unwrap();
    let rows: Vec<String> = queries
        .iter()
        .map(|q| format!("{:?},{:?}", q["enu_xy"][0].as_f64().unwrap(), q["enu_xy"][1].as_f64().unwrap()))
        .collect();
    std::fs::write(&csv, format!("east,north\n{}\n", rows.join("\n"))).unwrap();
    let out = dir.join("db");
    ok(opal_build(&[
        "tiles",
        "--osm",
        crate::util::shared("real/osm/other/liechtenstein-2013-08-03.osm.pbf").to_str().unwrap(),
        "--origin",
        "47.1365,9.5215",
        "--bbox=-500,-500,500,500",
        "--positions",
        csv.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--mode",
        "db",
    ]));
    let db = TileDb::open(&out).unwrap();
    assert_eq!(db.len(), queries.len());
    // the building rays: cast from the footprints at each exact position (not the raster's
    // snapped crop centre)
    let osm = opal::map::osm::read(&crate::util::shared("real/osm/other/liechtenstein-2013-08-03.osm.pbf")).unwrap();
    let proj = opal::geo::projection::Projection::new(47.1365, 9.5215);
    let region = opal::map::mosaic::Region::new(-500.0, -500.0, 500.0, 500.0).unwrap();
    let footprints =
        opal::map::footprints::Footprints::of(&MapData::build(&osm, &proj, region.rect(), Default::default()).unwrap());
    let mut seeing = 0;
    for (row, q) in queries.iter().enumerate() {
        let (_, _, want) = crate::util::png_chw(&golden.join(q["tile_png"].as_str().unwrap()));
        let t = db.get(row).unwrap();
        assert_eq!((t.meta.kind, t.meta.frame), (Kind::Db, -1));
        assert!(t.raster == want, "{}: stored raster differs from the golden crop", q["name"]);
        assert_eq!(t.building_rays, footprints.rays([t.meta.east, t.meta.north]), "{}", q["name"]);
        seeing += t.building_rays.iter().filter(|&&d| d > 0.0).count();
    }
    assert!(seeing > 360, "{seeing} rays see a building over {} tiles", queries.len());
}

#[test]
fn corridor_keeps_road_samples_near_the_trajectory() {
    let dir = scratch("db-corridor");
    let traj = sample("kitti/kitti_00.csv");
    ok(opal_build(&[
        "tiles",
        "--osm",
        sample("osm/ira_kitti_00.osm").to_str().unwrap(),
        "--around",
        traj.to_str().unwrap(),
        "--margin",
        "10",
        "--out",
        dir.to_str().unwrap(),
        "--mode",
        "db",
    ]));
    let db = TileDb::open(&dir).unwrap();
    let track: Vec<opal::geo::positions::Position> = opal::geo::positions::read_csv(&traj, "00", false).unwrap();
    let o = db.manifest.provenance.projection_origin;
    let proj = opal::geo::projection::Projection::new(o[0], o[1]);
    let xy: Vec<[f64; 2]> = track.iter().map(|p| proj.project(p.lat, p.lon).unwrap()).collect();
    assert!(db.len() > 1000, "{} tiles", db.len());
    for m in db.metas().iter().step_by(7) {
        let d = xy.iter().map(|q| (q[0] - m.east).hypot(q[1] - m.north)).fold(f64::INFINITY, f64::min);
        assert!(d <= 10.0, "sample {} m from the trajectory", d);
    }
}

#[test]
fn training_tiles_from_kitti_poses_match_those_from_the_trajectory() {
    let dir = scratch("db-poses");
    let calib = dir.join("calib.txt");
    std::fs::write(&calib, crate::positions::CALIB_00).unwrap();
    let traj = sample("kitti/kitti_00.csv");
    let (a, b) = (dir.join("from_poses"), dir.join("from_csv"));
    ok(opal_build(&[
        "tiles",
        "--osm",
        sample("osm/ira_kitti_00.osm").to_str().unwrap(),
        "--kitti-poses",
        crate::util::shared("real/kitti_odometry/poses/00.txt").to_str().unwrap(),
        "--kitti-calib",
        calib.to_str().unwrap(),
        "--anchor",
        traj.to_str().unwrap(),
        "--origin",
        "48.98399076,8.39246072",
        "--bbox=-400,-400,400,400",
        "--out",
        a.to_str().unwrap(),
        "--mode",
        "train",
    ]));
    ok(opal_build(&[
        "tiles",
        "--osm",
        sample("osm/ira_kitti_00.osm").to_str().unwrap(),
        "--trajectory",
        traj.to_str().unwrap(),
        "--origin",
        "48.98399076,8.39246072",
        "--bbox=-400,-400,400,400",
        "--out",
        b.to_str().unwrap(),
        "--mode",
        "train",
    ]));
    let (da, db) = (TileDb::open(&a).unwrap(), TileDb::open(&b).unwrap());
    assert_eq!(da.len(), 4541);
    let worst =
        da.metas().iter().zip(db.metas()).map(|(x, y)| (x.east - y.east).hypot(x.north - y.north)).fold(0.0, f64::max);
    assert!(worst < 1e-3, "positions differ by up to {worst} m");
}

#[test]
fn the_data_files_depend_on_the_inputs_not_on_the_command_line() {
    // the same database from a command line in another order, a relative path and an option at
    // its default: byte-identical tiles files (the command line is in the manifest alone)
    let dir = scratch("db-command-line");
    let (a, b) = (dir.join("a"), dir.join("b"));
    build_train(&a);
    let osm = sample("osm/ira_kitti_00.osm");
    let rel = std::path::PathBuf::from("..").join(osm.strip_prefix(crate::util::root().parent().unwrap()).unwrap());
    let ran = std::process::Command::new(env!("CARGO_BIN_EXE_opal-build"))
        .current_dir(crate::util::root())
        .args(["tiles", "--mode", "train", "--out", b.to_str().unwrap(), "--trajectory"])
        .arg(sample("kitti/kitti_00.csv"))
        .arg("--osm")
        .arg(&rel)
        .output()
        .unwrap();
    assert!(ran.status.success(), "{}", String::from_utf8_lossy(&ran.stderr));
    let (ma, mb) = (opal::tiledb::read_manifest(&a).unwrap(), opal::tiledb::read_manifest(&b).unwrap());
    assert_ne!(ma.provenance.command_line, mb.provenance.command_line);
    assert_eq!(ma.files, mb.files, "names, rows, sizes and sha256 of the data files");
    for f in &ma.files {
        assert_eq!(std::fs::read(a.join(&f.name)).unwrap(), std::fs::read(b.join(&f.name)).unwrap(), "{}", f.name);
    }
}
