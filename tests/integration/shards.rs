//! `opal-build shards`: scan and tile shards read back equal to the library's pre-processing,
//! label handling, resumption and determinism.

use crate::util::{ok, opal_build, opal_build_shards, sample, scratch, shared, Ran};
use arrow_array::{
    Array, FixedSizeListArray, Float32Array, Int32Array, ListArray, UInt16Array, UInt32Array, UInt8Array,
};
use opal::shards::ShardKind;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::path::{Path, PathBuf};

/// A KITTI layout over the 7 real seq 00 scans of `../shared` (labels for frames 0-2 only).
fn kitti_root(dir: &Path, with_labels: bool) -> PathBuf {
    let root = dir.join("kitti");
    let seq = root.join("sequences/00");
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    for f in ["000000", "000001", "000002", "000003", "000004", "000005", "000015"] {
        let src = shared(&format!("real/kitti_odometry/seq00/velodyne/{f}.bin"));
        std::os::unix::fs::symlink(src, seq.join(format!("velodyne/{f}.bin"))).unwrap();
    }
    if with_labels {
        std::fs::create_dir_all(seq.join("labels")).unwrap();
        for f in ["000000", "000001", "000002"] {
            let src = shared(&format!("real/kitti_odometry/seq00/labels/{f}.label"));
            std::os::unix::fs::symlink(src, seq.join(format!("labels/{f}.label"))).unwrap();
        }
    }
    root
}

/// A small training database along KITTI 00 (the tile shards' input).
fn train_db(dir: &Path) -> PathBuf {
    let db = dir.join("kitti00_train");
    crate::database::build_train(&db);
    db
}

fn shards(db: &Path, root: &Path, labels: &str, out: &Path, extra: &[&str]) -> Ran {
    let traj = sample("kitti/kitti_00.csv");
    opal_build_shards(&[db], root, &traj, out, &[&["--labels", labels], extra].concat())
}

fn batches(path: &Path) -> Vec<arrow_array::RecordBatch> {
    let r = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(path).unwrap()).unwrap().build().unwrap();
    r.map(|b| b.unwrap()).collect()
}

#[test]
fn scans_without_labels_are_rejected_unless_labels_none() {
    let dir = scratch("shards-labels");
    let db = train_db(&dir);
    let root = kitti_root(&dir, true);
    let out = shards(&db, &root, "labels", &dir.join("s"), &[]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("000003.label") && e.contains("--labels none"), "{e}");
    let summary = ok(shards(&db, &root, "none", &dir.join("s"), &[]));
    assert!(summary.contains("7 frames"), "{summary}");
    let m = opal::shards::read_manifest(&dir.join("s")).unwrap();
    assert_eq!(m.config.labels, opal::shards::Labels::None);
    assert!(m.complete);
    assert!(m
        .sets
        .iter()
        .any(|s| s.kind == opal::shards::SetKind::Pairs && s.seq == "00" && s.tiles == "kitti00_train"));
}

