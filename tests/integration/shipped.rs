//! The model shipped in `samples/models/` (its record, and localisation in a town it never saw)
//! and `opal-train plot` over finished runs and evaluations.

use crate::train::{csv_rows, fixture, tiny_run};
use crate::util::{fails_with, json, ok, opal_build, opal_train, sample, scratch, SHIPPED_MODEL as MODEL};
use burn::prelude::Device;
use opal::eval::{evaluate, EvalJob};
use opal::ranking::Method;
use std::path::Path;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn the_shipped_model_loads_and_its_record_agrees_with_its_checkpoint() {
    let dir = sample(MODEL);
    let bytes: u64 = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().metadata().unwrap().len()).sum();
    assert!(bytes <= 10 << 20, "{bytes} bytes, more than 10 MB");
    let (cfg, _) = opal::train::load_model(&dir, &Device::flex()).unwrap();
    assert_eq!(cfg.model, opal::net::model::OpalConfig::small().with_points_per_scan(Some(16384)));
    let stats = &json(&dir.join("state.json"))["stats"];
    let epochs = csv_rows(&dir.join("epochs.csv"));
    let best = &epochs[stats["epoch"].as_u64().unwrap() as usize - 1];
    assert_eq!(best[1], stats["step"].to_string(), "the checkpoint's step");
    // the checkpoint kept is the epoch of the best validation figure its configuration names
    let cfg: serde_json::Value = json(&dir.join("config.json"));
    let stat = match cfg["select_best_by"].as_str() {
        Some("Top1") => "val_top1",
        Some("Recall") => "val_recall",
        other => panic!("select_best_by {other:?}: a model is shipped by a validation recall"),
    };
    let header = std::fs::read_to_string(dir.join("epochs.csv")).unwrap();
    let column = header.lines().next().unwrap().split(',').position(|h| h == stat).expect(stat);
    let val: Vec<f64> = epochs.iter().map(|r| r[column].parse().unwrap()).collect();
    let kept = stats[stat].as_f64().unwrap();
    assert!((val[stats["epoch"].as_u64().unwrap() as usize - 1] - kept).abs() < 1e-6);
    assert!(val.iter().all(|&v| v <= kept + 1e-9), "the best validation top-1");
    let steps = csv_rows(&dir.join("metrics.csv"));
    assert_eq!(steps.len().to_string(), epochs.last().unwrap()[1], "a metrics.csv row per step");
}

/// The share of queries whose top-1 is within 10 m, and the share a random ranking would reach
/// (for each query, the database tiles within 10 m over all tiles).
fn top1_and_chance(report: &opal::eval::EvalReport, db: &Path) -> (f64, f64) {
    let tiles = opal::tiledb::TileDb::open(db).unwrap();
    let o = tiles.manifest.provenance.projection_origin;
    let proj = opal::geo::projection::Projection::new(o[0], o[1]);
    let xy: Vec<[f64; 2]> = tiles.metas().iter().map(|t| proj.project_unchecked(t.lat, t.lon)).collect();
    let near = |q: [f64; 2]| xy.iter().filter(|t| (t[0] - q[0]).hypot(t[1] - q[1]) <= 10.0).count();
    let n = report.queries.len() as f64;
    let chance = report.queries.iter().map(|q| near(q.xy) as f64 / xy.len() as f64).sum::<f64>() / n;
    (report.recalls.recall[0][2], chance)
}

