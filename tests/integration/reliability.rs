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
    #[cfg(feature = "train")]
    {
        let f = crate::train::fixture();
        let index = dir.join("index");
        let model = sample("models/opal-small-sim-liechtenstein");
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
        let model = sample("models/opal-small-sim-liechtenstein");
        let shard = shards.join("polar_table.parquet");
        let embed = ["embed", "--model", s(&model), "--shards", s(&shards), "--set", "x", "--out", s(&shard)];
        fails_with(crate::util::opal_train(&embed), &["would overwrite the input"]);
        let train = ["train", "--shards", s(&shards), "--small", "--out", s(&db)];
        fails_with(crate::util::opal_train(&train), &["holds a tile database, not a training run"]);
    }
    assert!(opal::shards::ShardSet::open(&shards).unwrap().verify().is_ok(), "the shard set is intact");
}
