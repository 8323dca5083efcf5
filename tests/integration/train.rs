//! `opal-train train`: the augmentations on real scans, the learning check, determinism and resume,
//! validation, road positives, and bad input.

use crate::util::{fails_with, json, ok, opal_build, opal_build_shards, opal_train, sample, scratch, shared};
use burn::prelude::{Device, Module};
use opal::net::model::OpalConfig;
use opal::shards::ShardSet;
use opal::train::validation::{own_tile_top1, pair_descriptors};
use opal::train::{train, TrainConfig};
use std::path::{Path, PathBuf};

use std::sync::OnceLock;

/// The demo's shard set: the 3 labelled sample scans of KITTI 00, the training tiles along
/// KITTI 00 and a road database around the first frames.
pub(crate) struct Fixture {
    pub shards: PathBuf,
    pub road_db: PathBuf,
}

pub(crate) fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = scratch("train-fixture");
        let db = dir.join("kitti00_train");
        crate::database::build_train(&db);
        let start = dir.join("kitti_00_start.csv");
        first_frames(&start, 3);
        let road_db = dir.join("roads00");
        ok(opal_build(&[
            "tiles",
            "--osm",
            sample("osm/ira_kitti_00.osm").to_str().unwrap(),
            "--mode",
            "db",
            "--around",
            start.to_str().unwrap(),
            "--margin",
            "30",
            "--out",
            road_db.to_str().unwrap(),
        ]));
        let shards = dir.join("shards");
        ok(opal_build_shards(&[&db, &road_db], &sample("kitti"), &sample("kitti/kitti_00.csv"), &shards, &[]));
        Fixture { shards, road_db }
    })
}

/// A short small-configuration run (2 epochs) for the evaluation and bad-input tests.
pub(crate) fn tiny_run() -> &'static PathBuf {
    static R: OnceLock<PathBuf> = OnceLock::new();
    R.get_or_init(|| {
        let run = scratch("train-tiny");
        let cfg = small().with_epochs(2).with_train_sets(vec!["train-00".into()]).with_val_set(Some("train-00".into()));
        train(&fixture().shards, &cfg, &run, false, &Device::flex(), false).unwrap();
        run
    })
}

/// The small configuration on the 3 demo pairs (one batch of 3).
pub(crate) fn small() -> TrainConfig {
    TrainConfig::new()
        .with_model(OpalConfig::small().with_points_per_scan(Some(8192)))
        .with_batch_size(3)
        .with_keep_checkpoints(1)
}

/// The trajectory of KITTI 00's frames 0 and 1 (`DIR/two-frames/kitti_00.csv`) and a database of
/// their training tiles (`DIR/two`).
pub(crate) fn two_frames(dir: &Path) -> (PathBuf, PathBuf) {
    std::fs::create_dir_all(dir.join("two-frames")).unwrap();
    let two = dir.join("two-frames/kitti_00.csv");
    first_frames(&two, 2);
    let db = dir.join("two");
    let osm = sample("osm/ira_kitti_00.osm");
    ok(opal_build(&["tiles", "--osm", s(&osm), "--trajectory", s(&two), "--out", s(&db), "--mode", "train"]));
    (two, db)
}

/// The header and the first `frames` rows of the KITTI 00 trajectory, written to `path`.
fn first_frames(path: &Path, frames: usize) {
    let csv = std::fs::read_to_string(sample("kitti/kitti_00.csv")).unwrap();
    std::fs::write(path, csv.lines().take(frames + 1).collect::<Vec<_>>().join("\n") + "\n").unwrap();
}

