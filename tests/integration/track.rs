//! `opal-train track`: scan-to-scan odometry on real KITTI frames against their poses, and a
//! simulated Karlsruhe drive tracked end to end (Building², poses, a kidnap, an empty scan, the
//! temperature fitted), with its four files and bad input.

use crate::positions::CALIB_00;
use crate::train::csv_rows;
use crate::util::{fails_with, json, ok, opal_build, opal_train, sample, scratch, shared};
use opal::geo::positions::read_kitti_velo_poses;
use opal::track::icp::{Odometer, Prepared};
use opal::track::motion::Motion;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn scan_odometry_follows_the_real_kitti_00_frames_as_their_poses_do() {
    let dir = scratch("track-icp");
    std::fs::write(dir.join("calib.txt"), CALIB_00).unwrap();
    let poses = read_kitti_velo_poses(&shared("real/kitti_odometry/poses/00.txt"), &dir.join("calib.txt")).unwrap();
    let scan = |f: usize| {
        let path = shared(&format!("real/kitti_odometry/seq00/velodyne/{f:06}.bin"));
        Prepared::new(&opal::scan::lidar::read_bin(&path).unwrap())
    };
    let mut odometer = Odometer::default();
    for f in 0..5 {
        let truth = poses[f].inverse().then(&poses[f + 1]);
        let found = odometer.next(&scan(f + 1), &scan(f)).expect("registered");
        let (m, t) = (Motion::of_transform(&found.pose), Motion::of_transform(&truth));
        eprintln!(
            "check: KITTI 00 frame {f}->{}: {:.3} m, {:.3}° (poses {:.3} m, {:.3}°), horizontal constraint {:.3}",
            f + 1,
            m.metres,
            m.turn.to_degrees(),
            t.metres,
            t.turn.to_degrees(),
            found.horizontal
        );
        // a street with buildings, cars and poles: the scans tell the horizontal motion
        assert!(!found.blind(), "frame {f}: {found:?}");
        // the car moves about 0.86 m a frame here by the poses; the sweeps themselves (not
        // corrected for the motion during a sweep) fit best about 0.15 m shorter
        assert!((m.metres - t.metres).abs() < 0.2, "frame {f}: {m:?} against {t:?}");
        assert!((m.turn - t.turn).abs().to_degrees() < 0.2, "frame {f}: {m:?} against {t:?}");
    }
}

const KARLSRUHE: &str = "osm/ira_2011_09_26_drive_0005_sync.osm.pbf";
const KA_ORIGIN: &str = "49.0113,8.4231";
const KA_BBOX: &str = "--bbox=-400,-400,400,400";

/// A simulated Karlsruhe drive (31 frames, 4 m apart), its road database and an index of it.
struct Drive {
    root: PathBuf,
    index: PathBuf,
}

impl Drive {
    fn seq(&self) -> PathBuf {
        self.root.join("sequences/05")
    }
}

fn drive() -> &'static Drive {
    static D: OnceLock<Drive> = OnceLock::new();
    D.get_or_init(|| {
        let dir = scratch("track-drive");
        let (osm, root) = (sample(KARLSRUHE), dir.join("sim"));
        let args = ["simulate", "--osm", s(&osm), "--origin", KA_ORIGIN, KA_BBOX, "--out", s(&root), "--seq", "05"];
        ok(opal_build(&[&args[..], &["--seed", "7", "--drive", "120", "--step", "4"]].concat()));
        let (traj, roads) = (root.join("sequences/05/kitti_05.csv"), dir.join("roads"));
        let tiles = ["tiles", "--osm", s(&osm), "--origin", KA_ORIGIN, KA_BBOX, "--db-inset", "50", "--mode", "db"];
        ok(opal_build(&[&tiles[..], &["--around", s(&traj), "--margin", "40", "--out", s(&roads)]].concat()));
        let (model, index) = (sample(crate::util::SHIPPED_MODEL), dir.join("index"));
        ok(opal_train(&["index", "--model", s(&model), "--tiles", s(&roads), "--out", s(&index), "-q"]));
        Drive { root, index }
    })
}

/// `track` of the drive by Building² with the poses, plus `extra`.
fn track(d: &Drive, out: &Path, extra: &[&str]) -> crate::util::Ran {
    let seq = d.seq();
    let (poses, calib, traj) = (seq.join("poses.txt"), seq.join("calib.txt"), seq.join("kitti_05.csv"));
    let args = ["track", "--index", s(&d.index), "--method", "building2", "--scans", s(&d.root), "--sequences", "05"];
    let odo = ["--poses", s(&poses), "--calib", s(&calib), "--trajectory", s(&traj), "--out", s(out)];
    opal_train(&[&args[..], &odo, extra].concat())
}

