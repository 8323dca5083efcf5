//! One writer per output folder: a second command into a folder being written is refused, the
//! lock of a killed one is taken over, and a finished command leaves no lock behind.

use crate::util::{fails_with, ok_stderr, opal_build, sample, scratch, Ran};
use std::path::Path;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The lock file of `dir` as a writer with `pid` would leave it.
fn hold(dir: &Path, pid: u32) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join(opal::util::lock::LOCK_FILE), format!("{pid}\nopal-build tiles --out elsewhere\n"))
        .unwrap();
}

/// A command writing `out`, refused while a live process (this test) holds its lock, then run
/// over the lock of a dead process: it takes it over, says so, and leaves no lock.
fn refused_then_taken_over(out: &Path, run: impl Fn() -> Ran) {
    hold(out, std::process::id());
    fails_with(run(), &["another command is writing this folder", &format!("process {}", std::process::id())]);
    hold(out, 4_000_000_000);
    let stderr = ok_stderr(run());
    assert!(stderr.contains("taking over the lock of process 4000000000"), "{stderr}");
    assert!(!out.join(opal::util::lock::LOCK_FILE).exists(), "the lock is released");
}

#[test]
fn a_second_writer_of_a_folder_is_refused_and_a_dead_ones_lock_taken_over() {
    let dir = scratch("lock");
    let (osm, csv) = (sample("osm/ira_kitti_00.osm"), sample("kitti/kitti_00.csv"));
    let db = dir.join("db");
    refused_then_taken_over(&db, || {
        opal_build(&["tiles", "--osm", s(&osm), "--trajectory", s(&csv), "--mode", "train", "--out", s(&db)])
    });
    let shards = dir.join("shards");
    refused_then_taken_over(&shards, || opal_build(&["shards", "--tiles", s(&db), "--out", s(&shards)]));
    let (sim, ka) = (dir.join("sim"), sample("osm/ira_2011_09_26_drive_0005_sync.osm.pbf"));
    refused_then_taken_over(&sim.join("sequences/05"), || {
        let args = ["simulate", "--osm", s(&ka), "--origin", "49.0113,8.4231", "--bbox=-400,-400,400,400"];
        opal_build(&[&args[..], &["--out", s(&sim), "--seq", "05", "--drive", "4", "--step", "2"]].concat())
    });
    #[cfg(feature = "train")]
    {
        let f = crate::train::fixture();
        let index = dir.join("index");
        let model = sample(crate::util::SHIPPED_MODEL);
        refused_then_taken_over(&index, || {
            crate::util::opal_train(&["index", "--model", s(&model), "--tiles", s(&f.road_db), "--out", s(&index)])
        });
        // a training run into a folder being written: refused before any work
        let run = dir.join("run");
        hold(&run, std::process::id());
        let args =
            ["train", "--shards", s(&f.shards), "--small", "--epochs", "1", "--batch-size", "3", "--out", s(&run)];
        fails_with(crate::util::opal_train(&args), &["run", "another command is writing this folder"]);
        assert!(!run.join("config.json").exists());
    }
}

