//! Positions from KITTI poses, OXTS folders and CSVs.

use crate::util::{sample, scratch, shared};
use opal::geo::positions::{read_csv, read_kitti_poses, read_oxts, Anchor};

/// KITTI calib.txt of odometry seq 00-02 (the `Tr` line is from the KITTI devkit, as quoted in
/// `../shared/data/real/README.md`).
pub const CALIB_00: &str = "P0: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 0.000000000000e+00 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00\n\
Tr: 4.276802385584e-04 -9.999672484946e-01 -8.084491683471e-03 -1.198459927713e-02 -7.210626507497e-03 8.081198471645e-03 -9.999413164504e-01 -5.403984729748e-02 9.999738645903e-01 4.859485810390e-04 -7.206933692422e-03 -2.921968648686e-01\n";

#[test]
fn kitti_00_gt_poses_anchored_at_frame_0_reproduce_the_trajectory() {
    let dir = scratch("kitti-poses");
    let calib = dir.join("calib.txt");
    std::fs::write(&calib, CALIB_00).unwrap();
    let csv = shared("opal-reference/kitti_trajectories/kitti_00.csv");
    let anchor = Anchor::parse(csv.to_str().unwrap()).unwrap();
    let got = read_kitti_poses(&shared("real/kitti_odometry/poses/00.txt"), &calib, &anchor, "00").unwrap();
    let want = read_csv(&csv, "00", false).unwrap();
    assert_eq!(got.len(), 4541);
    assert_eq!(got.len(), want.len());
    let mut worst = 0.0f64;
    for (g, w) in got.iter().zip(&want) {
        assert_eq!(g.frame, w.frame);
        worst = worst.max((g.lat - w.lat).abs()).max((g.lon - w.lon).abs());
    }
    eprintln!("KITTI 00 GT poses vs trajectory: max |dlat|, |dlon| = {worst:.2e} deg");
    assert!(worst < 1e-7, "{worst}");
}

#[test]
fn csv_forms_and_skip_first_row() {
    let dir = scratch("csv-forms");
    let plain = dir.join("db_07.csv");
    std::fs::write(&plain, "48.98,8.39\n48.99,8.40\n49.00,8.41\n").unwrap();
    let p = read_csv(&plain, "07", false).unwrap();
    assert_eq!((p.len(), p[0].frame, p[2].frame, p[1].lat), (3, 0, 2, 48.99));
    let s = read_csv(&plain, "07", true).unwrap();
    assert_eq!((s.len(), s[0].lat), (2, 48.99));
    let header = dir.join("h.csv");
    std::fs::write(&header, "lat,lon,extra\n48.98,8.39,x\n").unwrap();
    assert_eq!(read_csv(&header, "s", false).unwrap()[0].lon, 8.39);
    let en = dir.join("en.csv");
    std::fs::write(&en, "frame,east,north\n5,150.25,-20.75\n").unwrap();
    let q = read_csv(&en, "s", false).unwrap();
    assert_eq!((q[0].frame, q[0].east_north), (5, Some([150.25, -20.75])));
}

#[test]
fn a_byte_order_mark_hides_no_column() {
    // the KITTI 00 trajectory saved with a UTF-8 BOM (as some editors do): the same frames and
    // headings as without it (the BOM once hid `frame`: frames renumbered, headings lost)
    let dir = scratch("csv-bom");
    let csv = sample("kitti/kitti_00.csv");
    let bom = dir.join("kitti_00.csv");
    std::fs::write(&bom, [&b"\xef\xbb\xbf"[..], &std::fs::read(&csv).unwrap()].concat()).unwrap();
    assert_eq!(read_csv(&bom, "00", false).unwrap(), read_csv(&csv, "00", false).unwrap());
    let headings = opal::geo::positions::read_headings(&bom).unwrap();
    assert!(!headings.is_empty());
    assert_eq!(headings, opal::geo::positions::read_headings(&csv).unwrap());
    // a header that names no known column is an error, with or without a BOM
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "\u{feff}x,y\n48.98,8.39\n").unwrap();
    let e = read_csv(&bad, "s", false).unwrap_err().to_string();
    assert!(e.contains("bad.csv:1") && e.contains("names neither lat,lon nor east,north"), "{e}");
}

#[test]
fn a_short_or_impossible_anchor_row_is_an_error() {
    let dir = scratch("anchor-bad");
    let short = dir.join("short.csv");
    std::fs::write(&short, "frame,lat_deg,lon_deg,alt_m,yaw_velo_rad\n0,48.98,8.39\n").unwrap();
    let e = Anchor::parse(short.to_str().unwrap()).unwrap_err().to_string();
    assert!(e.contains("short.csv:2") && e.contains("3 values, the header names 5 columns"), "{e}");
    let far = dir.join("far.csv");
    std::fs::write(&far, "frame,lat_deg,lon_deg,alt_m,yaw_velo_rad\n0,148.98,8.39,0,0\n").unwrap();
    let e = Anchor::parse(far.to_str().unwrap()).unwrap_err().to_string();
    assert!(e.contains("far.csv:2") && e.contains("not a latitude/longitude"), "{e}");
    let inf = dir.join("inf.csv");
    std::fs::write(&inf, "frame,lat_deg,lon_deg,alt_m,yaw_velo_rad\n0,48.98,8.39,inf,0\n").unwrap();
    let e = Anchor::parse(inf.to_str().unwrap()).unwrap_err().to_string();
    assert!(e.contains("inf.csv:2") && e.contains("\"inf\" is not a finite number"), "{e}");
    for spec in ["95,8,0,0", "48,8,NaN,0", "48,inf,0,0"] {
        let e = Anchor::parse(spec).unwrap_err().to_string();
        assert!(e.contains("not a finite latitude"), "{spec}: {e}");
    }
}

#[test]
fn oxts_gives_the_velodyne_origin() {
    let dir = scratch("oxts");
    std::fs::create_dir_all(dir.join("oxts/data")).unwrap();
    // heading north (yaw = pi/2), Velodyne 1 m ahead of the IMU along x, so 1 m north of it
    for (f, lat) in [(0, 49.0), (1, 49.0001)] {
        let rec = format!("{lat} 8.4 0.0 0 0 {} {}\n", std::f64::consts::FRAC_PI_2, ["0"; 24].join(" "));
        std::fs::write(dir.join(format!("oxts/data/{f:010}.txt")), rec).unwrap();
    }
    let calib = dir.join("calib_imu_to_velo.txt");
    std::fs::write(&calib, "calib_time: x\nR: 1 0 0 0 1 0 0 0 1\nT: -1 0 0\n").unwrap();
    let p = read_oxts(&dir.join("oxts"), &calib, "raw").unwrap();
    assert_eq!((p.len(), p[1].frame), (2, 1));
    let proj = opal::geo::projection::Projection::new(49.0, 8.4);
    let [e, n] = proj.project(p[0].lat, p[0].lon).unwrap();
    assert!(e.abs() < 1e-6 && (n - 1.0).abs() < 1e-6, "{e} {n}");
}