/// The rows of a CSV file (no quoting) without its header.
pub(crate) fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines().skip(1).map(|l| l.split(',').map(String::from).collect()).collect()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn yaw_by_whole_sectors_matches_rotating_the_raw_points() {
    use opal::net::augment::{rotate_scan, vis_max_range, YAW_SECTORS};
    let shards = ShardSet::open(&fixture().shards).unwrap();
    let scan = shards.scan("00", 0).unwrap();
    // the stored visibility is the one recomputed from the stored points
    assert_eq!(vis_max_range(&scan.features), scan.vis_max_range);
    let k = 77;
    let mut rotated = scan.clone();
    rotate_scan(&mut rotated, k);
    // the same yaw applied to the raw points, then the reference pre-processing
    let theta = k as f64 * 2.0 * std::f64::consts::PI / YAW_SECTORS as f64;
    let (sin, cos) = theta.sin_cos();
    let raw = opal::scan::lidar::read_bin(&shared("real/kitti_odometry/seq00/velodyne/000000.bin")).unwrap();
    let turned: Vec<[f32; 4]> = raw
        .iter()
        .map(|p| {
            let (x, y) = (p[0] as f64, p[1] as f64);
            [(x * cos - y * sin) as f32, (x * sin + y * cos) as f32, p[2], p[3]]
        })
        .collect();
    let p = opal::scan::lidar::process(&turned, None, Default::default()).unwrap();
    let mut want: Vec<(u32, [f32; 8])> =
        p.grid.iter().zip(&p.features).map(|(g, f)| ((g[0] * 360 + g[1]) as u32, *f)).collect();
    let mut got: Vec<(u32, [f32; 8])> = rotated.cells.iter().copied().zip(rotated.features.iter().copied()).collect();
    assert_eq!(got.len(), want.len());
    let key = |a: &(u32, [f32; 8]), b: &(u32, [f32; 8])| a.1[6].total_cmp(&b.1[6]).then(a.1[7].total_cmp(&b.1[7]));
    got.sort_by(key);
    want.sort_by(key);
    let same_cell = got.iter().zip(&want).filter(|(a, b)| a.0 == b.0).count();
    let worst =
        got.iter().zip(&want).flat_map(|(a, b)| (0..8).map(move |i| (a.1[i] - b.1[i]).abs())).fold(0f32, f32::max);
    eprintln!("yaw {k} sectors: {same_cell}/{} points in the same cell, max feature diff {worst:.2e}", got.len());
    // a rotation by whole sectors moves cells exactly; only points within float rounding of a
    // sector edge may land in the neighbour
    assert!(same_cell as f64 >= 0.9999 * got.len() as f64, "{same_cell}");
    assert!(worst < 1e-4, "{worst}");
    // and rotating back restores the scan
    rotate_scan(&mut rotated, YAW_SECTORS - k);
    assert_eq!(rotated.cells, scan.cells);
    let back = rotated.features.iter().zip(&scan.features).flat_map(|(a, b)| (0..8).map(move |i| (a[i] - b[i]).abs()));
    assert!(back.fold(0f32, f32::max) < 1e-4);
    assert_eq!(rotated.vis_max_range, scan.vis_max_range);
}

#[test]
fn learning_check_the_small_configuration_overfits_the_demo_pairs() {
    let run = scratch("train-learning");
    // the training set is also the validation set, so `best/` is the first epoch with the
    // highest train-set top-1 (eval-mode BatchNorm, as a later evaluation sees the model)
    let cfg = small()
        .with_epochs(70)
        .with_augment(false)
        .with_train_sets(vec!["train-00".into()])
        .with_val_set(Some("train-00".into()))
        .with_select_best_by(opal::train::Selection::Top1);
    let t0 = std::time::Instant::now();
    let s = train(&fixture().shards, &cfg, &run, false, &Device::flex(), false).unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let (first, last) = (s.losses[0], *s.losses.last().unwrap());
    let top1: Vec<f64> = s.epochs.iter().map(|e| e.val_top1.unwrap()).collect();
    let reached = top1.iter().position(|&t| t == 1.0).map(|e| e + 1);
    let at_100 = top1.iter().filter(|&&t| t == 1.0).count();
    eprintln!(
        "learning check: loss {first:.4} -> {last:.4} in {} steps, train top-1 100 % first at epoch {reached:?} and in \
         {at_100} of {} epochs (last {:.3}), {secs:.1} s",
        s.losses.len(),
        top1.len(),
        top1.last().unwrap()
    );
    assert_eq!(s.losses.len(), 70);
    assert!(last <= 0.5 * first, "the loss fell from {first} to {last} only");
    assert_eq!(s.best.map(|b| (b.0, b.1)), reached.map(|e| (e, -1.0)), "train-set top-1 must reach 100 %");
    // the best checkpoint, evaluated afresh, retrieves every scan's own tile first
    let shards = ShardSet::open(&fixture().shards).unwrap();
    let set = shards.set("train-00").unwrap().clone();
    let frames = shards.pair_frames(&set);
    assert_eq!(frames, vec![0, 1, 2]);
    let device = burn::prelude::Device::flex();
    let (_, model) = opal::train::load_model(&run.join("best"), &device).unwrap();
    let (tiles, scans) = pair_descriptors(&model.valid(), &shards, &set, &frames, &device).unwrap();
    assert_eq!(own_tile_top1(&tiles, &scans, &device), 1.0, "every scan must retrieve its own tile first");
}