#[test]
fn an_output_that_is_an_input_or_a_folder_of_another_kind_is_refused() {
    let dir = scratch("output-over-input");
    let osm = dir.join("k.osm");
    std::fs::copy(sample("osm/ira_kitti_00.osm"), &osm).unwrap();
    let before = std::fs::read(&osm).unwrap();
    let tiles = ["tiles", "--osm", s(&osm), "--origin", "48.9825,8.3904", "--bbox=-100,-100,100,100"];
    // --mosaic onto the OSM file (another spelling of it), --preview onto the mosaic
    let same = dir.join(".").join("k.osm");
    fails_with(opal_build(&[&tiles[..], &["--mosaic", s(&same)]].concat()), &["would overwrite the input", "k.osm"]);
    let png = dir.join("m.png");
    fails_with(opal_build(&[&tiles[..], &["--mosaic", s(&png), "--preview", s(&png)]].concat()), &["m.png"]);
    assert_eq!(std::fs::read(&osm).unwrap(), before, "the OSM file is untouched");
    // a database, then shards --out onto it, and tiles --out onto the shard set
    let db = dir.join("db");
    let csv = sample("kitti/kitti_00.csv");
    crate::util::ok(opal_build(&[
        "tiles",
        "--osm",
        s(&osm),
        "--trajectory",
        s(&csv),
        "--mode",
        "train",
        "--out",
        s(&db),
    ]));
    fails_with(opal_build(&["shards", "--tiles", s(&db), "--out", s(&db)]), &["would overwrite the input"]);
    let shards = dir.join("shards");
    crate::util::ok(opal_build(&["shards", "--tiles", s(&db), "--out", s(&shards)]));
    let onto = ["tiles", "--osm", s(&osm), "--trajectory", s(&csv), "--mode", "train", "--out", s(&shards)];
    fails_with(opal_build(&onto), &["holds a shard set, not a tile database"]);
    #[cfg(feature = "train")]
    {
        // embed --out onto a shard file, train --out onto the database
        let model = sample(crate::util::SHIPPED_MODEL);
        let shard = shards.join("polar_table.parquet");
        let embed = ["embed", "--model", s(&model), "--shards", s(&shards), "--set", "x", "--out", s(&shard)];
        fails_with(crate::util::opal_train(&embed), &["would overwrite the input"]);
        let train = ["train", "--shards", s(&shards), "--small", "--out", s(&db)];
        fails_with(crate::util::opal_train(&train), &["holds a tile database, not a training run"]);
    }
    assert!(opal::shards::ShardSet::open(&shards).unwrap().verify().is_ok(), "the shard set is intact");
}

#[test]
fn a_tile_database_with_a_wrong_checksum_or_row_count_is_refused_by_shards() {
    let dir = scratch("db-checksums");
    let db = dir.join("db");
    crate::database::build_train(&db);
    let manifest = std::fs::read_to_string(db.join("manifest.json")).unwrap();
    let m: serde_json::Value = serde_json::from_str(&manifest).unwrap();
    let sha = m["files"][0]["sha256"].as_str().unwrap().to_string();
    let out = dir.join("shards");
    // a wrong sha256 (as a part replaced by a killed rebuild would show)
    std::fs::write(db.join("manifest.json"), manifest.replace(&sha, &"0".repeat(64))).unwrap();
    fails_with(
        opal_build(&["shards", "--tiles", s(&db), "--out", s(&out)]),
        &["tiles-00000.parquet", "checksum mismatch"],
    );
    // a manifest that lists no files beside its row count
    let mut v = m.clone();
    v["files"] = serde_json::json!([]);
    std::fs::write(db.join("manifest.json"), v.to_string()).unwrap();
    let rows = m["rows"].as_u64().unwrap();
    fails_with(
        opal_build(&["shards", "--tiles", s(&db), "--out", s(&out)]),
        &[&format!("rows: {rows}, but its files hold 0 tiles")],
    );
}

#[test]
fn a_region_larger_than_the_memory_is_refused_up_front_with_its_estimate() {
    // 50 km x 50 km (the largest region allowed): a 100 000 x 100 000 px mosaic, 90 GB at its peak
    let dir = scratch("memory");
    let png = dir.join("m.png");
    let ka = sample("osm/ira_2011_09_26_drive_0005_sync.osm.pbf");
    let args = ["tiles", "--osm", s(&ka), "--origin", "49.0113,8.4231", "--bbox=-25000,-25000,25000,25000"];
    let t0 = std::time::Instant::now();
    let ran = opal_build(&[&args[..], &["--mosaic", s(&png)]].concat());
    fails_with(ran, &["100000 x 100000 px", "needs about 90.0 GB", "smaller regions"]);
    assert!(t0.elapsed().as_secs_f64() < 10.0, "refused before any work");
    // a cap below what a small region needs (1 km: 6 MB at its peak), through OPAL_MAX_MEMORY
    let small =
        ["tiles", "--osm", s(&ka), "--origin", "49.0113,8.4231", "--bbox=-500,-500,500,500", "--mosaic", s(&png)];
    let ran = crate::util::run_with_env(env!("CARGO_BIN_EXE_opal-build"), &[("OPAL_MAX_MEMORY", "1M")], &small);
    fails_with(ran, &["needs about 36 MB", "more than the 1 MB available", "OPAL_MAX_MEMORY"]);
    crate::util::ok(crate::util::run_with_env(env!("CARGO_BIN_EXE_opal-build"), &[("OPAL_MAX_MEMORY", "1G")], &small));
    let ran = crate::util::run_with_env(env!("CARGO_BIN_EXE_opal-build"), &[("OPAL_MAX_MEMORY", "lots")], &small);
    fails_with(ran, &["OPAL_MAX_MEMORY=lots"]);
}