#[test]
fn a_drive_is_tracked_through_a_kidnap_into_its_four_files() {
    let d = drive();
    let out = scratch("track-kidnap").join("t");
    let table = ok(track(d, &out, &["--kidnap", "15:5", "--fit-temperature"]));
    assert!(table.contains("recovered after kidnap @15"), "{table}");
    for f in ["track.csv", "track.geojson", "metrics.json", "track.png"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    // frames 0-14 from their own scans, then 15-25 from those of 20-30
    let rows = csv_rows(&out.join("track.csv"));
    assert_eq!(rows.len(), 26);
    assert_eq!((rows[14][0].as_str(), rows[14][1].as_str()), ("14", "14"));
    assert_eq!((rows[15][0].as_str(), rows[15][1].as_str()), ("15", "20"));
    let m = json(&out.join("metrics.json"));
    assert_eq!(m["frames"].as_u64(), Some(26));
    assert_eq!(m["metrics"]["kidnap"]["offset"].as_u64(), Some(5), "{m}");
    let fit = &m["temperature"]["fit"];
    assert_eq!(fit["tried"].as_array().unwrap().len(), 25);
    assert_eq!(m["temperature"]["value"], fit["temperature"]);
    // the errors are the distances from each row's estimate to the true position of its scan
    let traj = opal::geo::positions::read_csv(&d.seq().join("kitti_05.csv"), "05", false).unwrap();
    let proj = opal::geo::projection::Projection::new(49.0113, 8.4231);
    let header = std::fs::read_to_string(out.join("track.csv")).unwrap();
    let error_m = header.lines().next().unwrap().split(',').position(|h| h == "error_m").expect("error_m");
    for r in rows.iter().filter(|r| !r[2].is_empty()) {
        let truth = traj.iter().find(|p| p.frame.to_string() == r[1]).unwrap();
        let est = proj.project(r[2].parse().unwrap(), r[3].parse().unwrap()).unwrap();
        let at = proj.project(truth.lat, truth.lon).unwrap();
        let e: f64 = r[error_m].parse().unwrap();
        assert!(((est[0] - at[0]).hypot(est[1] - at[1]) - e).abs() < 0.05, "{r:?}");
    }
    let geo = json(&out.join("track.geojson"));
    assert_eq!(geo["features"].as_array().unwrap().len(), 1 + rows.iter().filter(|r| !r[2].is_empty()).count());
}

#[test]
fn an_empty_scan_only_moves_the_belief_and_bad_input_is_refused() {
    let d = drive();
    // the drive with frame 20's scan emptied
    let dir = scratch("track-empty");
    let root = dir.join("sim");
    let seq = root.join("sequences/05");
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    for sub in ["velodyne", "labels"] {
        std::fs::create_dir_all(seq.join(sub)).unwrap();
        for e in std::fs::read_dir(d.seq().join(sub)).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), seq.join(sub).join(e.file_name())).unwrap();
        }
    }
    std::fs::write(seq.join("velodyne/000020.bin"), b"").unwrap();
    std::fs::write(seq.join("labels/000020.label"), b"").unwrap();
    let emptied = Drive { root, index: d.index.clone() };
    let out = dir.join("t");
    let seq_src = d.seq();
    let (poses, calib, traj) = (seq_src.join("poses.txt"), seq_src.join("calib.txt"), seq_src.join("kitti_05.csv"));
    let args = ["track", "--index", s(&emptied.index), "--method", "building2", "--scans", s(&emptied.root)];
    let odo = ["--sequences", "05", "--poses", s(&poses), "--calib", s(&calib), "--trajectory", s(&traj)];
    ok(opal_train(&[&args[..], &odo, &["--temperature", "2", "--out", s(&out), "-q"]].concat()));
    let rows = csv_rows(&out.join("track.csv"));
    let (before, empty) = (&rows[19], &rows[20]);
    assert_eq!(empty[8], "0");
    // an estimate all the same, moved on by the odometry from the frame before
    let xy = |r: &Vec<String>| [r[4].parse::<f64>().unwrap(), r[5].parse::<f64>().unwrap()];
    let moved = (xy(empty)[0] - xy(before)[0]).hypot(xy(empty)[1] - xy(before)[1]);
    assert!((1.0..8.0).contains(&moved), "{moved} m: {before:?} {empty:?}");
    // bad input: a kidnap past the drive's end, an output holding an evaluation
    let bad = scratch("track-bad").join("t");
    fails_with(track(d, &bad, &["--kidnap", "28:10"]), &["kidnap at frame 28 by 10 frames"]);
    assert!(!bad.exists(), "a refused run leaves no folder");
    let eval = scratch("track-bad").join("eval");
    std::fs::create_dir_all(&eval).unwrap();
    std::fs::write(eval.join("metrics.json"), "{}").unwrap();
    fails_with(track(d, &eval, &[]), &["holds a evaluation, not a track"]);
}

#[test]
fn scan_odometry_on_the_simulated_drive_drifts_little_against_its_poses() {
    let d = drive();
    let out = scratch("track-scan-odometry").join("t");
    ok(track(d, &out, &["--scan-odometry", "--temperature", "2", "-q"]));
    let m = json(&out.join("metrics.json"));
    let drift = &m["odometry"]["drift"];
    eprintln!("check: scan odometry on the simulated Karlsruhe drive: {drift}");
    assert_eq!(m["setup"]["odometry"], "scans");
    assert!(drift["metres_per_100m"].as_f64().unwrap() < 3.0, "{drift}");
    assert!(drift["degrees_per_100m"].as_f64().unwrap() < 1.0, "{drift}");
}