#[test]
fn two_runs_are_identical_and_a_resumed_run_continues_the_same_way() {
    let cfg = small().with_epochs(3).with_keep_checkpoints(0);
    let (a, b) = (scratch("train-det-a"), scratch("train-det-b"));
    let full = train(&fixture().shards, &cfg, &a, false, &Device::flex(), false).unwrap();
    let cpu = || opal::util::cpu::cpu_seconds().unwrap();
    let c0 = cpu();
    let part = train(&fixture().shards, &cfg.clone().with_epochs(1), &b, false, &Device::flex(), false).unwrap();
    let first_call = cpu() - c0;
    assert_eq!(part.losses[..], full.losses[..1], "two runs with one seed give the same losses");
    // an interrupted run (its last checkpoint gone) resumes from the one before
    let c1 = cpu();
    let rest = train(&fixture().shards, &cfg, &b, true, &Device::flex(), false).unwrap();
    let both_calls = first_call + cpu() - c1;
    let joined: Vec<f64> = part.losses.iter().chain(&rest.losses).copied().collect();
    assert_eq!(joined, full.losses, "resuming continues the uninterrupted run");
    let csv = |d: &Path| -> Vec<String> {
        std::fs::read_to_string(d.join("metrics.csv"))
            .unwrap()
            .lines()
            .map(|l| l.rsplit_once(',').unwrap().0.into())
            .collect()
    };
    assert_eq!(csv(&a), csv(&b), "metrics.csv without the timing column");
    assert_eq!(csv(&a).len(), 4);
    // the CPU time is the run's: what the first call spent, then on over the resume
    let spent: Vec<f64> = csv_rows(&b.join("epochs.csv")).iter().map(|r| r[8].parse().unwrap()).collect();
    assert!(spent[0] <= first_call && spent[2] <= both_calls, "{spent:?}: {first_call} s, then {both_calls} s");
    assert!(spent.windows(2).all(|w| w[1] > w[0]), "{spent:?}: the resumed epochs count on");
    assert!(a.join("checkpoints/epoch-0003/optimizer.bpk").exists() && a.join("best/model.bpk").exists());
    // the augmentations change the losses: the same seed without them does not give the same run
    let plain = train(
        &fixture().shards,
        &cfg.clone().with_epochs(1).with_augment(false),
        &scratch("train-det-c"),
        false,
        &Device::flex(),
        false,
    )
    .unwrap();
    assert!(cfg.augment);
    assert_ne!(plain.losses, part.losses, "augmentation on and off, same seed");
}

#[test]
fn a_run_with_mined_batches_resumes_as_the_uninterrupted_run() {
    // the three demo scans lie within metres of each other: no minimum distance, so they share a batch
    let cfg =
        small().with_epochs(2).with_keep_checkpoints(0).with_mine_batches(true).with_neighbour_range_m([0.0, 50.0]);
    let (a, b) = (scratch("train-mined-a"), scratch("train-mined-b"));
    let full = train(&fixture().shards, &cfg, &a, false, &Device::flex(), false).unwrap();
    assert_eq!(full.losses.len(), 2, "one batch of the three scans per epoch");
    let part = train(&fixture().shards, &cfg.clone().with_epochs(1), &b, false, &Device::flex(), false).unwrap();
    let rest = train(&fixture().shards, &cfg, &b, true, &Device::flex(), false).unwrap();
    assert_eq!([part.losses, rest.losses].concat(), full.losses, "resuming continues the uninterrupted run");
}

