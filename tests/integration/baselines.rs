//! The baselines (Building¹, Building², building-rms, Scan Context published and binary) through
//! `opal-train eval` and `embed`: end to end on the real KITTI frames beside OPAL, on a simulated
//! drive where the LiDAR and the map share one world, and on bad input. Measured figures are
//! printed as `check:` lines.

use crate::evaluate::read_with_pyarrow;
use crate::train::{csv_rows, fixture, tiny_run};
use crate::util::{fails_with, json, ok, opal_build, opal_train, sample, scratch};
use std::path::Path;

const BASELINES: [&str; 5] = ["building1", "building2", "building-rms", "scan-context", "scan-context-binary"];

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn every_method_runs_on_the_real_frames_with_the_counts_of_opal() {
    let f = fixture();
    let out = scratch("baselines-real");
    let methods = "opal,building1,building2,building-rms,scan-context,scan-context-binary";
    let args = ["eval", "--methods", methods, "--model", s(tiny_run()), "--shards", s(&f.shards)];
    let ran =
        opal_train(&[&args[..], &["--set", "eval-00-roads00", "--map", s(&f.road_db), "--out", s(&out)]].concat());
    let err = ran.stderr_text();
    let stdout = ok(ran);
    let table = csv_rows(&out.join("comparison.csv"));
    assert_eq!(table.iter().map(|r| r[0].as_str()).collect::<Vec<_>>(), methods.split(',').collect::<Vec<_>>());
    let opal = json(&out.join("opal/metrics.json"));
    assert_eq!(opal["method"], "opal");
    for m in BASELINES {
        let metrics = json(&out.join(m).join("metrics.json"));
        assert_eq!(metrics["method"], m);
        assert_eq!(metrics["model"], serde_json::Value::Null);
        assert!(metrics["parameters"].is_object(), "{m}: {}", metrics["parameters"]);
        assert_eq!((&metrics["queries"], &metrics["database"]), (&opal["queries"], &opal["database"]), "{m}");
        for row in ["top1", "top5", "top1pct"] {
            for t in ["1m", "5m", "10m"] {
                let v = metrics["recall"][row][t].as_f64().unwrap();
                // the sample map of KITTI 00 has no buildings: no tile can match, every query misses
                assert_eq!(v, 0.0, "{m} {row} {t}");
            }
        }
        assert_eq!(metrics["unmatched_queries"], 3, "{m}");
        assert!(stdout.contains(m), "{stdout}");
        assert!(err.contains(&format!("warning: {m}: 3 of 3 queries ranked no tile")), "{err}");
        let rows = csv_rows(&out.join(m).join("queries.csv"));
        assert!(rows.iter().all(|r| r[3].is_empty() && r[7] == "0"), "{m}: {rows:?}");
        for file in ["recall_curve.csv", "recall_curve.png", "trajectory.png"] {
            assert!(out.join(m).join(file).is_file(), "{m}/{file}");
        }
    }
    let (w, h, _) = opal::util::output::read_rgb_png(&out.join("comparison.png")).unwrap();
    assert!(w > 1000 && h > 300, "{w} x {h}");
}

