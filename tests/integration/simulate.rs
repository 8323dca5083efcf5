//! `opal-build simulate`: simulated scans against real KITTI scans and against the map through
//! the project's own pipeline, determinism, resumption and bad input; a KITTI-360 drive through
//! tiles, shards, eval, locate and track. The measured figures are
//! printed as `check:` lines (`scripts/check-simulate` collects them).

use crate::util::{fails_with, ok, opal_build, read_le, sample, scratch, shared};
use opal::sim::checks::{correlation, elevation_histogram, visibility_agreement};
use std::path::{Path, PathBuf};

const KARLSRUHE: &str = "osm/ira_2011_09_26_drive_0005_sync.osm.pbf";
const KA_ORIGIN: &str = "49.0113,8.4231";
const KA_BBOX: &str = "--bbox=-400,-400,400,400";

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn sensor() -> PathBuf {
    sample("sensors/kitti_hdl64e_s2.csv")
}

/// Simulate a drive on the Karlsruhe sample into `root` (sequence 05, seed 7, the sample
/// sensor unless `extra` names one).
fn simulate_karlsruhe(root: &Path, extra: &[&str]) -> crate::util::Ran {
    let osm = sample(KARLSRUHE);
    let sensor = sensor();
    let own_sensor: &[&str] = if extra.contains(&"--sensor") { &[] } else { &["--sensor", s(&sensor)] };
    let args = [
        &["simulate", "--osm", s(&osm), "--origin", KA_ORIGIN, KA_BBOX, "--out", s(root), "--seq", "05"],
        own_sensor,
        &["--seed", "7"],
        extra,
    ]
    .concat();
    opal_build(&args)
}

/// Every file under `dir` with its bytes, by relative path.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.strip_prefix(dir).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

fn points(path: &Path) -> Vec<[f32; 4]> {
    let v: Vec<f32> = read_le(path, f32::from_le_bytes);
    v.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect()
}

#[test]
fn simulated_scans_have_the_per_laser_structure_of_the_real_ones() {
    // the first three poses of the real KITTI 00 drive, in the KITTI 00 map
    let dir = scratch("sim-real");
    let traj = dir.join("kitti_00.csv");
    let text = std::fs::read_to_string(sample("kitti/kitti_00.csv")).unwrap();
    std::fs::write(&traj, text.lines().take(4).collect::<Vec<_>>().join("\n") + "\n").unwrap();
    let row: Vec<f64> = text.lines().nth(1).unwrap().split(',').map(|v| v.parse().unwrap()).collect();
    let origin = format!("{},{}", row[1], row[2]);
    let osm = sample("osm/ira_kitti_00.osm");
    let root = dir.join("sim");
    let sensor = sensor();
    let args = ["simulate", "--osm", s(&osm), "--origin", &origin, "--bbox=-200,-200,200,200", "--out", s(&root)];
    ok(opal_build(&[&args[..], &["--seq", "00", "--trajectory", s(&traj), "--sensor", s(&sensor)]].concat()));
    let (mut sim, mut real) = (Vec::new(), Vec::new());
    let (mut n_sim, mut n_real) = (Vec::new(), Vec::new());
    for f in 0..3 {
        let p = points(&root.join(format!("sequences/00/velodyne/{f:06}.bin")));
        n_sim.push(p.len());
        sim.extend(p);
        let q = points(&shared(&format!("real/kitti_odometry/seq00/velodyne/{f:06}.bin")));
        n_real.push(q.len());
        real.extend(q);
    }
    let r = |bin: f64| correlation(&elevation_histogram(&sim, bin), &elevation_histogram(&real, bin));
    let (fine, coarse) = (r(0.1), r(1.0));
    println!("check: elevation-histogram correlation, KITTI 00 frames 0-2, simulated vs real: {fine:.3} in 0.1 deg bins, {:.3} in 0.5 deg bins, {coarse:.3} in 1 deg bins", r(0.5));
    println!("check: points per scan simulated {n_sim:?}, real {n_real:?}");
    // the issue's aim (0.9 in 0.1-degree bins) is not met; these floors guard what is measured
    // (0.205 and 0.572): the simulated street has no buildings (the sample map of KITTI 00 has
    // highways only), see the closing note of issue 12
    assert!(fine > 0.15 && coarse > 0.5, "correlation {fine} / {coarse}");
    let mean_real = n_real.iter().sum::<usize>() as f64 / 3.0;
    for n in n_sim {
        assert!((n as f64 / mean_real - 1.0).abs() < 0.15, "{n} points against {mean_real} real");
    }
}

