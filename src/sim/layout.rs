//! Where the files of a simulated sequence go, in the layouts `shards` reads (and `locate`):
//! - KITTI odometry: `ROOT/sequences/SEQ/` holds `velodyne/%06d.bin`, `labels/%06d.label`,
//!   `poses.txt`, `calib.txt`, `kitti_SEQ.csv` and the record `simulation.json`;
//! - KITTI-360: `ROOT/data_3d_raw/SEQ/velodyne_points/data/%010d.bin` beside the record,
//!   `ROOT/labels/SEQ/%010d.label`, `ROOT/data_poses/SEQ/` with `poses.txt`, `oxts/data/%010d.txt`
//!   and `SEQ.csv`, and `ROOT/calibration/calib_imu_to_velo.txt`.

use crate::shards::Layout;
use std::path::{Path, PathBuf};

/// The paths of one simulated sequence.
#[derive(Debug, Clone)]
pub struct SeqFiles {
    pub layout: Layout,
    /// The folder of the record (`simulation.json`): the one the output protocol claims.
    pub home: PathBuf,
    scans: PathBuf,
    labels: PathBuf,
    /// Digits of a frame's file name.
    width: usize,
    /// `poses.txt`, the trajectory CSV and (KITTI-360) `oxts/`.
    pub poses: PathBuf,
    /// The folder of the calibration files.
    pub calibration: PathBuf,
    seq: String,
}

impl SeqFiles {
    pub fn new(root: &Path, layout: Layout, seq: &str) -> SeqFiles {
        match layout {
            Layout::Kitti => {
                let home = root.join("sequences").join(seq);
                SeqFiles {
                    layout,
                    scans: home.join("velodyne"),
                    labels: home.join("labels"),
                    width: 6,
                    poses: home.clone(),
                    calibration: home.clone(),
                    home,
                    seq: seq.into(),
                }
            }
            Layout::Kitti360 => {
                let home = root.join("data_3d_raw").join(seq);
                SeqFiles {
                    layout,
                    scans: home.join("velodyne_points").join("data"),
                    labels: root.join("labels").join(seq),
                    width: 10,
                    poses: root.join("data_poses").join(seq),
                    calibration: root.join("calibration"),
                    home,
                    seq: seq.into(),
                }
            }
        }
    }

    pub fn record(&self) -> PathBuf {
        self.home.join("simulation.json")
    }

    pub fn scan(&self, frame: usize) -> PathBuf {
        self.scans.join(format!("{frame:0w$}.bin", w = self.width))
    }

    pub fn label(&self, frame: usize) -> PathBuf {
        self.labels.join(format!("{frame:0w$}.label", w = self.width))
    }

    /// The OXTS record of a frame (KITTI-360).
    pub fn oxts(&self, frame: usize) -> PathBuf {
        self.poses.join("oxts").join("data").join(format!("{frame:0w$}.txt", w = self.width))
    }

    /// The trajectory CSV: its name ends with the sequence, which `shards` matches it by.
    pub fn trajectory(&self) -> PathBuf {
        match self.layout {
            Layout::Kitti => self.poses.join(format!("kitti_{}.csv", self.seq)),
            Layout::Kitti360 => self.poses.join(format!("{}.csv", self.seq)),
        }
    }

    /// The folders of per-frame files, emptied when a run starts afresh.
    pub fn frame_dirs(&self) -> Vec<PathBuf> {
        let mut dirs = vec![self.scans.clone(), self.labels.clone()];
        if self.layout == Layout::Kitti360 {
            dirs.push(self.poses.join("oxts"));
        }
        dirs
    }

    /// The folders of this sequence outside `home` (none in KITTI's layout): a fresh run
    /// refuses them when they hold anything.
    pub fn others(&self) -> Vec<PathBuf> {
        match self.layout {
            Layout::Kitti => Vec::new(),
            Layout::Kitti360 => vec![self.labels.clone(), self.poses.clone()],
        }
    }
}