#[test]
fn scan_and_tile_shards_read_back_equal_to_the_preprocessing() {
    let dir = scratch("shards-roundtrip");
    let db = train_db(&dir);
    let root = dir.join("kitti3");
    let seq = root.join("sequences/00");
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    std::fs::create_dir_all(seq.join("labels")).unwrap();
    for f in ["000000", "000001", "000002"] {
        std::os::unix::fs::symlink(
            sample(&format!("kitti/sequences/00/velodyne/{f}.bin")),
            seq.join(format!("velodyne/{f}.bin")),
        )
        .unwrap();
        std::os::unix::fs::symlink(
            sample(&format!("kitti/sequences/00/labels/{f}.label")),
            seq.join(format!("labels/{f}.label")),
        )
        .unwrap();
    }
    let out = dir.join("s");
    ok(shards(&db, &root, "labels", &out, &["--frames-per-shard", "2"]));
    let m = opal::shards::read_manifest(&out).unwrap();
    let scans: Vec<_> = m.shards.iter().filter(|s| s.kind == ShardKind::Scan).collect();
    assert_eq!(scans.iter().map(|s| s.rows).collect::<Vec<_>>(), vec![2, 1]);
    let b = &batches(&out.join(&scans[0].name))[0];
    let frames = b.column_by_name("frame").unwrap().as_any().downcast_ref::<Int32Array>().unwrap();
    assert_eq!(frames.values().to_vec(), vec![0, 1]);
    // frame 0: the cells, features, labels and mask of the library, sorted by cell
    let pts = opal::scan::lidar::read_bin(&sample("kitti/sequences/00/velodyne/000000.bin")).unwrap();
    let lab = sample("kitti/sequences/00/labels/000000.label");
    let raw = opal::scan::lidar::read_labels(&lab, pts.len()).unwrap();
    let p = opal::scan::lidar::process(&pts, Some((&raw, &lab)), Default::default()).unwrap();
    let mut order: Vec<usize> = (0..p.kept.len()).collect();
    order.sort_by_key(|&i| p.grid[i][0] * 360 + p.grid[i][1]);
    let list = |name: &str| b.column_by_name(name).unwrap().as_any().downcast_ref::<ListArray>().unwrap().value(0);
    let cell = list("cell");
    let cell = cell.as_any().downcast_ref::<UInt32Array>().unwrap();
    let want: Vec<u32> = order.iter().map(|&i| (p.grid[i][0] * 360 + p.grid[i][1]) as u32).collect();
    assert_eq!(cell.values().to_vec(), want);
    let feats = list("features");
    let values = feats.as_any().downcast_ref::<Float32Array>().unwrap();
    let want: Vec<f32> = order.iter().flat_map(|&i| p.features[i]).collect();
    assert_eq!(values.values().to_vec(), want);
    let labels = list("labels");
    let want: Vec<u8> = order.iter().map(|&i| p.labels[i]).collect();
    assert_eq!(labels.as_any().downcast_ref::<UInt8Array>().unwrap().values().to_vec(), want);
    let vis =
        b.column_by_name("vis_max_range").unwrap().as_any().downcast_ref::<FixedSizeListArray>().unwrap().value(0);
    assert_eq!(vis.as_any().downcast_ref::<Float32Array>().unwrap().values().to_vec(), p.vis_max_range.to_vec());
    let n = b.column_by_name("n_points").unwrap().as_any().downcast_ref::<UInt32Array>().unwrap().value(0);
    assert_eq!(n as usize, p.kept.len());
    // tile shards: the database rows with their first invisible ring
    let tiledb = opal::tiledb::TileDb::open(&db).unwrap();
    let tiles = m.shards.iter().find(|s| s.kind == ShardKind::Tile).unwrap();
    let tb = &batches(&out.join(&tiles.name))[0];
    let rings = tb.column_by_name("vis_first_ring").unwrap().as_any().downcast_ref::<FixedSizeListArray>().unwrap();
    for row in [0, 100, 255] {
        let want = opal::map::polar::first_invisible_ring(&tiledb.get(row).unwrap().raster);
        let got = rings.value(row);
        assert_eq!(got.as_any().downcast_ref::<UInt16Array>().unwrap().values().to_vec(), want.to_vec());
    }
    // the Rust reader gives the same scan and tile
    let set = opal::shards::ShardSet::open(&out).unwrap();
    assert_eq!(set.frames("00"), vec![0, 1, 2]);
    let rec = set.scan("00", 0).unwrap();
    assert_eq!(rec.cells.len(), p.kept.len());
    assert_eq!(rec.labels, order.iter().map(|&i| p.labels[i]).collect::<Vec<_>>());
    assert_eq!(rec.features[7], p.features[order[7]]);
    assert_eq!(rec.vis_max_range, p.vis_max_range.to_vec());
    let (raster, rings) = set.train_tile("kitti00_train", "00", 2).unwrap();
    let t2 = tiledb.get(2).unwrap();
    assert_eq!(raster, t2.raster);
    assert_eq!(rings, opal::map::polar::first_invisible_ring(&t2.raster));
    // the files follow the published schemas
    let root_dir = crate::util::root();
    crate::util::check_schema(&out.join(&scans[0].name), &root_dir.join("schemas/scan_shard.json"));
    crate::util::check_schema(&out.join(&tiles.name), &root_dir.join("schemas/tile_shard.json"));
    // the sampling table equals the library's, value for value
    let t = &batches(&out.join("polar_table.parquet"));
    assert_eq!(t.iter().map(|b| b.num_rows()).sum::<usize>(), 480 * 360);
    let lib = opal::map::polar::sample_table();
    let (mut taps, mut weights) = (Vec::new(), Vec::new());
    for b in t {
        let list = |name: &str| {
            b.column_by_name(name).unwrap().as_any().downcast_ref::<FixedSizeListArray>().unwrap().values().clone()
        };
        taps.extend_from_slice(list("taps").as_any().downcast_ref::<arrow_array::Int32Array>().unwrap().values());
        weights.extend_from_slice(list("weights").as_any().downcast_ref::<Float32Array>().unwrap().values());
    }
    assert_eq!(taps, lib.taps.concat());
    assert_eq!(
        weights.iter().map(|w| w.to_bits()).collect::<Vec<_>>(),
        lib.weights.concat().iter().map(|w| w.to_bits()).collect::<Vec<_>>()
    );
}

