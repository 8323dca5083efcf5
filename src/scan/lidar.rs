//! LiDAR scans and their pre-processing, exactly as the reference loader
//! (`kitti_dataloader.py`, spec §6.2): the range filter, polar coordinates, grid indices,
//! the 8 per-point features, the learning-map labels and the visibility mask.
//!
//! The reference mixes float32 and float64; so does this port, step for step: ρ, φ and the
//! filter are float32 (numpy on float32 points), grid indices and features float64.

use crate::consts::{
    LIDAR_GRID, LIDAR_MAX_BOUND, LIDAR_MIN_BOUND, VIS_MAX_RANGE, VIS_MIN_RANGE, VIS_RINGS, VIS_SECTORS,
};
use crate::error::{Error, Result};
use crate::scan::semantic::{learning_class, MOVING};
use std::path::Path;

mod kernels;

/// Read a KITTI `.bin` scan: float32 x, y, z, reflectance per point, little endian.
pub fn read_bin(path: &Path) -> Result<Vec<[f32; 4]>> {
    use std::io::Read;
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = file.metadata().map_err(|e| Error::io(path, e))?.len() as usize;
    if !len.is_multiple_of(16) {
        return Err(Error::Invalid {
            path: path.into(),
            msg: format!("{len} bytes is not a whole number of 16-byte points (x, y, z, reflectance)"),
        });
    }
    let mut points = vec![[0f32; 4]; len / 16];
    // read straight into the points (a copy of the scan less, a tenth of the pre-processing)
    file.read_exact(bytemuck::cast_slice_mut(&mut points)).map_err(|e| Error::io(path, e))?;
    if cfg!(target_endian = "big") {
        for v in points.as_flattened_mut() {
            *v = f32::from_bits(u32::from_le(v.to_bits()));
        }
    }
    Ok(points)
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

/// A pre-processed scan: the kept points in input order (or by cell, [`Processed::sort_by_cell`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Processed {
    /// Indices of the kept points in the input scan.
    pub kept: Vec<u32>,
    /// `(ρ, φ, z)` grid indices (`grid_ind`, int32).
    pub grid: Vec<[i32; 3]>,
    /// `[ρ − c_ρ, φ − c_φ, z − c_z, ρ, φ, z, x, y]`, computed in float64 as the loader does and
    /// cast to float32 as the model takes them.
    pub features: Vec<[f32; 8]>,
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

/// Pre-process one scan. `labels` are raw semantic ids (from [`read_labels`]); `label_file`
/// names them in errors. Without labels every label is 0.
///
/// The points go through in blocks of `kernels::BLOCK`: every intermediate (the kept points'
/// coordinates, ρ, φ, the indices per axis) lives in buffers the size of a block, in the CPU's
/// cache, and only the results are written to memory (with two threads the pre-processing was
/// bound by memory traffic).
pub fn process(points: &[[f32; 4]], labels: Option<(&[u16], &Path)>, opts: Options) -> Result<Processed> {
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
    let mut b = kernels::Block::default();
    // four running maxima, so that neighbouring points (often of one sector) do not wait for
    // each other
    let mut max4 = [[0.0f32; VIS_SECTORS]; 4];
    for (first, block) in (0..).step_by(kernels::BLOCK).zip(points.chunks(kernels::BLOCK)) {
        // which points are kept (finite, not moving when asked, ρ < 50 and |z| < 3)
        let class = b.classify(block);
        if let (true, Some((raw, _))) = (opts.drop_moving, labels) {
            for (c, r) in class.iter_mut().zip(&raw[first..]) {
                if *c != kernels::NON_FINITE && MOVING.contains(r) {
                    *c = MOVING_CLASS;
                }
            }
        }
        out.non_finite += class.iter().filter(|&&c| c == kernels::NON_FINITE).count();
        out.moving += class.iter().filter(|&&c| c == MOVING_CLASS).count();
        let m = b.compact(block, first as u32);
        // the kernels write the results in place (zeros first: cheap, the lines stay in cache)
        let start = out.kept.len();
        out.kept.extend_from_slice(&b.kept[..m]);
        out.grid.resize(start + m, [0; 3]);
        out.features.resize(start + m, [0.0; 8]);
        b.polar(&mut out.grid[start..], &mut out.features[start..]);
        match labels {
            Some((raw, path)) => {
                let classes = b.kept[..m].iter().map(|&i| learning_class(raw[i as usize]));
                let start = out.labels.len();
                out.labels.extend(classes.map(|c| c.unwrap_or(u8::MAX)));
                if let Some(j) = out.labels[start..].iter().position(|&c| c == u8::MAX) {
                    let i = b.kept[j];
                    return Err(Error::Invalid {
                        path: path.into(),
                        msg: format!(
                            "point {i}: semantic id {} is not in the SemanticKITTI learning_map",
                            raw[i as usize]
                        ),
                    });
                }
            }
            None => out.labels.resize(out.kept.len(), 0),
        }
        for (j, (&s, &rho)) in b.sector[..m].iter().zip(&b.rho).enumerate() {
            if let Some(m) = max4[j % 4].get_mut(s as usize) {
                if rho > *m {
                    *m = rho;
                }
            }
        }
    }
    out.vis_max_range = std::array::from_fn(|s| max4.iter().map(|m| m[s]).fold(0.0, f32::max));
    Ok(out)
}

/// A point dropped as a moving object (beside the classes of `kernels::classify`).
const MOVING_CLASS: u8 = 3;

/// Grid index `k` (0 = ρ, 1 = φ, 2 = z) of a polar coordinate: `floor((clip(v) − lo) / interval)`.
/// `clip(v) − lo >= 0`, so truncation is the floor.
#[inline(always)]
fn cell_index(v: f64, k: usize) -> i32 {
    let (lo, hi) = (LIDAR_MIN_BOUND[k], LIDAR_MAX_BOUND[k]);
    ((v.max(lo).min(hi) - lo) / interval(k)) as i32
}

/// The centre of grid cell `g` along `k`, as the loader computes it: `(g + 0.5) * interval + lo`
/// with `g + 0.5` in float32.
#[inline(always)]
fn cell_centre(g: i32, k: usize) -> f64 {
    (g as f32 + 0.5) as f64 * interval(k) + LIDAR_MIN_BOUND[k]
}

/// `intervals[k] = (max_bound − min_bound) / (grid_size − 1)`.
#[inline(always)]
fn interval(k: usize) -> f64 {
    (LIDAR_MAX_BOUND[k] - LIDAR_MIN_BOUND[k]) / (LIDAR_GRID[k] - 1) as f64
}

/// The polar cell of a point's grid indices: ρ index * 360 + φ index.
#[inline]
pub fn polar_cell(g: &[i32; 3]) -> u32 {
    g[0] as u32 * LIDAR_GRID[1] as u32 + g[1] as u32
}

impl Processed {
    /// Reorder the points by polar cell ([`polar_cell`]), keeping input order within a cell:
    /// the order of the scan shards.
    pub fn sort_by_cell(&mut self) {
        let cell = |g: &[i32; 3]| polar_cell(g) as usize;
        let mut start = vec![0u32; LIDAR_GRID[0] * LIDAR_GRID[1] + 1];
        for g in &self.grid {
            start[cell(g) + 1] += 1;
        }
        for c in 1..start.len() {
            start[c] += start[c - 1];
        }
        let mut order = vec![0u32; self.kept.len()];
        for (i, g) in self.grid.iter().enumerate() {
            let slot = &mut start[cell(g)];
            order[*slot as usize] = i as u32;
            *slot += 1;
        }
        fn gather<T: Copy>(v: &[T], order: &[u32]) -> Vec<T> {
            order.iter().map(|&i| v[i as usize]).collect()
        }
        self.kept = gather(&self.kept, &order);
        self.grid = gather(&self.grid, &order);
        self.features = gather(&self.features, &order);
        self.labels = gather(&self.labels, &order);
    }
}

/// `atan2` of float32 coordinates, correctly rounded to float32 (computed in float64 to about
/// 1e-16 rad and rounded once; a result could be off by one ulp only within ~1e-16 of a rounding
/// midpoint). The reference's φ is numpy's vectorised float32 `arctan2`, whose bits no portable
/// code reproduces; the correctly rounded value is the nearest one can get (real scan 0: it
/// differs from the reference's at 39 % of the points, by at most 3 ulps or 2.4e-7 rad; glibc's
/// `atan2f` at 41 %, by up to 4.8e-7 rad), and vectorised it is 3-4x as fast as the libm call,
/// which was a quarter of the pre-processing time. Zeros follow IEEE `atan2`
/// (atan2(±0, −0) = ±π); finite inputs only.
#[inline(always)]
pub fn atan2f(y: f32, x: f32) -> f32 {
    use std::f64::consts::{FRAC_PI_2, PI};
    // written without branches (selects only), so that it vectorises
    let (ax, ay) = (x.abs(), y.abs());
    let steep = ay > ax;
    let (num, den) = (if steep { ax } else { ay }, if steep { ay } else { ax });
    // atan(num / den), in [0, π/4]: atan(k/16) from the table plus atan(u), where
    // u = (num − c den) / (den + c num) = tan(atan(num / den) − atan(c)) for c = k/16 nearest to
    // num / den, |u| <= 1/32; both sums are exact in float64 (c has 5 significant bits, num and
    // den 24), so u is correctly rounded, and its series to u^11 leaves an error below u^13 / 13
    let k = if den > 0.0 { (num / den * 16.0 + 0.5) as usize } else { 0 };
    let c = k as f64 / 16.0;
    let (num, den) = (num as f64, den as f64);
    let u = if den > 0.0 { (num - c * den) / (den + c * num) } else { 0.0 };
    let u2 = u * u;
    let series = u2 * (-1.0 / 3.0 + u2 * (1.0 / 5.0 + u2 * (-1.0 / 7.0 + u2 * (1.0 / 9.0 - u2 / 11.0))));
    let mut a = ATAN_SIXTEENTHS[k.min(16)] + (u + u * series);
    a = if steep { FRAC_PI_2 - a } else { a };
    a = if x.is_sign_negative() { PI - a } else { a };
    (if y.is_sign_negative() { -a } else { a }) as f32
}

/// `atan(k / 16)` for k = 0..=16.
const ATAN_SIXTEENTHS: [f64; 17] = [
    0.0,
    0.06241880999595735,
    0.12435499454676144,
    0.18534794999569476,
    0.24497866312686414,
    0.3028848683749714,
    0.35877067027057225,
    0.4124104415973873,
    0.4636476090008061,
    0.5123894603107377,
    0.5585993153435624,
    0.6022873461349642,
    0.6435011087932844,
    0.6823165548747481,
    0.7188299996216245,
    0.7531512809621944,
    std::f64::consts::FRAC_PI_4,
];

/// Count one point (ρ, φ in float32) into the max range per 2π/360 sector (see [`vis_sector`]).
pub fn add_to_vis(max_range: &mut [f32; VIS_SECTORS], rho: f32, phi: f32) {
    if let Some(m) = max_range.get_mut(vis_sector(rho, phi) as usize) {
        *m = m.max(rho);
    }
}

/// [`vis_sector`] of a point that does not count.
pub const NO_SECTOR: u16 = u16::MAX;

/// The visibility sector of a point: only points with 3 <= ρ <= 50 count ([`NO_SECTOR`]
/// otherwise), in sector `clip(int((φ + π) / (2π/360)), 0, 359)`, in float32 as the loader.
#[inline(always)]
pub fn vis_sector(rho: f32, phi: f32) -> u16 {
    let pi = std::f64::consts::PI as f32;
    let step = (2.0 * std::f64::consts::PI / VIS_SECTORS as f64) as f32;
    // truncation toward zero, then the clip to >= 0, is the floor of the quotient clipped to
    // >= 0; the integer is the low 22 bits of 1.5 * 2^23 + floor (unlike `as`, this vectorises)
    let floor = ((phi + pi) / step).max(0.0).floor();
    let s = (floor + 12_582_912.0).to_bits() & 0x3f_ffff;
    let counts = rho >= VIS_MIN_RANGE as f32 && rho <= VIS_MAX_RANGE as f32;
    if counts {
        s.min(VIS_SECTORS as u32 - 1) as u16
    } else {
        NO_SECTOR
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

#[cfg(test)]
mod tests {
    use super::*;

    /// [`atan2f`] against float64 `atan2` rounded to float32, on LiDAR-like coordinates,
    /// arbitrary finite bit patterns and the signed zeros and axes.
    #[test]
    fn atan2f_is_correctly_rounded() {
        let mut rng = crate::util::rng::Rng::new(7);
        let mut differ = 0;
        for i in 0..4_000_000 {
            let (x, y) = if i % 2 == 0 {
                ((rng.unit() as f32 - 0.5) * 160.0, (rng.unit() as f32 - 0.5) * 160.0)
            } else {
                let b = rng.next_u64();
                (f32::from_bits(b as u32), f32::from_bits((b >> 32) as u32))
            };
            if x.is_finite() && y.is_finite() && atan2f(y, x).to_bits() != ((y as f64).atan2(x as f64) as f32).to_bits()
            {
                differ += 1;
            }
        }
        assert_eq!(differ, 0);
        let (z, pi) = (0.0f32, std::f32::consts::PI);
        for (y, x, want) in
            [(z, z, z), (-z, z, -z), (z, -z, pi), (-z, -z, -pi), (1.0, z, pi / 2.0), (-1.0, -z, -pi / 2.0)]
        {
            assert_eq!(atan2f(y, x).to_bits(), want.to_bits(), "atan2({y}, {x})");
        }
        assert_eq!(atan2f(-1.0, -1.0), -3.0 * std::f32::consts::FRAC_PI_4);
    }
}
