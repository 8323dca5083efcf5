//! Inputs shared by the benchmarks: real KITTI 00 scans from `../shared/data` in a KITTI layout,
//! and the training tile database along KITTI 00 from the samples.

use opal::shards::{self, Labels, ScanSource};
use opal::tiledb::build::{build, Job, Tiles};
use opal::tiledb::Kind;
use std::path::{Path, PathBuf};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `tmp/kitti/sequences/00/velodyne/` with links to these real scans; returns the velodyne folder.
pub fn link_scans(tmp: &Path, frames: &[&str]) -> PathBuf {
    let shared = root().join("../shared/data/real/kitti_odometry/seq00/velodyne");
    let seq = tmp.join("kitti/sequences/00/velodyne");
    std::fs::create_dir_all(&seq).unwrap();
    for f in frames {
        std::os::unix::fs::symlink(shared.join(format!("{f}.bin")), seq.join(format!("{f}.bin"))).unwrap();
    }
    seq
}

/// The linked scans (no labels) with the KITTI 00 trajectory.
pub fn scan_source(tmp: &Path) -> ScanSource {
    let mut src = shards::find_scans(&tmp.join("kitti"), shards::Layout::Kitti, "00", &Labels::None).unwrap();
    src.positions = opal::geo::positions::read_csv(&root().join("samples/kitti/kitti_00.csv"), "00", false).unwrap();
    src
}

/// The training tile database along KITTI 00 (4541 tiles) at `tmp/kitti00_train`.
pub fn train_db(tmp: &Path) -> PathBuf {
    let db = tmp.join("kitti00_train");
    let traj = root().join("samples/kitti/kitti_00.csv");
    build(&Job {
        osm: root().join("samples/osm/ira_kitti_00.osm"),
        kind: Kind::Train,
        tiles: Tiles::At(opal::geo::positions::read_csv(&traj, "00", false).unwrap()),
        origin: None,
        region: None,
        areas: Default::default(),
        out: db.clone(),
        inputs: Vec::new(),
        command_line: "bench".into(),
        abort_after_parts: None,
    })
    .unwrap();
    db
}
