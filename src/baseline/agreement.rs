//! How a drive's scans agree with their map, bin by bin: for every scan at its true pose, the
//! Building descriptor of its building points (1° wedges, sensor frame, turned to the map by
//! the pose's heading) against the building rays cast from the OSM footprints at the pose (360
//! bins of 1°, the nearest building within 50 m). The shares of bins with a building on both
//! sides, on the map only and in the scan only, and the differences where both have one: the
//! measure by which simulated worlds are held against real LiDAR (real KITTI 07 has 65 % both,
//! a median difference of 0.56 m, 73 % within 1 m, 12 % map only, 1 % scan only).

use super::building::{lidar, EMPTY};
use crate::consts::BUILDING_RAYS;
use crate::error::Result;
use crate::geo::positions::{read_csv, read_headings};
use crate::geo::projection::Projection;
use crate::map::footprints::Footprints;
use crate::scan::lidar::{process, read_bin, read_labels};
use serde::Serialize;
use std::collections::HashMap;
use std::path::Path;

/// The bins seen so far.
#[derive(Debug, Clone, Default)]
pub struct BinAgreement {
    scans: usize,
    bins: usize,
    map_only: usize,
    scan_only: usize,
    /// |scan - map| of every bin with a building on both sides, m.
    diffs: Vec<f32>,
}

/// What [`BinAgreement`] measured: counts, and shares of all bins (`both`, `map_only`,
/// `scan_only`) or of the bins with both (`within_1m`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Agreement {
    pub scans: usize,
    pub bins: usize,
    pub both: f64,
    pub median_m: f64,
    pub within_1m: f64,
    pub map_only: f64,
    pub scan_only: f64,
}

impl BinAgreement {
    /// Add one scan: its descriptor `scan` (sensor bins) and the map's rays at its pose, whose
    /// sensor bin j looks along map azimuth j + `turn_deg`.
    pub fn add(&mut self, scan: &[f32], map: &[f32; BUILDING_RAYS], turn_deg: i64) {
        self.scans += 1;
        for (j, &s) in scan.iter().enumerate() {
            let m = map[(j as i64 + turn_deg).rem_euclid(BUILDING_RAYS as i64) as usize];
            self.bins += 1;
            match (s != EMPTY, m != EMPTY) {
                (true, true) => self.diffs.push((s - m).abs()),
                (false, true) => self.map_only += 1,
                (true, false) => self.scan_only += 1,
                (false, false) => {}
            }
        }
    }

    pub fn summary(&self) -> Agreement {
        let mut d = self.diffs.clone();
        d.sort_by(f32::total_cmp);
        let share = |n: usize| n as f64 / self.bins.max(1) as f64;
        Agreement {
            scans: self.scans,
            bins: self.bins,
            both: share(d.len()),
            median_m: d.get(d.len() / 2).map_or(f64::NAN, |v| *v as f64),
            within_1m: d.iter().filter(|&&v| v <= 1.0).count() as f64 / d.len().max(1) as f64,
            map_only: share(self.map_only),
            scan_only: share(self.scan_only),
        }
    }
}

impl std::fmt::Display for Agreement {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(
            f,
            "{} scans, {} bins: {:.1} % with a building on both sides (median difference {:.2} m, {:.1} % within 1 m), \
             {:.1} % on the map only, {:.1} % in the scan only",
            self.scans,
            self.bins,
            100.0 * self.both,
            self.median_m,
            100.0 * self.within_1m,
            100.0 * self.map_only,
            100.0 * self.scan_only
        )
    }
}

/// The agreement of the labelled scans of sequence `seq` under `dir` (KITTI layout:
/// `velodyne/`, `labels/`, and the trajectory `kitti_SEQ.csv` with its yaw) with the
/// `footprints` (in the frame of `proj`).
pub fn drive_agreement(footprints: &Footprints, proj: &Projection, dir: &Path, seq: &str) -> Result<Agreement> {
    let traj = dir.join(format!("kitti_{seq}.csv"));
    let positions = read_csv(&traj, seq, false)?;
    let headings: HashMap<i32, f64> = read_headings(&traj)?.into_iter().collect();
    let mut acc = BinAgreement::default();
    for p in &positions {
        let bin = dir.join(format!("velodyne/{:06}.bin", p.frame));
        let lab = dir.join(format!("labels/{:06}.label", p.frame));
        let points = read_bin(&bin)?;
        let raw = read_labels(&lab, points.len())?;
        let scan = process(&points, Some((&raw, &lab)), Default::default())?;
        let d = lidar(scan.features.iter().zip(&scan.labels).map(|(f, &l)| (f[6], f[7], l)));
        let at = proj
            .project(p.lat, p.lon)
            .map_err(|e| crate::error::Error::Invalid { path: traj.clone(), msg: format!("frame {}: {e}", p.frame) })?;
        let rays = footprints.rays(at);
        let heading = headings.get(&p.frame).copied().unwrap_or(0.0);
        acc.add(&d, &rays, heading.to_degrees().round() as i64);
    }
    Ok(acc.summary())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_are_counted_on_each_side_and_turned_by_the_heading() {
        let mut map = [EMPTY; BUILDING_RAYS];
        map[90] = 10.0; // a building due north at 10 m
        map[91] = 20.0;
        map[180] = 5.0; // one west the scan misses
        let mut scan = vec![EMPTY; BUILDING_RAYS];
        // heading north: sensor bin 0 (ahead) looks along map azimuth 90
        scan[0] = 10.5;
        scan[1] = 22.0;
        scan[45] = 7.0; // a building the map lacks
        let mut acc = BinAgreement::default();
        acc.add(&scan, &map, 90);
        let a = acc.summary();
        assert_eq!((a.scans, a.bins), (1, 360));
        assert!((a.both - 2.0 / 360.0).abs() < 1e-12 && (a.map_only - 1.0 / 360.0).abs() < 1e-12);
        assert!((a.scan_only - 1.0 / 360.0).abs() < 1e-12);
        // differences 0.5 and 2.0: the upper median, half within 1 m
        assert_eq!((a.median_m, a.within_1m), (2.0, 0.5));
        // the wrong heading sees other bins
        let mut wrong = BinAgreement::default();
        wrong.add(&scan, &map, 0);
        assert_eq!(wrong.summary().both, 0.0);
    }
}
