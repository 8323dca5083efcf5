//! LiDAR pre-processing against the reference loader's outputs: the synthetic-scan fixtures and
//! the real KITTI seq 00 frame-0 inputs of the model-parity set.

use crate::util::{read_le, safetensor, shared};
use opal::scan::lidar::{process, read_bin, read_labels, vis_mask, Options};

#[test]
fn synthetic_scan_matches_the_reference_loader() {
    let dir = shared("opal-reference/fixtures");
    let pts = read_bin(&dir.join("lidar_synthetic_points.bin")).unwrap();
    assert_eq!(pts.len(), 5000);
    let p = process(&pts, None, Options::default()).unwrap();
    let kept = read_le(&dir.join("lidar_synthetic_kept_index.bin"), i32::from_le_bytes);
    assert_eq!(p.kept, kept.iter().map(|&k| k as u32).collect::<Vec<_>>(), "kept indices");
    let grid = read_le(&dir.join("lidar_synthetic_grid_ind.bin"), i32::from_le_bytes);
    let ours: Vec<i32> = p.grid.iter().flatten().copied().collect();
    assert_eq!(ours, grid, "grid indices");
    let fea = read_le(&dir.join("lidar_synthetic_features.bin"), f64::from_le_bytes);
    // the loader's float64 features, cast to float32 as the model takes them
    let phi_differ = same_features(&p.features, &fea.iter().map(|&v| v as f32).collect::<Vec<_>>());
    eprintln!(
        "synthetic scan: {} kept points, φ differs from the loader's at {phi_differ:?} (points, ulps)",
        p.kept.len()
    );
    let mask = std::fs::read(dir.join("lidar_synthetic_vis_mask.bin")).unwrap();
    let ours: Vec<u8> = vis_mask(&p.vis_max_range).iter().map(|&b| b as u8).collect();
    assert_eq!(ours, mask, "visibility mask");
}

/// Assert that float32 features equal the reference's bit for bit, but for φ (features 1 and 4):
/// the reference's numpy float32 arctan2 is not correctly rounded (ours is, see
/// `opal::scan::lidar::atan2f`), so those are held to the 1e-6. Returns the number of points
/// whose φ differs and the largest difference in ulps of φ.
fn same_features(ours: &[[f32; 8]], theirs: &[f32]) -> (usize, i32) {
    assert_eq!(ours.len() * 8, theirs.len(), "feature count");
    let (mut differ, mut ulps) = (0, 0);
    for (i, (a, b)) in ours.iter().zip(theirs.chunks_exact(8)).enumerate() {
        for k in [0, 2, 3, 5, 6, 7] {
            assert_eq!(a[k].to_bits(), b[k].to_bits(), "point {i}, feature {k}: {} vs {}", a[k], b[k]);
        }
        for k in [1, 4] {
            assert!((a[k] - b[k]).abs() <= 1e-6, "point {i}, feature {k}: {} vs {}", a[k], b[k]);
        }
        differ += (a[4] != b[4]) as usize;
        ulps = ulps.max((a[4].to_bits() as i32 - b[4].to_bits() as i32).abs());
    }
    (differ, ulps)
}

#[test]
fn real_scan_matches_the_model_parity_inputs() {
    let scan = shared("real/kitti_odometry/seq00/velodyne/000000.bin");
    let label = shared("real/kitti_odometry/seq00/labels/000000.label");
    let pts = read_bin(&scan).unwrap();
    let raw = read_labels(&label, pts.len()).unwrap();
    let p = process(&pts, Some((&raw, &label)), Options::default()).unwrap();
    let inputs = shared("opal-reference/model_parity/inputs.safetensors");
    let (_, shape, grid) = safetensor(&inputs, "scan000000.grid_ind");
    assert_eq!(shape, vec![p.kept.len(), 2], "kept points");
    let grid: Vec<i32> = grid.chunks_exact(4).map(|c| i32::from_le_bytes(c.try_into().unwrap())).collect();
    let ours: Vec<i32> = p.grid.iter().flat_map(|g| [g[0], g[1]]).collect();
    assert_eq!(ours, grid, "grid indices");
    let (_, _, fea) = safetensor(&inputs, "scan000000.features");
    let fea: Vec<f32> = fea.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
    let phi_differ = same_features(&p.features, &fea);
    eprintln!(
        "real scan 0: {} kept points, φ differs from the reference's at {phi_differ:?} (points, ulps)",
        p.kept.len()
    );
    let (_, _, labels) = safetensor(&inputs, "scan000000.labels");
    assert_eq!(p.labels, labels, "labels");
    let (_, _, vis) = safetensor(&inputs, "scan000000.vis_mask");
    let vis: Vec<f32> = vis.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
    let ours: Vec<f32> = vis_mask(&p.vis_max_range).iter().map(|&b| if b { 1.0f32 / 50.0 } else { 0.0 }).collect();
    assert_eq!(ours, vis, "visibility mask / 50");
}

#[test]
fn bad_scans_are_errors_naming_the_file_and_point() {
    let dir = crate::util::scratch("bad-scans");
    let odd = dir.join("odd.bin");
    std::fs::write(&odd, [0u8; 20]).unwrap();
    let e = read_bin(&odd).unwrap_err().to_string();
    assert!(e.contains("odd.bin") && e.contains("16-byte"), "{e}");
    let pts = vec![[1.0f32, 1.0, 0.0, 0.0]; 3];
    let lab = dir.join("short.label");
    std::fs::write(&lab, [0u8; 8]).unwrap();
    let e = read_labels(&lab, 3).unwrap_err().to_string();
    assert!(e.contains("short.label") && e.contains("3 points"), "{e}");
    let bad = dir.join("bad.label");
    let e = process(&pts, Some((&[40, 7, 40], &bad)), Options::default()).unwrap_err().to_string();
    assert!(e.contains("bad.label") && e.contains("point 1") && e.contains("semantic id 7"), "{e}");
    // non-finite points are dropped and counted; moving objects dropped on request
    let pts = vec![[f32::NAN, 1.0, 0.0, 0.0], [5.0, 0.0, 0.0, 0.0], [6.0, 0.0, 0.0, 0.0]];
    let p = process(&pts, Some((&[0, 252, 40], &bad)), Options { drop_moving: true }).unwrap();
    assert_eq!((p.non_finite, p.moving, p.kept.clone()), (1, 1, vec![2]));
}