#[test]
fn rerun_keeps_valid_shards_rebuilds_damaged_ones_and_is_deterministic() {
    let dir = scratch("shards-resume");
    let db = train_db(&dir);
    let root = kitti_root(&dir, false);
    let out = dir.join("s");
    ok(shards(&db, &root, "none", &out, &["--frames-per-shard", "2"]));
    let first: Vec<(String, Vec<u8>)> = snapshot(&out);
    // untouched: everything is kept
    let s = ok(shards(&db, &root, "none", &out, &["--frames-per-shard", "2"]));
    assert!(s.contains("wrote 0 shards"), "{s}");
    // a damaged shard and a missing one are rebuilt, the rest kept
    let m = opal::shards::read_manifest(&out).unwrap();
    let scans: Vec<_> = m.shards.iter().filter(|s| s.kind == ShardKind::Scan).collect();
    std::fs::write(out.join(&scans[0].name), b"damaged").unwrap();
    std::fs::remove_file(out.join(&scans[1].name)).unwrap();
    let s = ok(shards(&db, &root, "none", &out, &["--frames-per-shard", "2"]));
    assert!(s.contains("wrote 2 shards"), "{s}");
    assert_eq!(snapshot(&out), first, "the rebuilt set equals the first build byte for byte");
}

fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()))
        .collect();
    v.sort();
    v
}