/// A tmpfs of `bytes` at `dir` for the duration of `f` (root only: `None` where it cannot be
/// mounted, and the test says it skipped).
fn on_small_disk<T>(dir: &Path, bytes: u64, f: impl FnOnce() -> T) -> Option<T> {
    std::fs::create_dir_all(dir).unwrap();
    let size = format!("size={}", bytes.div_ceil(4096) * 4096);
    let mounted = std::process::Command::new("mount").args(["-t", "tmpfs", "-o", &size, "tmpfs", s(dir)]).output();
    if !mounted.is_ok_and(|o| o.status.success()) {
        eprintln!("skipped: cannot mount a tmpfs at {} (needs root)", dir.display());
        return None;
    }
    let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    let _ = std::process::Command::new("umount").arg(dir).status();
    Some(out.unwrap_or_else(|e| std::panic::resume_unwind(e)))
}

fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|r| r.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect())
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn a_full_disk_leaves_nothing_new_behind() {
    let dir = scratch("full-disk");
    let ka = sample("osm/ira_2011_09_26_drive_0005_sync.osm.pbf");
    let tiles = ["tiles", "--osm", s(&ka), "--origin", "49.0113,8.4231", "--bbox=-300,-300,300,300"];
    // the mosaic and its preview on a roomy disk: their sizes
    let (m, p) = (dir.join("m.png"), dir.join("p.png"));
    crate::util::ok(opal_build(&[&tiles[..], &["--mosaic", s(&m), "--preview", s(&p)]].concat()));
    let (mb, pb) = (std::fs::metadata(&m).unwrap().len(), std::fs::metadata(&p).unwrap().len());
    // a disk with room for the mosaic but not for both: neither is written
    let small = dir.join("small");
    let (m2, p2) = (small.join("m.png"), small.join("p.png"));
    let left = on_small_disk(&small, mb + pb / 2, || {
        let ran = opal_build(&[&tiles[..], &["--mosaic", s(&m2), "--preview", s(&p2)]].concat());
        fails_with(ran, &["small/", "No space left on device"]);
        files_in(&small)
    });
    if let Some(left) = left {
        assert!(left.is_empty(), "{left:?}");
    }
    #[cfg(feature = "train")]
    {
        // an evaluation's five files on a roomy disk, then on one with room for half of them
        let f = crate::train::fixture();
        let args = ["eval", "--method", "building2", "--shards", s(&f.shards), "--set", "eval-00-roads00", "-q"];
        let roomy = dir.join("eval");
        crate::util::ok(crate::util::opal_train(&[&args[..], &["--out", s(&roomy)]].concat()));
        let total: u64 = files_in(&roomy).iter().map(|n| std::fs::metadata(roomy.join(n)).unwrap().len()).sum();
        assert_eq!(files_in(&roomy).len(), 5);
        let small = dir.join("small-eval");
        let left = on_small_disk(&small, total / 2, || {
            let out = small.join("eval");
            fails_with(
                crate::util::opal_train(&[&args[..], &["--out", s(&out)]].concat()),
                &["small-eval/eval/", "No space left on device"],
            );
            files_in(&small)
        });
        if let Some(left) = left {
            assert!(left.is_empty(), "{left:?}");
        }
    }
}

/// The command line of a quiet small-configuration training run on `shards` into `out` (3 pairs
/// a batch, 8192 points per scan), then `extra`.
#[cfg(feature = "train")]
fn small_training(shards: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let a = ["train", "--shards", s(shards), "--small", "--points-per-scan", "8192", "--batch-size", "3", "-q"];
    a.iter().chain(extra).chain(&["--out", s(out)]).map(|x| x.to_string()).collect()
}

/// `opal-train export` of the run `run` as the safetensors file `out`.
#[cfg(feature = "train")]
fn export_safetensors(run: &Path, out: &Path) {
    crate::util::ok(crate::util::opal_train(&[
        "export",
        "--model",
        s(run),
        "--format",
        "safetensors",
        "--out",
        s(out),
        "-q",
    ]));
}