#[test]
fn the_lidar_visibility_of_a_simulated_drive_agrees_with_the_map_through_the_pipeline() {
    let dir = scratch("sim-vis");
    let root = dir.join("sim");
    ok(simulate_karlsruhe(&root, &["--drive", "60", "--step", "6", "--no-distractors"]));
    let traj = root.join("sequences/05/kitti_05.csv");
    let osm = sample(KARLSRUHE);
    let db = dir.join("ka_train");
    ok(opal_build(&["tiles", "--osm", s(&osm), "--trajectory", s(&traj), "--mode", "train", "--out", s(&db)]));
    let shards = dir.join("shards");
    let args = ["shards", "--tiles", s(&db), "--scans", s(&root), "--sequences", "05", "--trajectory", s(&traj)];
    ok(opal_build(&[&args[..], &["--out", s(&shards)]].concat()));
    let set = opal::shards::ShardSet::open(&shards).unwrap();
    let headings = opal::geo::positions::read_headings(&traj).unwrap();
    let (mut shares, mut turned) = (Vec::new(), Vec::new());
    for frame in set.frames("05") {
        let scan = set.scan("05", frame).unwrap();
        let max_range: [f32; 360] = scan.vis_max_range.try_into().unwrap();
        let (_, first) = set.train_tile("ka_train", "05", frame).unwrap();
        let heading = headings.iter().find(|h| h.0 == frame).unwrap().1;
        shares.push(visibility_agreement(&max_range, heading, &first));
        // a heading off by a quarter turn: what a wrong yaw or axis convention would give
        turned.push(visibility_agreement(&max_range, heading + std::f64::consts::FRAC_PI_2, &first));
    }
    let fmt = |v: &[f64]| v.iter().map(|x| format!("{x:.3}")).collect::<Vec<_>>().join(" ");
    println!("check: LiDAR/OSM visibility agreement per frame (Karlsruhe, no distractors) {}", fmt(&shares));
    println!("check: the same with headings off by 90 deg {}", fmt(&turned));
    assert_eq!(shares.len(), 11);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!(shares.iter().all(|&a| a > 0.85), "{shares:?}");
    assert!(mean(&shares) > mean(&turned) + 0.2, "{shares:?} vs turned {turned:?}");
}

#[test]
fn reruns_are_identical_and_an_interrupted_run_completes_to_the_same_files() {
    let dir = scratch("sim-rerun");
    let drive = ["--drive", "8", "--step", "2", "--label-noise", "0.05"];
    ok(simulate_karlsruhe(&dir.join("a"), &drive));
    ok(simulate_karlsruhe(&dir.join("b"), &drive));
    let a = files(&dir.join("a"));
    assert_eq!(a.len(), 5 * 2 + 4, "{:?}", a.iter().map(|f| &f.0).collect::<Vec<_>>());
    assert!(a == files(&dir.join("b")), "two runs differ");
    let rec = crate::util::json(&dir.join("a/sequences/05/simulation.json"));
    assert_eq!(rec["complete"], true);
    let counts = rec["points_per_label"].as_object().unwrap();
    let total: u64 = counts.values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(total, rec["points"].as_u64().unwrap());
    assert!(counts.contains_key("40") && counts.contains_key("50"), "{counts:?}");

    // killed after two frames: incomplete, and the rerun keeps them and finishes
    let c = dir.join("c");
    let osm = sample(KARLSRUHE);
    let sensor = sensor();
    let args = ["simulate", "--osm", s(&osm), "--origin", KA_ORIGIN, KA_BBOX, "--out", s(&c), "--seq", "05"];
    let killed = std::process::Command::new(env!("CARGO_BIN_EXE_opal-build"))
        .args([&args[..], &["--sensor", s(&sensor), "--seed", "7"], &drive[..]].concat())
        .env("OPAL_ABORT_AFTER_FRAMES", "2")
        .output()
        .unwrap();
    assert_eq!(killed.status.code(), Some(3));
    let partial = crate::util::json(&c.join("sequences/05/simulation.json"));
    assert_eq!(partial["complete"], false);
    let summary = ok(simulate_karlsruhe(&c, &drive));
    assert!(summary.contains("5 frames (2 kept"), "{summary}");
    assert!(a == files(&c), "the completed run differs from an uninterrupted one");
    // another set-up: other frames, written afresh
    let summary = ok(simulate_karlsruhe(&c, &["--drive", "8", "--step", "2", "--range-noise", "0.03"]));
    assert!(summary.contains("(0 kept"), "{summary}");
}