#[test]
fn python_rebuilds_the_reference_inputs_of_a_training_pair() {
    let dir = scratch("shards-python");
    let db = train_db(&dir);
    let out = dir.join("s");
    ok(opal_build_shards(&[&db], &sample("kitti"), &sample("kitti/kitti_00.csv"), &out, &[]));
    let o = std::process::Command::new(crate::util::python())
        .arg(crate::util::root().join("scripts/read_shards.py"))
        .arg(&out)
        .args(["--set", "train-00", "--frame", "1", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // the same frame through the library
    let pts = opal::scan::lidar::read_bin(&sample("kitti/sequences/00/velodyne/000001.bin")).unwrap();
    let lab = sample("kitti/sequences/00/labels/000001.label");
    let raw = opal::scan::lidar::read_labels(&lab, pts.len()).unwrap();
    let p = opal::scan::lidar::process(&pts, Some((&raw, &lab)), Default::default()).unwrap();
    assert_eq!(s["n_points"].as_u64().unwrap() as usize, p.kept.len());
    let gsum = [0, 1].map(|k| p.grid.iter().map(|g| g[k] as i64).sum::<i64>());
    assert_eq!(s["grid_ind_sum"], serde_json::json!(gsum));
    for k in 0..8 {
        let want: f64 = p.features.iter().map(|f| f[k] as f64).sum();
        let got = s["features_sum"][k].as_f64().unwrap();
        assert!((got - want).abs() <= 1e-6 * want.abs().max(1.0), "feature {k}: {got} vs {want}");
    }
    let mut hist = [0u64; 20];
    p.labels.iter().for_each(|&l| hist[l as usize] += 1);
    assert_eq!(s["labels_hist"], serde_json::json!(hist));
    let visible = opal::scan::lidar::vis_mask(&p.vis_max_range).iter().filter(|&&v| v).count();
    assert_eq!(s["pc_vis_visible"].as_u64().unwrap() as usize, visible);
    assert_eq!(s["pc_vis_values"], serde_json::json!([0.0, 0.019999999552965164]));
    let tile = opal::tiledb::TileDb::open(&db).unwrap().get(1).unwrap();
    assert_eq!(tile.meta.frame, 1);
    let first = opal::map::polar::first_invisible_ring(&tile.raster);
    let osm_visible: usize = first.iter().map(|&f| f as usize).sum();
    assert_eq!(s["osm_vis_visible"].as_u64().unwrap() as usize, osm_visible);
    assert_eq!(s["osm_map_sum"].as_u64().unwrap(), tile.raster.iter().map(|&v| v as u64).sum::<u64>());
}

#[test]
fn a_run_killed_in_the_middle_resumes_to_the_same_files() {
    let dir = scratch("shards-kill");
    let db = train_db(&dir);
    let root = kitti_root(&dir, false);
    let args = |out: &Path| -> Vec<String> {
        [
            "shards",
            "--tiles",
            db.to_str().unwrap(),
            "--scans",
            root.to_str().unwrap(),
            "--sequences",
            "00",
            "--labels",
            "none",
            "--frames-per-shard",
            "1",
            "--tiles-per-shard",
            "128",
            "--out",
            out.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    // a clean run for reference
    let clean = dir.join("clean");
    ok(opal_build(&args(&clean).iter().map(|s| s.as_str()).collect::<Vec<_>>()));
    // a run that dies (exits at once, as a kill would) right after its third shard: the library's
    // fault-injection point, so the interruption does not depend on timing
    let out = dir.join("s");
    let died = std::process::Command::new(env!("CARGO_BIN_EXE_opal-build"))
        .args(args(&out))
        .env("OPAL_ABORT_AFTER_SHARDS", "3")
        .output()
        .unwrap();
    assert!(!died.status.success(), "the run was interrupted");
    let done = opal::shards::read_manifest(&out).unwrap().shards.len();
    assert!(done >= 3, "{done} shards were recorded before the interruption");
    let m = opal::shards::read_manifest(&out).unwrap();
    assert!(!m.complete, "the killed run's manifest says incomplete");
    let s = ok(opal_build(&args(&out).iter().map(|s| s.as_str()).collect::<Vec<_>>()));
    let kept: usize = s.split(" kept").next().unwrap().rsplit('(').next().unwrap().trim().parse().unwrap();
    assert!(kept >= done, "kept {kept} of the {done} finished shards: {s}");
    assert_eq!(snapshot(&out), snapshot(&clean), "resumed set equals a clean run");
}

#[test]
fn a_database_alone_gives_tile_shards_only() {
    let dir = scratch("shards-tiles-only");
    let db = train_db(&dir);
    let out = dir.join("s");
    let s = ok(opal_build(&["shards", "--tiles", db.to_str().unwrap(), "--out", out.to_str().unwrap()]));
    assert!(s.contains("0 frames") && s.contains("4541 tiles"), "{s}");
    let m = opal::shards::read_manifest(&out).unwrap();
    assert!(m.shards.iter().all(|e| e.kind != ShardKind::Scan));
    assert_eq!(m.shards.iter().filter(|e| e.kind == ShardKind::Tile).map(|e| e.rows).sum::<usize>(), 4541);
    assert!(m.shards.iter().any(|e| e.kind == ShardKind::Table));
}

#[test]
fn a_database_given_twice_or_two_of_one_name_are_refused() {
    let dir = scratch("shards-duplicate-db");
    let db = train_db(&dir);
    let (db_s, out) = (db.to_str().unwrap(), dir.join("s"));
    // twice, once through another spelling of its path: its tiles would be counted twice
    let other_spelling = dir.join(".").join("kitti00_train");
    let ran = opal_build(&[
        "shards",
        "--tiles",
        db_s,
        "--tiles",
        other_spelling.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    crate::util::fails_with(ran, &["kitti00_train", "is given twice"]);
    // another folder of the same name: shard and set names would collide
    let copy = dir.join("elsewhere/kitti00_train");
    std::fs::create_dir_all(copy.parent().unwrap()).unwrap();
    assert!(std::process::Command::new("cp").arg("-r").arg(&db).arg(&copy).status().unwrap().success());
    let ran =
        opal_build(&["shards", "--tiles", db_s, "--tiles", copy.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    crate::util::fails_with(ran, &["two tile databases are named \"kitti00_train\"", "elsewhere", "rename one"]);
    assert!(!out.exists(), "nothing written");
}

#[test]
fn a_trajectory_of_no_sequence_is_refused_and_a_set_less_build_warned() {
    let dir = scratch("shards-no-sets");
    let root = kitti_root(&dir, true);
    // KITTI 00's first frames under the name of sequence 05
    let csv = std::fs::read_to_string(sample("kitti/kitti_00.csv")).unwrap();
    let five = dir.join("kitti_05.csv");
    std::fs::write(&five, csv.lines().take(4).collect::<Vec<_>>().join("\n") + "\n").unwrap();
    let db = dir.join("train05");
    let osm = sample("osm/ira_kitti_00.osm");
    ok(opal_build(&[
        "tiles",
        "--osm",
        osm.to_str().unwrap(),
        "--trajectory",
        five.to_str().unwrap(),
        "--mode",
        "train",
        "--out",
        db.to_str().unwrap(),
    ]));
    let out = dir.join("s");
    let ran = opal_build_shards(&[&db], &root, &five, &out, &[]);
    crate::util::fails_with(ran, &["kitti_05.csv", "sequence \"05\"", "[\"00\"]"]);
    // with the right trajectory the scans have positions, but the database is of another sequence
    let ran = opal_build_shards(&[&db], &root, &sample("kitti/kitti_00.csv"), &out, &["--labels", "none"]);
    assert!(ran.status.success(), "{}", ran.context());
    assert!(ran.stderr_text().contains("warning: no training pairs and no evaluation sets"), "{}", ran.context());
}