#[test]
#[cfg(feature = "train")]
fn identical_runs_differ_only_in_timings_and_burns_parameter_ids() {
    let (f, dir) = (crate::train::fixture(), scratch("determinism"));
    let run = |name: &str| {
        let out = dir.join(name);
        let args = small_training(&f.shards, &out, &["--epochs", "1", "--no-augment"]);
        crate::util::ok(crate::util::opal_train(&args.iter().map(String::as_str).collect::<Vec<_>>()));
        export_safetensors(&out, &dir.join(format!("{name}.safetensors")));
        out
    };
    let (a, b) = (run("a"), run("b"));
    // the weights, out of Burn's format: byte-identical
    assert_eq!(std::fs::read(dir.join("a.safetensors")).unwrap(), std::fs::read(dir.join("b.safetensors")).unwrap());
    // the losses: identical (the seconds column aside)
    let losses = |r: &Path| {
        crate::train::csv_rows(&r.join("metrics.csv")).into_iter().map(|row| row[..4].to_vec()).collect::<Vec<_>>()
    };
    assert_eq!(losses(&a), losses(&b));
    // model.bpk: the same length, differing only inside its header, whose per-tensor param_id
    // Burn draws at random for every new parameter
    let (x, y) = (std::fs::read(a.join("best/model.bpk")).unwrap(), std::fs::read(b.join("best/model.bpk")).unwrap());
    assert_eq!(x.len(), y.len());
    let header_end = x.windows(8).rposition(|w| w == b"param_id").unwrap() + 8 + 9;
    let diffs: Vec<usize> = (0..x.len()).filter(|&i| x[i] != y[i]).collect();
    assert!(
        !diffs.is_empty() && diffs.iter().all(|&i| i < header_end),
        "{} differing bytes, last at {:?}, header ends at {header_end}",
        diffs.len(),
        diffs.last()
    );
    eprintln!(
        "model.bpk: {} of {} bytes differ, all in the first {header_end} (the header's param ids)",
        diffs.len(),
        x.len()
    );
}

#[test]
fn a_tile_database_build_killed_in_the_middle_reruns_to_the_same_files() {
    let dir = scratch("tiles-kill");
    let (osm, csv) = (sample("osm/ira_kitti_00.osm"), sample("kitti/kitti_00.csv"));
    let args = |out: &Path| {
        ["tiles", "--osm", s(&osm), "--trajectory", s(&csv), "--mode", "train", "--out", s(out)].map(String::from)
    };
    let build = |out: &Path, abort: Option<&str>| {
        let a = args(out);
        let a: Vec<&str> = a.iter().map(|x| x.as_str()).collect();
        match abort {
            Some(n) => {
                crate::util::run_with_env(env!("CARGO_BIN_EXE_opal-build"), &[("OPAL_ABORT_AFTER_PARTS", n)], &a)
            }
            None => opal_build(&a),
        }
    };
    let clean = dir.join("clean");
    crate::util::ok(build(&clean, None));
    let want = opal::tiledb::read_manifest(&clean).unwrap();
    assert!(want.files.len() >= 2, "{} parts: the kill must fall between two", want.files.len());
    // killed before any part is in place (a fresh folder), and in the middle of a rebuild
    let fresh = dir.join("fresh");
    let rebuilt = dir.join("rebuilt");
    crate::util::ok(build(&rebuilt, None));
    for (out, at) in [(&fresh, "0"), (&rebuilt, "1")] {
        let ran = build(out, Some(at));
        assert_eq!(ran.status.code(), Some(3), "{}", ran.context());
        // no manifest names a mix of old and new parts: the folder is no database until a rerun
        assert!(opal::tiledb::TileDb::open(out).is_err(), "{} after a kill at {at}", out.display());
        let staged = files_in(out).into_iter().filter(|n| n.contains(".tmp-")).count();
        assert!(staged > 0, "the stopped run's staged parts are left, as a kill leaves them");
        crate::util::ok(build(out, None));
        let got = opal::tiledb::read_manifest(out).unwrap();
        assert_eq!(got.files, want.files, "{}: names, rows, sizes, sha256", out.display());
        for f in got.files.iter().map(|f| f.name.as_str()).chain(["mosaic.png", "preview.png"]) {
            assert_eq!(std::fs::read(out.join(f)).unwrap(), std::fs::read(clean.join(f)).unwrap(), "{f}");
        }
        let left: Vec<String> = files_in(out).into_iter().filter(|n| n.starts_with('.')).collect();
        assert!(left.is_empty(), "temporaries or a lock left: {left:?}");
    }
}