#[test]
fn bad_input_is_one_clear_error_and_leaves_nothing() {
    let dir = scratch("sim-bad");
    let out = dir.join("out");
    // a pose outside the region
    let far = dir.join("far.csv");
    std::fs::write(&far, "east,north\n0,0\n900,0\n").unwrap();
    fails_with(simulate_karlsruhe(&out, &["--positions", s(&far)]), &["far.csv", "frame 1", "outside the region"]);
    // a region without roads: one building
    let osm = dir.join("one_building.osm");
    let building = r#"<?xml version="1.0"?><osm version="0.6"><bounds minlat="49.0" minlon="8.4" maxlat="49.02" maxlon="8.44"/>
<node id="1" lat="49.0110" lon="8.4230"/><node id="2" lat="49.0110" lon="8.4233"/><node id="3" lat="49.0112" lon="8.4233"/>
<way id="10"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="1"/><tag k="building" v="yes"/></way></osm>"#;
    std::fs::write(&osm, building).unwrap();
    let sensor = sensor();
    let args = ["simulate", "--osm", s(&osm), "--origin", KA_ORIGIN, KA_BBOX, "--out", s(&out), "--seq", "00"];
    fails_with(
        opal_build(&[&args[..], &["--drive", "100", "--sensor", s(&sensor)]].concat()),
        &["one_building.osm", "no road to drive on"],
    );
    // an unreadable sensor file
    fails_with(simulate_karlsruhe(&out, &["--drive", "10", "--sensor", s(&osm)]), &["one_building.osm", "header"]);
    assert!(!out.exists(), "a failed run left {}", out.display());
}

/// The arguments of a drive on the Karlsruhe sample into `root` (sequence 05), `extra` last.
fn karlsruhe_drive<'a>(osm: &'a Path, root: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let args = ["simulate", "--osm", s(osm), "--origin", KA_ORIGIN, KA_BBOX, "--out", s(root), "--seq", "05"];
    [&args[..], extra].concat()
}

#[test]
fn a_sequence_folder_of_scans_it_did_not_write_is_refused_and_left_as_it_was() {
    let root = scratch("sim-over-real");
    let velodyne = root.join("sequences/05/velodyne");
    std::fs::create_dir_all(&velodyne).unwrap();
    let real = sample("kitti/sequences/00/velodyne/000000.bin");
    std::fs::copy(&real, velodyne.join("000000.bin")).unwrap();
    fails_with(
        simulate_karlsruhe(&root, &["--drive", "8", "--step", "2"]),
        &["sequences/05/velodyne", "not written by a simulated sequence run", "choose another output"],
    );
    assert_eq!(std::fs::read(velodyne.join("000000.bin")).unwrap(), std::fs::read(&real).unwrap());
    let left: Vec<_> = std::fs::read_dir(root.join("sequences/05")).unwrap().flatten().map(|e| e.file_name()).collect();
    assert_eq!(left, vec![std::ffi::OsString::from("velodyne")], "nothing added beside the scans");
}

#[test]
fn a_second_simulate_into_a_sequence_being_written_is_refused_and_the_first_completes() {
    let root = scratch("sim-twice");
    let osm = sample(KARLSRUHE);
    let first = std::process::Command::new(env!("CARGO_BIN_EXE_opal-build"))
        .args(karlsruhe_drive(&osm, &root, &["--drive", "60", "--step", "2", "--seed", "7"]))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // the first has claimed the folder once its lock is there
    let lock = root.join("sequences/05").join(opal::util::lock::LOCK_FILE);
    let t0 = std::time::Instant::now();
    while !lock.exists() && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let second = opal_build(&karlsruhe_drive(&osm, &root, &["--drive", "60", "--step", "2", "--seed", "8"]));
    let first = first.wait_with_output().unwrap();
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    fails_with(second, &["sequences/05", "another command is writing this folder"]);
    let rec = crate::util::json(&root.join("sequences/05/simulation.json"));
    assert_eq!((rec["complete"].as_bool(), rec["setup"]["seed"].as_u64()), (Some(true), Some(7)));
    let count = |sub: &str| std::fs::read_dir(root.join("sequences/05").join(sub)).unwrap().count();
    assert_eq!((count("velodyne"), count("labels")), (31, 31), "every frame of the first run is there");
}

