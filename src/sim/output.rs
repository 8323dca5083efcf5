//! The files of a simulated sequence ([`super::layout`]), so `opal-build tiles` and `shards`
//! take it unchanged: scans (float32 x, y, z, intensity), labels (uint32: SemanticKITTI raw
//! label | instance << 16), the trajectory CSV (`frame,lat_deg,lon_deg,alt_m,yaw_velo_rad`);
//! in KITTI's layout `poses.txt` (camera-0 poses relative to frame 0) with the `calib.txt`
//! whose `Tr` turns the Velodyne frame into the camera's; in KITTI-360's an OXTS record per
//! frame, `calib_imu_to_velo.txt` and `poses.txt` (the IMU's poses). Every file is written
//! atomically.

use super::layout::SeqFiles;
use super::scan::{Pose, SimScan};
use super::terrain::tilt_of;
use crate::error::Result;
use crate::geo::positions::Pose as RigidPose;
use crate::geo::projection::Projection;
use crate::util::output::write_atomic;
use std::io::Write;

/// KITTI's `Tr` (Velodyne -> camera 0) as an exact axis change: camera x = -Velodyne y,
/// camera y = -Velodyne z, camera z = Velodyne x (the real calibration adds a small offset and
/// tilt, which a simulated sensor does not have).
pub const TR: [[f64; 4]; 3] = [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]];

/// KITTI raw's `calib_imu_to_velo.txt` translation (`x_velo = x_imu + T`, the rotation left
/// out): the IMU of a simulated KITTI-360 drive sits where KITTI's does, 0.81 m behind and 0.80 m
/// below the Velodyne.
pub const IMU_TO_VELO_T: [f64; 3] = [-0.8086759, 0.3195559, -0.7997231];

/// Write one scan and its labels where `files` puts frame `frame`.
pub fn write_scan(files: &SeqFiles, frame: usize, scan: &SimScan) -> Result<()> {
    let (bin, label) = (files.scan(frame), files.label(frame));
    for d in [bin.parent(), label.parent()].into_iter().flatten() {
        std::fs::create_dir_all(d).map_err(|e| crate::Error::io(d, e))?;
    }
    write_atomic(&bin, |w| scan.points.iter().flatten().try_for_each(|v| w.write_all(&v.to_le_bytes())))?;
    write_atomic(&label, |w| scan.labels.iter().try_for_each(|v| w.write_all(&v.to_le_bytes())))
}

/// The rows of a 3x4 matrix as KITTI writes them (12 numbers, row-major, `%e`).
fn row_3x4(m: &[[f64; 4]; 3]) -> String {
    m.iter().flatten().map(|v| format!("{v:e}")).collect::<Vec<_>>().join(" ")
}

/// `calib.txt` with the `Tr` line ([`TR`]).
pub fn calib_txt() -> String {
    format!("Tr: {}\n", row_3x4(&TR))
}

/// `poses.txt`: per frame the camera-0 pose relative to frame 0, `Tr V0^-1 Vi Tr^-1`, where `Vi`
/// is the Velodyne's pose in the local frame (a turn `heading` about the vertical, the tilt
/// onto the ground, then `position`).
pub fn poses_txt(poses: &[Pose]) -> String {
    let tr = RigidPose::from_3x4(TR.as_flattened());
    let velo = |p: &Pose| RigidPose { r: velo_rotation(p).r, t: p.position };
    let v0_inv = poses.first().map(|p| velo(p).inverse());
    let mut out = String::new();
    for p in poses {
        let cam = tr.then(&v0_inv.expect("a first pose").then(&velo(p))).then(&tr.inverse());
        let m = [0, 1, 2].map(|i| [cam.r[i][0], cam.r[i][1], cam.r[i][2], cam.t[i]]);
        out += &row_3x4(&m);
        out.push('\n');
    }
    out
}

/// The rotation of the Velodyne of `p` in the local frame: the tilt onto the ground after the
/// turn `heading` about the vertical.
fn velo_rotation(p: &Pose) -> RigidPose {
    RigidPose { r: tilt_of(p.tilt[0], p.tilt[1]), t: [0.0; 3] }.then(&RigidPose::from_rpy(0.0, 0.0, p.heading))
}

