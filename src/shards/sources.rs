//! The scans a shard set is built from: their folder layout, their labels, and the frames of a
//! sequence found on disk.

use crate::error::{Error, Result};
use crate::geo::positions::Position;
use crate::scan::lidar::{self, Options, Processed};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Where the scans of a sequence live.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// `ROOT/sequences/SS/velodyne/%06d.bin`, labels in `ROOT/sequences/SS/<labels>/%06d.label`.
    Kitti,
    /// `ROOT/data_3d_raw/SEQ/velodyne_points/data/%010d.bin`, labels in `ROOT/SEQ_pred/%010d.label`
    /// or `ROOT/<labels>/SEQ/%010d.label`.
    Kitti360,
}

/// Which labels to use.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Labels {
    /// Labels from this folder name (`labels`, `pred_labels`, `predictions`, ...).
    Folder(String),
    /// No labels: every label is 0 (recorded in the manifest).
    None,
}

/// The scans of one sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanSource {
    pub seq: String,
    /// Frame number and scan file, in frame order.
    pub frames: Vec<(i32, PathBuf)>,
    /// Label file per frame (when labels are used).
    pub labels: Option<Vec<PathBuf>>,
    /// Positions by frame (from a trajectory), if given.
    pub positions: Vec<Position>,
    /// Heading of the LiDAR x axis (radians, counter-clockwise from East) by frame, if known.
    pub headings: Vec<(i32, f64)>,
}

/// A scan's points and raw labels as its files hold them (labels when the source has them).
pub struct RawScan {
    pub points: Vec<[f32; 4]>,
    pub labels: Option<Vec<u16>>,
}

impl ScanSource {
    /// Read frame `k`'s scan and labels.
    pub fn read(&self, k: usize) -> Result<RawScan> {
        let points = lidar::read_bin(&self.frames[k].1)?;
        let labels = self.labels.as_ref().map(|l| lidar::read_labels(&l[k], points.len())).transpose()?;
        Ok(RawScan { points, labels })
    }

    /// Keep only the frames (and their label files) whose number `keep` accepts.
    pub fn retain_frames(&mut self, keep: impl Fn(i32) -> bool) {
        let kept: Vec<bool> = self.frames.iter().map(|f| keep(f.0)).collect();
        let mut k = kept.iter();
        self.frames.retain(|_| *k.next().unwrap());
        if let Some(l) = &mut self.labels {
            let mut k = kept.iter();
            l.retain(|_| *k.next().unwrap());
        }
    }

    /// Frame `k` (read as `raw`) pre-processed as the shards store it and `locate` describes it:
    /// the reference loader's pre-processing, the points sorted by polar cell.
    pub fn preprocess(&self, k: usize, raw: &RawScan, options: Options) -> Result<Processed> {
        let labels = raw.labels.as_deref().zip(self.labels.as_ref().map(|l| l[k].as_path()));
        let mut data = lidar::process(&raw.points, labels, options)?;
        data.sort_by_cell();
        Ok(data)
    }
}

/// Find the scans of `seq` under `root`.
pub fn find_scans(root: &Path, layout: Layout, seq: &str, labels: &Labels) -> Result<ScanSource> {
    let (dir, width) = match layout {
        Layout::Kitti => (root.join("sequences").join(seq).join("velodyne"), 6),
        Layout::Kitti360 => (root.join("data_3d_raw").join(seq).join("velodyne_points").join("data"), 10),
    };
    let mut frames: Vec<(i32, PathBuf)> = std::fs::read_dir(&dir)
        .map_err(|e| Error::io(&dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "bin"))
        .filter_map(|p| p.file_stem()?.to_str()?.parse::<i32>().ok().map(|f| (f, p)))
        .collect();
    frames.sort();
    if frames.is_empty() {
        return Err(Error::Invalid { path: dir, msg: "no scans (*.bin)".into() });
    }
    let labels = match labels {
        Labels::None => None,
        Labels::Folder(name) => {
            let ldir = match layout {
                Layout::Kitti => root.join("sequences").join(seq).join(name),
                Layout::Kitti360 if name == "pred" => root.join(format!("{seq}_pred")),
                Layout::Kitti360 => root.join(name).join(seq),
            };
            let files: Vec<PathBuf> = frames.iter().map(|(f, _)| ldir.join(format!("{f:0width$}.label"))).collect();
            if let Some(missing) = files.iter().find(|f| !f.exists()) {
                return Err(Error::Invalid {
                    path: missing.clone(),
                    msg: "the scan has no label file (give no labels to train without them)".into(),
                });
            }
            Some(files)
        }
    };
    Ok(ScanSource { seq: seq.into(), frames, labels, positions: Vec::new(), headings: Vec::new() })
}
