//! LiDAR scans and their pre-processing, exactly as the reference loader
//! (`kitti_dataloader.py`, spec §6.2): the range filter, polar coordinates, grid indices,
//! the 8 per-point features, the learning-map labels and the visibility mask.
//!
//! The reference mixes float32 and float64; so does this port, step for step: ρ, φ and the
//! filter are float32 (numpy on float32 points), grid indices and features float64.

use crate::consts::{
    LIDAR_GRID, LIDAR_KEEP_ABS_Z, LIDAR_KEEP_RANGE, LIDAR_MAX_BOUND, LIDAR_MIN_BOUND, VIS_MAX_RANGE, VIS_MIN_RANGE,
    VIS_RINGS, VIS_SECTORS,
};
use crate::error::{Error, Result};
use crate::semantic::{learning_class, MOVING};
use std::path::Path;

/// Read a KITTI `.bin` scan: float32 x, y, z, reflectance per point, little endian.
pub fn read_bin(path: &Path) -> Result<Vec<[f32; 4]>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if bytes.len() % 16 != 0 {
        return Err(Error::Invalid {
            path: path.into(),
            msg: format!("{} bytes is not a whole number of 16-byte points (x, y, z, reflectance)", bytes.len()),
        });
    }
    Ok(bytes
        .chunks_exact(16)
        .map(|p| std::array::from_fn(|k| f32::from_le_bytes(p[4 * k..4 * k + 4].try_into().unwrap())))
        .collect())
}

/// Read a SemanticKITTI `.label` file (uint32 per point) for a scan of `points` points; returns
/// the raw semantic ids (`label & 0xFFFF`).
pub fn read_labels(path: &Path, points: usize) -> Result<Vec<u16>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if bytes.len() % 4 != 0 || bytes.len() / 4 != points {
        return Err(Error::Invalid {
            path: path.into(),
            msg: format!("{} bytes holds {} labels, the scan has {points} points", bytes.len(), bytes.len() / 4),
        });
    }
    Ok(bytes.chunks_exact(4).map(|b| (u32::from_le_bytes(b.try_into().unwrap()) & 0xFFFF) as u16).collect())
}

/// Options of the pre-processing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Options {
    /// Drop the moving-object classes (raw ids 252-259) before anything else ("w/o moving
    /// objects"). Needs labels.
    pub drop_moving: bool,
}

/// A pre-processed scan: the kept points in input order.
#[derive(Debug, Clone, PartialEq)]
pub struct Processed {
    /// Indices of the kept points in the input scan.
    pub kept: Vec<u32>,
    /// `(ρ, φ, z)` grid indices (`grid_ind`, int32).
    pub grid: Vec<[i32; 3]>,
    /// `[ρ − c_ρ, φ − c_φ, z − c_z, ρ, φ, z, x, y]` (float64 as the loader computes them).
    pub features: Vec<[f64; 8]>,
    /// Training classes 0..19 (all 0 without labels).
    pub labels: Vec<u8>,
    /// The visibility mask's data: max ρ per 2π/360 sector over points with 3 <= ρ <= 50, 0 when
    /// empty. Ring i is visible iff `linspace(3, 50, 480)[i] <= vis_max_range[sector]` (float64).
    pub vis_max_range: [f32; VIS_SECTORS],
    /// Points dropped because x, y or z is not finite.
    pub non_finite: usize,
    /// Points dropped as moving objects.
    pub moving: usize,
}

/// `intervals = (max_bound − min_bound) / (grid_size − 1)`.
pub fn intervals() -> [f64; 3] {
    std::array::from_fn(|k| (LIDAR_MAX_BOUND[k] - LIDAR_MIN_BOUND[k]) / (LIDAR_GRID[k] - 1) as f64)
}