/// The IMU's pose of `p`, in the local frame ([`IMU_TO_VELO_T`]: turned as the Velodyne).
fn imu_pose(p: &Pose) -> RigidPose {
    let r = velo_rotation(p);
    let offset = r.then(&RigidPose { r: RigidPose::IDENTITY.r, t: IMU_TO_VELO_T }).t;
    RigidPose { r: r.r, t: [0, 1, 2].map(|i| p.position[i] + offset[i]) }
}

/// `calib_imu_to_velo.txt` (KITTI raw's format) of [`IMU_TO_VELO_T`].
pub fn imu_to_velo_txt() -> String {
    let t = IMU_TO_VELO_T.map(|v| format!("{v:e}")).join(" ");
    format!("R: 1 0 0 0 1 0 0 0 1\nT: {t}\n")
}

/// The OXTS record of `p` (30 numbers, as KITTI writes them): the IMU's latitude, longitude,
/// altitude, roll, pitch and yaw; velocities, accelerations and the fix's quality are 0.
pub fn oxts_txt(p: &Pose, proj: &Projection) -> String {
    let imu = imu_pose(p);
    let (lat, lon, alt) = proj.unproject3(imu.t[0], imu.t[1], imu.t[2]);
    let (roll, pitch, yaw) = imu.to_rpy();
    let mut v = vec![format!("{lat:.12}"), format!("{lon:.12}"), format!("{alt:.6}")];
    v.extend([roll, pitch, yaw].map(|a| format!("{a:.12}")));
    v.extend(std::iter::repeat_n("0".to_string(), 24));
    v.join(" ") + "\n"
}

/// KITTI-360's `poses.txt`: per frame its number and the IMU's pose as a 3x4 matrix, in the
/// region's local East-North-Up frame (KITTI-360's own world frame is a Mercator one).
pub fn imu_poses_txt(poses: &[Pose]) -> String {
    let mut out = String::new();
    for (i, p) in poses.iter().enumerate() {
        let m = imu_pose(p);
        let m = [0, 1, 2].map(|r| [m.r[r][0], m.r[r][1], m.r[r][2], m.t[r]]);
        out += &format!("{i} {}\n", row_3x4(&m));
    }
    out
}