#[test]
fn the_shipped_model_localises_a_town_it_never_saw_far_better_than_chance_and_untrained_weights() {
    let dir = scratch("shipped-karlsruhe");
    let osm = sample("osm/ira_2011_09_26_drive_0005_sync.osm.pbf");
    let (origin, bbox) = ("49.0113,8.4231", "--bbox=-400,-400,400,400");
    let sim = dir.join("sim");
    let sensor = sample("sensors/kitti_hdl64e_s2.csv");
    // the simulator's defaults (distractors on, the right-hand lane), as the model was trained
    let args = ["simulate", "--osm", s(&osm), "--origin", origin, bbox, "--out", s(&sim), "--seq", "07"];
    ok(opal_build(&[&args[..], &["--drive", "60", "--step", "2", "--seed", "11", "--sensor", s(&sensor)]].concat()));
    let traj = sim.join("sequences/07/kitti_07.csv");
    let db = dir.join("drive_db");
    let args = ["tiles", "--osm", s(&osm), "--origin", origin, bbox, "--db-inset", "50", "--mode", "db"];
    ok(opal_build(&[&args[..], &["--around", s(&traj), "--margin", "60", "--out", s(&db)]].concat()));
    let shards = dir.join("shards");
    let args = ["shards", "--tiles", s(&db), "--scans", s(&sim), "--sequences", "07", "--trajectory", s(&traj)];
    ok(opal_build(&[&args[..], &["--out", s(&shards)]].concat()));

    let device = Device::flex();
    let source = sample(MODEL);
    let (cfg, shipped) = opal::train::load_model(&source, &device).unwrap();
    let untrained = cfg.model.init(&device).unwrap();
    let mut top1 = Vec::new();
    for (name, model) in [("shipped", &shipped), ("untrained", &untrained)] {
        // with the database as the map, the queries' positions are in its projection
        let (set, out) = ("eval-07-drive_db".to_string(), dir.join(name));
        let job = EvalJob {
            shards: shards.clone(),
            set,
            out,
            rotate_queries: None,
            map: Some(db.clone()),
            rerank: None,
            cache: None,
        };
        let report = evaluate(&job, &Method::Opal { model, source: &source, device: &device }, false).unwrap();
        let (hit, chance) = top1_and_chance(&report, &db);
        println!(
            "check: {name} model, simulated Karlsruhe drive, {} queries against {} tiles: top-1 @10 m {hit:.3} \
             (a random ranking: {chance:.3})",
            report.recalls.queries, report.recalls.database
        );
        top1.push((hit, chance));
    }
    let ((hit, chance), (untrained_hit, _)) = (top1[0], top1[1]);
    assert!(hit >= 10.0 * chance, "top-1 @10 m {hit} against chance {chance}");
    assert!(hit >= untrained_hit + 0.3, "trained {hit}, untrained {untrained_hit}");
}

#[test]
fn plot_draws_runs_or_evaluations_and_refuses_a_mix() {
    let f = fixture();
    let dir = scratch("plot");
    // a run's own picture, written after every epoch
    let size = opal::train::curves::PICTURE_SIZE;
    let (w, h, _) = opal::util::output::read_rgb_png(&tiny_run().join("training.png")).unwrap();
    assert_eq!((w as u32, h as u32), size);
    let png = dir.join("runs.png");
    ok(opal_train(&["plot", &format!("tiny={}", s(tiny_run())), s(tiny_run()), "--out", s(&png)]));
    let (w, _, rgb) = opal::util::output::read_rgb_png(&png).unwrap();
    assert_eq!(w as u32, size.0);
    // two runs, two curves: the first two colours of the palette are drawn
    for c in &opal::util::chart::PALETTE[..2] {
        assert!(rgb.chunks(3).any(|p| p == [c.0, c.1, c.2]), "{c:?}");
    }
    // two evaluations of one set, one curve each
    for m in ["building2", "scan-context"] {
        let args = ["eval", "--method", m, "--shards", s(&f.shards), "--set", "eval-00-roads00", "-q"];
        ok(opal_train(&[&args[..], &["--out", s(&dir.join(m))]].concat()));
    }
    let png = dir.join("recall.png");
    let stderr = opal_train(&["plot", s(&dir.join("building2")), s(&dir.join("scan-context")), "--out", s(&png)]);
    assert!(stderr.stderr_text().contains("2 evaluations"), "{}", stderr.context());
    assert!(opal::util::output::read_rgb_png(&png).unwrap().0 > 1000);
    // evaluations of different sets, a run beside an evaluation, or a folder with neither, are
    // refused and write nothing
    let other = dir.join("pairs");
    let args = ["eval", "--method", "building2", "--shards", s(&f.shards), "--set", "train-00", "-q", "--out"];
    ok(opal_train(&[&args[..], &[s(&other)]].concat()));
    let mixed = dir.join("mixed.png");
    let sets = opal_train(&["plot", s(&dir.join("building2")), s(&other), "--out", s(&mixed)]);
    fails_with(sets, &["pairs/metrics.json", "unlike the first evaluation's 3 and"]);
    fails_with(opal_train(&["plot", s(tiny_run()), s(&dir.join("building2")), "--out", s(&mixed)]), &["not both"]);
    fails_with(opal_train(&["plot", s(&dir), "--out", s(&mixed)]), &["metrics.json"]);
    assert!(!mixed.exists());
}