#[test]
fn validation_fills_the_epoch_table_and_picks_the_best_checkpoint() {
    let run = tiny_run();
    let rows = csv_rows(&run.join("epochs.csv"));
    assert_eq!(rows.len(), 2);
    let val: Vec<f64> = rows.iter().map(|r| r[3].parse().unwrap()).collect();
    assert!(rows.iter().all(|r| r[4].parse::<f64>().is_ok()), "val top-1 in every row");
    let best = json(&run.join("best/state.json"));
    let want = if val[1] < val[0] { 2 } else { 1 };
    assert_eq!(best["stats"]["epoch"], want, "the best checkpoint has the lowest validation loss");
}

#[test]
fn every_aggregator_gives_its_descriptor_and_only_the_visibility_switch_feeds_the_masks() {
    use opal::net::batch::PolarResampler;
    use opal::net::model::Aggregator;
    let shards = ShardSet::open(&fixture().shards).unwrap();
    let scan = shards.scan("00", 0).unwrap();
    let (raster, rings) = shards.train_tile("kitti00_train", "00", 0).unwrap();
    let device = burn::prelude::Device::flex();
    for (agg, vis) in [(Aggregator::Arf, false), (Aggregator::Aap, true), (Aggregator::Gap, true)] {
        let cfg = OpalConfig::small().with_aggregator(agg).with_visibility(vis).with_rows(2);
        let model = cfg.init(&device).unwrap();
        assert_eq!(model.lidar_encoder.input_bn.gamma.dims(), [32 + vis as usize]);
        let d = model.lidar_descriptors(&opal::net::batch::scan_inputs(std::slice::from_ref(&scan)), 0, &device);
        let sampler = PolarResampler::new(model.grid(), &device);
        let t = model.map_descriptors(&sampler, std::slice::from_ref(&raster), &[rings]);
        // the same inputs with empty visibility masks: the descriptors change exactly when the
        // masks are an input
        let mut blind = scan.clone();
        blind.vis_max_range.iter_mut().for_each(|r| *r = 0.0);
        let d0 = model.lidar_descriptors(&opal::net::batch::scan_inputs(std::slice::from_ref(&blind)), 0, &device);
        let t0 = model.map_descriptors(&sampler, std::slice::from_ref(&raster), &[[0u16; 360]]);
        for (x, x0, what) in [(d, d0, "scan"), (t, t0, "tile")] {
            assert_eq!(x.dims(), [1, cfg.descriptor()], "{agg:?}");
            let (v, v0): (Vec<f32>, Vec<f32>) =
                (x.into_data().try_to_vec().unwrap(), x0.into_data().try_to_vec().unwrap());
            assert_eq!(
                v != v0,
                vis,
                "{agg:?}, {what}: the visibility mask {} the descriptor",
                if vis { "must change" } else { "must not change" }
            );
        }
    }
}