#[test]
fn embed_writes_each_baselines_descriptors() {
    let f = fixture();
    let dir = scratch("baselines-embed");
    for (m, dim) in [("building2", 360), ("scan-context", 1200)] {
        let file = dir.join(format!("{m}.parquet"));
        let args = ["embed", "--method", m, "--shards", s(&f.shards), "--set", "eval-00-roads00", "--out", s(&file)];
        ok(opal_train(&args));
        let t = read_with_pyarrow(&file);
        assert_eq!(t["dim"], dim, "{m}");
        let kinds = t["kinds"].as_array().unwrap();
        assert_eq!(kinds.iter().filter(|k| *k == "scan").count(), 3);
        // the labelled frames see buildings, the roads-only sample map none
        let norms: Vec<f64> = t["norms"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let first: Vec<f64> = t["first"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert!(first.iter().filter(|&&v| v != 0.0).count() > 20, "{m}: frame 0 sees few buildings");
        let range = if m == "scan-context" { -1.0..=5.0 } else { 0.0..=50.0 };
        assert!(first.iter().all(|v| range.contains(v)), "{m}");
        // no tile sees a building: every value is 0 (empty)
        assert!(norms[3..].iter().all(|&n| n == 0.0), "{m}: a tile with buildings");
    }
}

/// Simulate a drive through central Karlsruhe without distractors, build the road database
/// and the shards, and evaluate `methods` into `out`; the comparison table's rows.
fn simulated_drive(dir: &Path, lane_offset: Option<&str>, extra: &[&str]) -> Vec<Vec<String>> {
    let osm = sample("osm/ira_2011_09_26_drive_0005_sync.osm.pbf");
    let (origin, bbox) = ("49.0113,8.4231", "--bbox=-400,-400,400,400");
    let sim = dir.join("sim");
    let sensor = sample("sensors/kitti_hdl64e_s2.csv");
    let args = ["simulate", "--osm", s(&osm), "--origin", origin, bbox, "--out", s(&sim), "--seq", "05"];
    let drive = ["--drive", "300", "--step", "5", "--no-distractors", "--seed", "7", "--sensor", s(&sensor)];
    let offset = lane_offset.map(|o| vec!["--lane-offset", o]).unwrap_or_default();
    ok(opal_build(&[&args[..], &drive, &offset].concat()));
    let db = dir.join("ka_roads");
    if !db.exists() {
        let args = ["tiles", "--osm", s(&osm), "--origin", origin, bbox, "--db-inset", "50", "--mode", "db"];
        ok(opal_build(&[&args[..], &["--out", s(&db)]].concat()));
    }
    let shards = dir.join("shards");
    let traj = sim.join("sequences/05/kitti_05.csv");
    let args = ["shards", "--tiles", s(&db), "--scans", s(&sim), "--sequences", "05", "--trajectory", s(&traj)];
    ok(opal_build(&[&args[..], &["--out", s(&shards)]].concat()));
    let out = dir.join("eval");
    let methods = "building1,building2,building-rms,scan-context,scan-context-binary";
    let args = ["eval", "--methods", methods, "--shards", s(&shards)];
    ok(opal_train(&[&args[..], &["--set", "eval-05-ka_roads", "--out", s(&out), "-q"], extra].concat()));
    std::fs::remove_dir_all(&shards).unwrap();
    std::fs::remove_dir_all(&sim).unwrap();
    csv_rows(&out.join("comparison.csv"))
}

#[test]
fn on_a_simulated_drive_the_building_descriptors_find_the_place() {
    let dir = scratch("baselines-sim");
    // top-1 recall at 1, 5 and 10 m per method: columns 5-7 of comparison.csv
    let top1 =
        |rows: &[Vec<String>], m: usize| -> Vec<f64> { rows[m][5..8].iter().map(|v| v.parse().unwrap()).collect() };
    let fmt = |rows: &[Vec<String>]| {
        let each = (0..rows.len()).map(|m| format!("{} {:?}", rows[m][0], top1(rows, m)));
        format!("{} ({} queries, {} tiles)", each.collect::<Vec<_>>().join(", "), rows[0][1], rows[0][2])
    };
    // on the road centre line, where the database's tiles are
    let centre = simulated_drive(&dir, Some("0"), &[]);
    println!(
        "check: simulated Karlsruhe drive on the centre line, no distractors, top-1 recall @1/5/10 m: {}",
        fmt(&centre)
    );
    // the shift search finds the place; the key alone (Building¹) is far weaker
    for m in 1..3 {
        assert!(top1(&centre, m)[1] >= 0.8, "{}: {:?}", centre[m][0], top1(&centre, m));
    }
    assert!(top1(&centre, 0)[1] < top1(&centre, 1)[1], "building1 {:?}", top1(&centre, 0));
    // the same queries turned by random whole sectors of OPAL's grid (2π/359, not whole bins):
    // the key and the shift absorb the yaw, up to the points that change bins
    let turned = simulated_drive(&dir, Some("0"), &["--rotate-queries", "5"]);
    let queries: f64 = centre[0][1].parse().unwrap();
    for m in 0..3 {
        let (a, b) = (top1(&centre, m)[1], top1(&turned, m)[1]);
        assert!(((a - b).abs() * queries).round() <= 2.0, "{}: {a} unturned, {b} turned", centre[m][0]);
    }
    // in the right-hand lane (the simulator's default), beside the tiles' centre line
    let lane = simulated_drive(&dir, None, &[]);
    println!("check: the same drive in the right-hand lane, top-1 recall @1/5/10 m: {}", fmt(&lane));
}

#[test]
fn bad_method_arguments_are_clear_errors() {
    let f = fixture();
    let out = scratch("baselines-bad");
    let base = ["eval", "--shards", s(&f.shards), "--set", "eval-00-roads00", "--out", s(&out)];
    let with = |extra: &[&str]| opal_train(&[&base[..], extra].concat());
    fails_with(with(&[]), &["the opal method needs --model"]);
    fails_with(
        with(&["--method", "building1", "--model", s(tiny_run())]),
        &["--model and --reference-weights are for the opal method only"],
    );
    fails_with(with(&["--methods", "building1,building1"]), &["building1 is listed twice"]);
    fails_with(with(&["--method", "building2", "--key-slices", "0"]), &["--key-slices must be at least 1"]);
    fails_with(with(&["--method", "scan-context", "--sc-range=-5"]), &["--sc-range must be a positive distance"]);
    let unknown = with(&["--method", "sift"]);
    assert!(
        !unknown.status.success() && unknown.stderr_text().contains("invalid value 'sift'"),
        "{}",
        unknown.context()
    );
    assert!(!out.join("metrics.json").exists());
}