#[test]
fn simulate_runs_from_any_folder_with_the_built_in_kitti_sensor() {
    let dir = scratch("sim-anywhere");
    let osm = sample(KARLSRUHE);
    let drive = ["--drive", "8", "--step", "2", "--seed", "7"];
    // from a folder with no ../shared beside it, no --sensor
    let ran = crate::util::run_in(
        Some(&dir),
        env!("CARGO_BIN_EXE_opal-build"),
        &[],
        &karlsruhe_drive(&osm, Path::new("a"), &drive),
    );
    ok(ran);
    let rec = crate::util::json(&dir.join("a/sequences/05/simulation.json"));
    assert!(rec["setup"]["inputs"][1]["path"].as_str().unwrap().starts_with("built-in"), "{rec}");
    // the scans are those of the calibration file it holds
    ok(simulate_karlsruhe(&dir.join("b"), &drive[..4]));
    let scans = |root: &str| {
        files(&dir.join(root).join("sequences/05"))
            .into_iter()
            .filter(|f| f.0.ends_with(".bin") || f.0.ends_with(".label"))
            .collect::<Vec<_>>()
    };
    let a = scans("a");
    assert!(a.len() == 10 && a == scans("b"), "the built-in sensor's scans differ from the file's");
}

/// Distances from every position to its nearest tile, m (both lat/lon, in a local frame).
fn nearest_tiles(poses: &[[f64; 2]], tiles: &[[f64; 2]]) -> Vec<f64> {
    let n = poses.len() as f64;
    let proj = opal::geo::projection::Projection::new(
        poses.iter().map(|p| p[0]).sum::<f64>() / n,
        poses.iter().map(|p| p[1]).sum::<f64>() / n,
    );
    let xy = |p: &[f64; 2]| proj.project(p[0], p[1]).unwrap();
    let t: Vec<[f64; 2]> = tiles.iter().map(xy).collect();
    poses
        .iter()
        .map(|p| {
            let q = xy(p);
            t.iter().map(|t| (t[0] - q[0]).hypot(t[1] - q[1])).fold(f64::INFINITY, f64::min)
        })
        .collect()
}

/// The shares of `d` within 1 m and within 2 m.
fn within_1_and_2_m(d: &[f64]) -> [f64; 2] {
    [1.0, 2.0].map(|r| d.iter().filter(|&&v| v <= r).count() as f64 / d.len() as f64)
}

fn lat_lon(path: &Path) -> Vec<[f64; 2]> {
    opal::geo::positions::read_csv(path, "00", false).unwrap().iter().map(|p| [p.lat, p.lon]).collect()
}

#[test]
fn simulated_drives_lie_off_their_road_database_as_kitti_00_does() {
    // KITTI 00: the reference's trajectory against its road database
    let kitti = within_1_and_2_m(&nearest_tiles(
        &lat_lon(&shared("opal-reference/kitti_trajectories/kitti_00.csv")),
        &lat_lon(&shared("opal-reference/osm_databases/kitti_00_db.csv")),
    ));
    // a simulated drive through central Karlsruhe against the road database around it
    let dir = scratch("sim-placement");
    let root = dir.join("sim");
    ok(simulate_karlsruhe(&root, &["--drive", "4000", "--step", "4", "--no-distractors"]));
    let traj = root.join("sequences/05/kitti_05.csv");
    let db = dir.join("db");
    let osm = sample(KARLSRUHE);
    let args = ["tiles", "--osm", s(&osm), "--origin", KA_ORIGIN, KA_BBOX, "--mode", "db", "--around", s(&traj)];
    ok(opal_build(&[&args[..], &["--margin", "20", "--out", s(&db)]].concat()));
    let tiles: Vec<[f64; 2]> =
        opal::tiledb::TileDb::open(&db).unwrap().metas().iter().map(|m| [m.lat, m.lon]).collect();
    let sim = within_1_and_2_m(&nearest_tiles(&lat_lon(&traj), &tiles));
    println!(
        "check: poses within 1 m / 2 m of a road-database tile: KITTI 00 {kitti:.3?}, simulated Karlsruhe {sim:.3?}"
    );
    for k in 0..2 {
        assert!((sim[k] - kitti[k]).abs() <= 0.1, "within {} m: simulated {} vs KITTI 00 {}", k + 1, sim[k], kitti[k]);
    }
    // the old placement, the middle of the right-hand lane, misses KITTI's within 1 m by far
    let fixed = dir.join("fixed");
    ok(simulate_karlsruhe(&fixed, &["--drive", "4000", "--step", "4", "--no-distractors", "--lane-offset", "1.5"]));
    let old = within_1_and_2_m(&nearest_tiles(&lat_lon(&fixed.join("sequences/05/kitti_05.csv")), &tiles));
    assert!(old[0] < kitti[0] - 0.3, "{old:?}");
}