#[test]
fn bad_input_is_a_clear_error() {
    let f = fixture();
    let run = tiny_run();
    let tmp = scratch("train-bad");
    // a copy of the shard set to damage
    let copy = |name: &str| -> PathBuf {
        let d = tmp.join(name);
        std::fs::create_dir_all(&d).unwrap();
        for e in std::fs::read_dir(&f.shards).unwrap().flatten() {
            std::fs::copy(e.path(), d.join(e.file_name())).unwrap();
        }
        d
    };
    let train_args = |shards: &Path, out: &Path| -> Vec<String> {
        ["train", "--shards", s(shards), "--small", "--batch-size", "3", "--epochs", "1", "--out", s(out), "-q"]
            .iter()
            .map(|a| a.to_string())
            .collect()
    };
    let run_train = |args: Vec<String>| opal_train(&args.iter().map(String::as_str).collect::<Vec<_>>());
    // wrong schema version
    let d = copy("version");
    let version = format!("\"schema_version\": {}", opal::shards::manifest::SCHEMA_VERSION);
    let m = std::fs::read_to_string(d.join("manifest.json")).unwrap().replacen(&version, "\"schema_version\": 99", 1);
    std::fs::write(d.join("manifest.json"), m).unwrap();
    fails_with(run_train(train_args(&d, &tmp.join("r1"))), &["manifest.json", "schema version 99"]);
    // a missing shard
    let d = copy("missing");
    std::fs::remove_file(d.join("scans-00-00000.parquet")).unwrap();
    fails_with(run_train(train_args(&d, &tmp.join("r2"))), &["scans-00-00000.parquet"]);
    // a failed checksum
    let d = copy("checksum");
    let p = d.join("polar_table.parquet");
    let mut bytes = std::fs::read(&p).unwrap();
    bytes[1000] ^= 0xff;
    std::fs::write(&p, bytes).unwrap();
    fails_with(run_train(train_args(&d, &tmp.join("r3"))), &["polar_table.parquet", "checksum mismatch"]);
    // resuming a checkpoint of another configuration
    let r = tmp.join("r4");
    copy_dir(run, &r);
    let mut args = train_args(&f.shards, &r);
    args.retain(|a| a != "--small");
    args.push("--resume".into());
    fails_with(run_train(args), &["config.json", "another network configuration"]);
    // a fresh run into a folder that holds one
    fails_with(run_train(train_args(&f.shards, &r)), &["r4", "already holds a run", "resume it"]);
    // a checkpoint whose weights do not fit its configuration
    let r = tmp.join("r5");
    copy_dir(&run.join("best"), &r);
    let c = std::fs::read_to_string(r.join("config.json")).unwrap().replacen("\"rows\": 4", "\"rows\": 2", 1);
    std::fs::write(r.join("config.json"), c).unwrap();
    let ev = |model: &Path, set: &str| {
        opal_train(&[
            "eval",
            "--model",
            s(model),
            "--shards",
            s(&f.shards),
            "--set",
            set,
            "--out",
            s(&tmp.join("e")),
            "-q",
        ])
    };
    fails_with(ev(&r, "eval-00-roads00"), &["model.bpk", "does not fit"]);
    // an evaluation set without queries, and an unknown set
    let d = copy("empty");
    let m = std::fs::read_to_string(d.join("manifest.json")).unwrap();
    let m = m.replacen(
        "\"sets\": [",
        "\"sets\": [\n    {\"name\": \"eval-07\", \"kind\": \"eval\", \"seq\": \"07\", \"tiles\": \"roads00\"},",
        1,
    );
    std::fs::write(d.join("manifest.json"), m).unwrap();
    let out = opal_train(&[
        "eval",
        "--model",
        s(run),
        "--shards",
        s(&d),
        "--set",
        "eval-07",
        "--out",
        s(&tmp.join("e")),
        "-q",
    ]);
    fails_with(out, &["eval-07", "no scans of seq 07"]);
    fails_with(ev(run, "nope"), &["no set \"nope\""]);
    assert!(!tmp.join("e/metrics.json").exists(), "no metrics from a failed evaluation");
    // a diverging loss stops at once, naming the step
    let cfg = tmp.join("nan.toml");
    std::fs::write(&cfg, "[loss]\ngamma = 1e30\n").unwrap();
    let mut args = train_args(&f.shards, &tmp.join("r6"));
    args.extend(["--config".into(), s(&cfg).into()]);
    fails_with(run_train(args), &["step 1 (epoch 1, batch 1)", "the loss is"]);
    // a config key that does not exist
    std::fs::write(&cfg, "learning_rate = 0.1\n").unwrap();
    let mut args = train_args(&f.shards, &tmp.join("r7"));
    args.extend(["--config".into(), s(&cfg).into()]);
    fails_with(run_train(args), &["nan.toml", "unknown key \"learning_rate\""]);
}