/// Pre-process one scan. `labels` are raw semantic ids (from [`read_labels`]); `label_file`
/// names them in errors. Without labels every label is 0.
pub fn process(points: &[[f32; 4]], labels: Option<(&[u16], &Path)>, opts: Options) -> Result<Processed> {
    let iv = intervals();
    let (lo, hi) = (LIDAR_MIN_BOUND, LIDAR_MAX_BOUND);
    let n = points.len();
    let mut out = Processed {
        kept: Vec::with_capacity(n),
        grid: Vec::with_capacity(n),
        features: Vec::with_capacity(n),
        labels: Vec::with_capacity(n),
        vis_max_range: [0.0; VIS_SECTORS],
        non_finite: 0,
        moving: 0,
    };
    for (i, p) in points.iter().enumerate() {
        let [x, y, z, _] = *p;
        if !(x.is_finite() && y.is_finite() && z.is_finite()) {
            out.non_finite += 1;
            continue;
        }
        let raw = labels.map(|(l, _)| l[i]);
        if opts.drop_moving && raw.is_some_and(|r| MOVING.contains(&r)) {
            out.moving += 1;
            continue;
        }
        let rho = (x * x + y * y).sqrt();
        if !(rho < LIDAR_KEEP_RANGE && z.abs() < LIDAR_KEEP_ABS_Z) {
            continue;
        }
        let label = match (raw, labels) {
            (Some(r), Some((_, path))) => learning_class(r).ok_or_else(|| Error::Invalid {
                path: path.into(),
                msg: format!("point {i}: semantic id {r} is not in the SemanticKITTI learning_map"),
            })?,
            _ => 0,
        };
        let phi = y.atan2(x);
        let pol = [rho as f64, phi as f64, z as f64];
        // `clamp(v) - lo >= 0`, so truncation is the reference's floor (and needs no libm call)
        let g: [i32; 3] = std::array::from_fn(|k| ((pol[k].clamp(lo[k], hi[k]) - lo[k]) / iv[k]) as i32);
        let c: [f64; 3] = std::array::from_fn(|k| (g[k] as f32 + 0.5) as f64 * iv[k] + lo[k]);
        out.kept.push(i as u32);
        out.grid.push(g);
        out.features.push([pol[0] - c[0], pol[1] - c[1], pol[2] - c[2], pol[0], pol[1], pol[2], x as f64, y as f64]);
        out.labels.push(label);
        add_to_vis(&mut out.vis_max_range, rho, phi);
    }
    Ok(out)
}

/// Count one point (ρ, φ in float32) into the max range per 2π/360 sector: only points with
/// 3 <= ρ <= 50, sector `clip(int((φ + π) / (2π/360)), 0, 359)`, in float32 as the loader.
pub fn add_to_vis(max_range: &mut [f32; VIS_SECTORS], rho: f32, phi: f32) {
    if rho >= VIS_MIN_RANGE as f32 && rho <= VIS_MAX_RANGE as f32 {
        let pi = std::f64::consts::PI as f32;
        let step = (2.0 * std::f64::consts::PI / VIS_SECTORS as f64) as f32;
        let s = (((phi + pi) / step) as i64).clamp(0, VIS_SECTORS as i64 - 1) as usize;
        max_range[s] = max_range[s].max(rho);
    }
}

/// `linspace(3, 50, 480)`: the visibility mask's ring radii, as numpy computes them.
pub fn vis_rings() -> [f64; VIS_RINGS] {
    let step = (VIS_MAX_RANGE - VIS_MIN_RANGE) / (VIS_RINGS - 1) as f64;
    let mut r: [f64; VIS_RINGS] = std::array::from_fn(|i| i as f64 * step + VIS_MIN_RANGE);
    r[VIS_RINGS - 1] = VIS_MAX_RANGE;
    r
}

/// The LiDAR visibility mask `[480 rings, 360 sectors]`, row-major: ring i of sector s is
/// visible iff `rings[i] <= max_range[s]`.
pub fn vis_mask(max_range: &[f32; VIS_SECTORS]) -> Vec<bool> {
    let rings = vis_rings();
    let mut m = vec![false; VIS_RINGS * VIS_SECTORS];
    for (i, r) in rings.iter().enumerate() {
        for (s, &mr) in max_range.iter().enumerate() {
            m[i * VIS_SECTORS + s] = *r <= mr as f64;
        }
    }
    m
}