#[test]
#[cfg(feature = "train")]
fn a_training_run_killed_in_the_middle_resumes_to_the_same_result() {
    let (f, dir) = (crate::train::fixture(), scratch("train-kill"));
    let run = |out: &Path, extra: &[&str], env: &[(&str, &str)]| {
        let a = small_training(&f.shards, out, &["--epochs", "3"]);
        let a: Vec<&str> = a.iter().map(|x| x.as_str()).chain(extra.iter().copied()).collect();
        crate::util::run_with_env(env!("CARGO_BIN_EXE_opal-train"), env, &a)
    };
    let (clean, killed) = (dir.join("clean"), dir.join("killed"));
    crate::util::ok(run(&clean, &[], &[]));
    // killed after step 2 (in epoch 2, before its checkpoint), then resumed
    let ran = run(&killed, &[], &[("OPAL_ABORT_AFTER_STEPS", "2")]);
    assert_eq!(ran.status.code(), Some(3), "{}", ran.context());
    crate::util::ok(run(&killed, &["--resume"], &[]));
    let rows =
        |p: &Path, cols: usize| crate::train::csv_rows(p).into_iter().map(|r| r[..cols].to_vec()).collect::<Vec<_>>();
    assert_eq!(rows(&killed.join("metrics.csv"), 4), rows(&clean.join("metrics.csv"), 4), "step, epoch, loss, lr");
    assert_eq!(rows(&killed.join("epochs.csv"), 6), rows(&clean.join("epochs.csv"), 6));
    let export = |run: &Path| {
        let out = dir.join(format!("{}.safetensors", run.file_name().unwrap().to_string_lossy()));
        export_safetensors(run, &out);
        std::fs::read(out).unwrap()
    };
    assert_eq!(export(&killed), export(&clean), "the resumed run's weights are the uninterrupted one's");
    for d in [killed.clone(), killed.join("checkpoints")] {
        let left: Vec<String> = files_in(&d).into_iter().filter(|n| n.starts_with('.')).collect();
        assert!(left.is_empty(), "{}: temporaries or a lock left: {left:?}", d.display());
    }
}

#[test]
#[cfg(feature = "train")]
fn a_network_too_large_for_the_memory_is_refused_before_it_is_allocated() {
    use opal::net::model::OpalConfig;
    let device = burn::prelude::Device::flex();
    // huge widths, or huge rows: refused at once, with the estimate (they once aborted or took
    // all memory)
    for (cfg, what) in [
        (OpalConfig::small().with_widths(vec![16, 32, 64, 1 << 20]), "widths [16, 32, 64, 1048576]"),
        (OpalConfig::small().with_rows(1 << 31), "rows 2147483648"),
    ] {
        let t0 = std::time::Instant::now();
        let e = cfg.init(&device).expect_err("refused").to_string();
        assert!(e.contains(what) && e.contains("needs about") && e.contains("smaller widths or rows"), "{e}");
        assert!(t0.elapsed().as_secs_f64() < 1.0, "refused before allocating");
    }
    // the reference network is not: 18.4 M parameters, of which the bound counts most
    let r = OpalConfig::new();
    assert!(r.min_parameters() > 15_000_000 && r.min_parameters() < 18_442_992, "{}", r.min_parameters());
    r.check_memory(4, 0, "the network").unwrap();
    // training: the same from the command line, before any work
    let (f, dir) = (crate::train::fixture(), scratch("memory-train"));
    let toml = dir.join("huge.toml");
    std::fs::write(
        &toml,
        "[model]\nrings = 120\nsectors = 90\nwidths = [16, 32, 64, 1048576]\nproposals = 15\nheads = 4\n",
    )
    .unwrap();
    let out = dir.join("run");
    let ran = crate::util::opal_train(&["train", "--shards", s(&f.shards), "--config", s(&toml), "--out", s(&out)]);
    fails_with(ran, &["training the network", "needs about", "choose smaller widths or rows"]);
    assert!(!out.exists());
}