pub(crate) fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        if e.path().is_dir() {
            copy_dir(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

#[test]
fn every_command_has_help() {
    for sub in [&["--help"][..], &["train", "--help"], &["eval", "--help"], &["embed", "--help"]] {
        let out = ok(opal_train(sub));
        assert!(out.contains("Usage"), "{out}");
    }
}

#[test]
fn road_positives_are_the_database_tiles_within_the_radius_and_validation_measures_what_eval_does() {
    use opal::geo::projection::Projection;
    use opal::train::positives::training_scans;
    let f = fixture();
    let shards = ShardSet::open(&f.shards).unwrap();
    let set = shards.set("eval-00-roads00").unwrap().clone();
    // every scan's candidates are exactly the road tiles within the radius, nearest first
    let db = opal::tiledb::TileDb::open(&f.road_db).unwrap();
    let traj = opal::geo::positions::read_csv(&sample("kitti/kitti_00.csv"), "00", false).unwrap();
    let places = shards.tile_places("roads00").unwrap();
    assert_eq!(places.len(), db.len());
    for radius in [5.0, 12.0] {
        let cfg = small().with_positive_radius_m(radius);
        let found = training_scans(&shards, std::slice::from_ref(&set), &cfg).unwrap();
        assert_eq!(found.scans.len() + found.without_positive, 3);
        for scan in &found.scans {
            let pose = traj.iter().find(|p| p.frame == scan.frame).unwrap();
            let proj = Projection::new(pose.lat, pose.lon);
            let d = |ll: [f64; 2]| {
                let [x, y] = proj.project_unchecked(ll[0], ll[1]);
                x.hypot(y)
            };
            let mut want: Vec<&opal::shards::TileLoc> =
                places.iter().filter(|p| d(p.lat_lon) <= radius).map(|p| &p.loc).collect();
            assert!(!want.is_empty(), "frame {}: the road database lies along the drive", scan.frame);
            let dist: Vec<f64> = scan.road.iter().map(|l| d(lat_lon_of(&places, l))).collect();
            assert!(dist.windows(2).all(|w| w[0] <= w[1] + 1e-9), "frame {}: nearest first", scan.frame);
            let mut got: Vec<&opal::shards::TileLoc> = scan.road.iter().collect();
            let key = |l: &&opal::shards::TileLoc| (l.path.clone(), l.group, l.row);
            got.sort_by_key(key);
            want.sort_by_key(key);
            assert_eq!(got, want, "frame {} radius {radius}", scan.frame);
        }
    }
    let none = training_scans(&shards, std::slice::from_ref(&set), &small().with_positive_radius_m(0.01)).unwrap();
    assert_eq!((none.scans.len(), none.without_positive), (0, 3), "no tile lies within 1 cm of a pose");

    // training on the road positives, validated and checkpointed by the road recall
    let run = scratch("train-road");
    let cfg = small()
        .with_epochs(2)
        .with_train_sets(vec!["eval-00-roads00".into()])
        .with_val_road_sets(vec!["eval-00-roads00".into()])
        .with_select_best_by(opal::train::Selection::Recall);
    let summary = train(&f.shards, &cfg, &run, false, &Device::flex(), false).unwrap();
    let recall: Vec<f64> = summary.epochs.iter().map(|e| e.val_recall.unwrap()).collect();
    let best = json(&run.join("best/state.json"))["stats"]["epoch"].as_u64().unwrap() as usize;
    let want = if recall[1] > recall[0] { 2 } else { 1 };
    assert_eq!(best, want, "the best checkpoint has the highest road recall: {recall:?}");
    let rows = csv_rows(&run.join("epochs.csv"));
    for (r, want) in rows.iter().zip(&recall) {
        assert!((r[5].parse::<f64>().unwrap() - want).abs() < 1e-6, "epochs.csv val_recall {} for {want}", r[5]);
    }
    // the recall validation measured is what `opal-train eval` of that checkpoint reports
    let out = scratch("train-road-eval");
    let best_dir = run.join("best");
    ok(opal_train(&[
        "eval",
        "--model",
        s(&best_dir),
        "--shards",
        s(&f.shards),
        "--set",
        "eval-00-roads00",
        "--out",
        s(&out),
    ]));
    let m = json(&out.join("metrics.json"));
    assert_eq!(m["recall"]["top1"]["5m"].as_f64().unwrap(), recall[best - 1]);
}

fn lat_lon_of(places: &[opal::shards::TilePlace], loc: &opal::shards::TileLoc) -> [f64; 2] {
    places.iter().find(|p| &p.loc == loc).unwrap().lat_lon
}