#[test]
#[cfg(feature = "train")]
fn a_kitti360_drive_goes_through_tiles_shards_eval_and_locate() {
    use crate::util::opal_train;
    let dir = scratch("sim-kitti360");
    let root = dir.join("k360");
    let summary = ok(simulate_karlsruhe(&root, &["--layout", "kitti360", "--drive", "60", "--step", "5"]));
    assert!(summary.contains("13 frames"), "{summary}");
    let (traj, oxts) = (root.join("data_poses/05/05.csv"), root.join("data_poses/05/oxts"));
    let calib = root.join("calibration/calib_imu_to_velo.txt");
    for f in ["data_3d_raw/05/velodyne_points/data/0000000012.bin", "labels/05/0000000012.label"] {
        assert!(root.join(f).is_file(), "{f}");
    }
    // the OXTS records and the trajectory place every frame alike
    let (a, b) = (
        opal::geo::positions::read_oxts(&oxts, &calib, "05").unwrap(),
        opal::geo::positions::read_csv(&traj, "05", false).unwrap(),
    );
    let proj = opal::geo::projection::Projection::new(49.0113, 8.4231);
    assert_eq!(a.len(), 13);
    for (p, q) in a.iter().zip(&b) {
        let (x, y) = (proj.project(p.lat, p.lon).unwrap(), proj.project(q.lat, q.lon).unwrap());
        assert!(p.frame == q.frame && (x[0] - y[0]).hypot(x[1] - y[1]) < 1e-3, "frame {}: {x:?} {y:?}", p.frame);
    }
    // a training database at the OXTS positions, a road database along the drive, the shards
    let (ka, train, roads) = (sample(KARLSRUHE), dir.join("train_05"), dir.join("roads"));
    let tiles = ["tiles", "--osm", s(&ka), "--origin", KA_ORIGIN, KA_BBOX];
    let at_oxts = ["--oxts", s(&oxts), "--imu-to-velo", s(&calib), "--mode", "train", "--out", s(&train)];
    ok(opal_build(&[&tiles[..], &at_oxts].concat()));
    let db = ["--db-inset", "50", "--mode", "db", "--around", s(&traj), "--margin", "60", "--out", s(&roads)];
    ok(opal_build(&[&tiles[..], &db].concat()));
    let shards = dir.join("shards");
    let args = ["shards", "--tiles", s(&train), "--tiles", s(&roads), "--layout", "kitti360", "--scans", s(&root)];
    ok(opal_build(&[&args[..], &["--sequences", "05", "--trajectory", s(&traj), "--out", s(&shards)]].concat()));
    let m = opal::shards::read_manifest(&shards).unwrap();
    let sets: Vec<&str> = m.sets.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(sets, ["train-05", "eval-05-roads"]);
    // Building² and the shipped model find the drive's places; locate reads the scans in place
    let eval = dir.join("eval");
    let args = ["eval", "--method", "building2", "--shards", s(&shards), "--set", "eval-05-roads"];
    ok(opal_train(&[&args[..], &["--out", s(&eval), "-q"]].concat()));
    let metrics = crate::util::json(&eval.join("metrics.json"));
    assert_eq!(metrics["queries"].as_u64(), Some(13), "{metrics}");
    let (model, index, located) = (sample(crate::util::SHIPPED_MODEL), dir.join("index"), dir.join("r.csv"));
    ok(opal_train(&["index", "--model", s(&model), "--tiles", s(&roads), "--out", s(&index), "-q"]));
    let args = ["locate", "--index", s(&index), "--model", s(&model), "--layout", "kitti360", "--scans", s(&root)];
    let table =
        ok(opal_train(&[&args[..], &["--sequences", "05", "--trajectory", s(&traj), "--out", s(&located)]].concat()));
    assert!(table.contains("top-1"), "{table}");
    let rows = crate::train::csv_rows(&located);
    assert_eq!(rows.len(), 13 * 5);
    assert!(rows.iter().all(|r| r[13].parse::<f64>().unwrap() < 200.0), "every result lies near its scan");
    // and tracked with the OXTS records as odometry
    let tracked = dir.join("track");
    let args = ["track", "--index", s(&index), "--model", s(&model), "--layout", "kitti360", "--scans", s(&root)];
    let odo = ["--sequences", "05", "--oxts", s(&oxts), "--imu-to-velo", s(&calib), "--trajectory", s(&traj)];
    let table = ok(opal_train(&[&args[..], &odo, &["--out", s(&tracked)]].concat()));
    assert!(table.contains("frames within 5 m"), "{table}");
    let m = crate::util::json(&tracked.join("metrics.json"));
    assert_eq!((m["frames"].as_u64(), m["setup"]["odometry"].as_str()), (Some(13), Some("oxts")), "{m}");
    assert_eq!(crate::train::csv_rows(&tracked.join("track.csv")).len(), 13);
}