/// The trajectory CSV of the poses: WGS84 position of the sensor (its height as `alt_m`) and the
/// heading of its x axis, counter-clockwise from East (the local frame's x).
pub fn trajectory_csv(poses: &[Pose], proj: &Projection) -> String {
    let mut out = String::from("frame,lat_deg,lon_deg,alt_m,yaw_velo_rad\n");
    for (i, p) in poses.iter().enumerate() {
        let (lat, lon, alt) = proj.unproject3(p.position[0], p.position[1], p.position[2]);
        out += &format!("{i},{lat:.10},{lon:.10},{alt:.4},{:.9}\n", p.heading);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::positions::{self, Anchor};
    use crate::shards::Layout;

    #[test]
    fn poses_calib_and_trajectory_reproduce_the_drive_through_the_project_readers() {
        let dir = std::env::temp_dir().join(format!("opal-sim-output-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let proj = Projection::new(49.0113, 8.4231);
        // a drive of 300 m: along East, a turn, and North-West
        let poses: Vec<Pose> = (0..31)
            .map(|i| {
                let (x, y, h) = if i <= 15 {
                    (10.0 * i as f64 - 120.0, 5.0, 0.0)
                } else {
                    (30.0 - 7.0 * (i - 15) as f64, 5.0 + 7.0 * (i - 15) as f64, 2.356)
                };
                Pose::level([x, y, 1.73], h)
            })
            .collect();
        let (p, c, t) = (dir.join("poses.txt"), dir.join("calib.txt"), dir.join("kitti_90.csv"));
        std::fs::write(&p, poses_txt(&poses)).unwrap();
        std::fs::write(&c, calib_txt()).unwrap();
        std::fs::write(&t, trajectory_csv(&poses, &proj)).unwrap();
        // the trajectory CSV gives the positions and headings back
        let traj = positions::read_csv(&t, "90", false).unwrap();
        let heads = positions::read_headings(&t).unwrap();
        assert_eq!((traj.len(), heads.len()), (31, 31));
        for ((q, h), want) in traj.iter().zip(&heads).zip(&poses) {
            let en = proj.project(q.lat, q.lon).unwrap();
            assert!((en[0] - want.position[0]).abs() < 1e-4 && (en[1] - want.position[1]).abs() < 1e-4);
            assert!((h.1 - want.heading).abs() < 1e-8);
        }
        // the KITTI poses with the frame-0 anchor give the same positions, within the curvature
        // between the anchor's ENU frame and the region's (millimetres over 300 m)
        let anchor = Anchor::parse(t.to_str().unwrap()).unwrap();
        let kitti = positions::read_kitti_poses(&p, &c, &anchor, "90").unwrap();
        for (k, q) in kitti.iter().zip(&traj) {
            let (a, b) = (proj.project(k.lat, k.lon).unwrap(), proj.project(q.lat, q.lon).unwrap());
            assert!((a[0] - b[0]).hypot(a[1] - b[1]) < 0.01, "frame {}: {a:?} vs {b:?}", k.frame);
        }
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn scans_are_written_as_kitti_reads_them() {
        let dir = std::env::temp_dir().join(format!("opal-sim-scan-{}", std::process::id()));
        let scan =
            SimScan { points: vec![[1.0, -2.0, 0.5, 0.0], [30.25, 4.0, -1.7, 0.0]], labels: vec![40, 10 | 7 << 16] };
        for (layout, bin, label) in [
            (Layout::Kitti, "sequences/05/velodyne/000012.bin", "sequences/05/labels/000012.label"),
            (Layout::Kitti360, "data_3d_raw/05/velodyne_points/data/0000000012.bin", "labels/05/0000000012.label"),
        ] {
            write_scan(&SeqFiles::new(&dir, layout, "05"), 12, &scan).unwrap();
            let pts = crate::scan::lidar::read_bin(&dir.join(bin)).unwrap();
            assert_eq!(pts, scan.points);
            let raw = crate::scan::lidar::read_labels(&dir.join(label), 2).unwrap();
            assert_eq!(raw, vec![40, 10], "the semantic id is the low 16 bits");
            // where `shards` finds them
            let labels = crate::shards::Labels::Folder("labels".into());
            let found = crate::shards::find_scans(&dir, layout, "05", &labels).unwrap();
            assert_eq!((found.frames[0].1.clone(), found.labels.unwrap()[0].clone()), (dir.join(bin), dir.join(label)));
        }
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn oxts_records_give_the_velodyne_positions_back_through_the_project_reader() {
        let dir = std::env::temp_dir().join(format!("opal-sim-oxts-{}", std::process::id()));
        let files = SeqFiles::new(&dir, Layout::Kitti360, "05");
        let proj = Projection::new(49.0113, 8.4231);
        // level, turned, and on a slope (tilted 6 % along one axis and 3 % across)
        let poses = [
            Pose::level([10.0, -4.0, 1.73], 0.0),
            Pose::level([35.0, 12.0, 2.1], 2.4),
            Pose { position: [-80.0, 40.0, 5.0], heading: -1.1, tilt: [0.06, -0.03] },
        ];
        std::fs::create_dir_all(files.oxts(0).parent().unwrap()).unwrap();
        std::fs::create_dir_all(&files.calibration).unwrap();
        for (i, p) in poses.iter().enumerate() {
            std::fs::write(files.oxts(i), oxts_txt(p, &proj)).unwrap();
        }
        let calib = files.calibration.join("calib_imu_to_velo.txt");
        std::fs::write(&calib, imu_to_velo_txt()).unwrap();
        let got = crate::geo::positions::read_oxts(&dir.join("data_poses/05/oxts"), &calib, "05").unwrap();
        assert_eq!(got.len(), 3);
        for (g, p) in got.iter().zip(&poses) {
            let en = proj.project(g.lat, g.lon).unwrap();
            let d = (en[0] - p.position[0]).hypot(en[1] - p.position[1]);
            assert!(d < 1e-3, "frame {}: {d} m off", g.frame);
        }
        // the IMU lies where KITTI's does: 0.81 m behind the Velodyne along its heading
        let imu = imu_pose(&poses[1]);
        let back = [imu.t[0] - poses[1].position[0], imu.t[1] - poses[1].position[1]];
        let along = back[0] * poses[1].heading.cos() + back[1] * poses[1].heading.sin();
        assert!((along - IMU_TO_VELO_T[0]).abs() < 1e-9, "{along}");
        let _ = std::fs::remove_dir_all(dir);
    }
}
