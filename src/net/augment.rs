//! Training pairs from a shard set and the reference's augmentations
//! (spec §9.3), seeded: a random yaw of the scan and a random rot90 / flip of the tile.
//!
//! The yaw is applied exactly on the stored data: a rotation by `k` whole sectors of the LiDAR
//! grid (2π/359, so sectors 0..358 tile the circle) rolls every point's sector index by `k`
//! modulo 359, adds `k · 2π/359` to φ (wrapped into [−π, π)), rotates x and y by the same angle
//! and leaves the in-cell offsets, ρ and z as they are; the visibility ranges are recomputed from
//! the rotated points with the reference's 2π/360 binning. The tile is rotated and flipped as a
//! whole and its building visibility recomputed, as the reference does.

use crate::consts::{LIDAR_GRID, POLAR_SECTORS, TILE_PX, VIS_SECTORS};
use crate::shards::ScanRecord;
use crate::util::rng::Rng;

/// Sectors of the LiDAR grid that tile the circle (`2π / interval` = 359; sector 359 only holds
/// φ = π exactly, the same direction as −π).
pub const YAW_SECTORS: usize = LIDAR_GRID[1] - 1;

/// The max range per 2π/360 sector ([`crate::scan::lidar::add_to_vis`]) of points
/// `[ρ − c, φ − c, z − c, ρ, φ, z, x, y]` (0 where empty).
pub fn vis_max_range(features: &[[f32; 8]]) -> Vec<f32> {
    let mut m = [0f32; VIS_SECTORS];
    for f in features {
        crate::scan::lidar::add_to_vis(&mut m, f[3], f[4]);
    }
    m.to_vec()
}

/// Rotate a scan counter-clockwise by `k` sectors of the LiDAR grid (`k · 2π/359`).
pub fn rotate_scan(scan: &mut ScanRecord, k: usize) {
    let k = k % YAW_SECTORS;
    if k == 0 {
        return;
    }
    let tau = 2.0 * std::f64::consts::PI;
    let theta = k as f64 * tau / YAW_SECTORS as f64;
    let (sin, cos) = theta.sin_cos();
    let sectors = LIDAR_GRID[1] as u32;
    for (c, f) in scan.cells.iter_mut().zip(scan.features.iter_mut()) {
        let (ring, sector) = (*c / sectors, *c % sectors);
        let shifted = sector as usize % YAW_SECTORS + k;
        // sector 359 holds φ = π exactly, the direction of −π (sector 0)
        let base = if sector as usize >= YAW_SECTORS { f[4] as f64 - tau } else { f[4] as f64 };
        let phi = if shifted >= YAW_SECTORS { base + theta - tau } else { base + theta };
        *c = ring * sectors + (shifted % YAW_SECTORS) as u32;
        let (x, y) = (f[6] as f64, f[7] as f64);
        f[4] = phi as f32;
        f[6] = (x * cos - y * sin) as f32;
        f[7] = (x * sin + y * cos) as f32;
    }
    scan.vis_max_range = vis_max_range(&scan.features);
}

/// A flip after the rotation (`kitti_dataloader.py`: columns with p = 0.5, else rows with
/// p = 0.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flip {
    None,
    /// Reverse the columns.
    Columns,
    /// Reverse the rows.
    Rows,
}

/// `np.rot90(raster, rot, axes=(-2, -1))` (counter-clockwise as displayed), then the flip, on a
/// `[3, 200, 200]` raster.
pub fn augment_tile(raster: &[u8], rot: u8, flip: Flip) -> Vec<u8> {
    let n = TILE_PX;
    let mut out = vec![0u8; raster.len()];
    for (src, dst) in raster.chunks_exact(n * n).zip(out.chunks_exact_mut(n * n)) {
        for i in 0..n {
            for j in 0..n {
                let (i2, j2) = match flip {
                    Flip::None => (i, j),
                    Flip::Columns => (i, n - 1 - j),
                    Flip::Rows => (n - 1 - i, j),
                };
                // rot90 k times: out[i][j] = in[j][n-1-i] for k = 1
                let (r, s) = match rot % 4 {
                    0 => (i2, j2),
                    1 => (j2, n - 1 - i2),
                    2 => (n - 1 - i2, n - 1 - j2),
                    _ => (n - 1 - j2, i2),
                };
                dst[i * n + j] = src[r * n + s];
            }
        }
    }
    out
}

/// The augmentation of one training pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Augmentation {
    /// Yaw of the scan in LiDAR sectors (0..359).
    pub yaw: usize,
    pub rot: u8,
    pub flip: Flip,
}

impl Augmentation {
    pub const NONE: Augmentation = Augmentation { yaw: 0, rot: 0, flip: Flip::None };

    /// Drawn as the reference draws it: a uniform yaw, a uniform rot90 and the flip rule.
    pub fn draw(rng: &mut Rng) -> Augmentation {
        let yaw = rng.below(YAW_SECTORS as u64) as usize;
        let rot = rng.below(4) as u8;
        let flip = if rng.unit() > 0.5 {
            Flip::Columns
        } else if rng.unit() > 0.5 {
            Flip::Rows
        } else {
            Flip::None
        };
        Augmentation { yaw, rot, flip }
    }
}

/// A training pair: a scan and its tile with the tile's building visibility.
#[derive(Debug, Clone, PartialEq)]
pub struct Pair {
    pub scan: ScanRecord,
    pub raster: Vec<u8>,
    pub first_ring: [u16; POLAR_SECTORS],
}

impl Pair {
    /// Apply an augmentation (the tile's visibility is recomputed when the tile changes).
    pub fn augment(mut self, a: Augmentation) -> Pair {
        rotate_scan(&mut self.scan, a.yaw);
        if !a.rot.is_multiple_of(4) || a.flip != Flip::None {
            self.raster = augment_tile(&self.raster, a.rot, a.flip);
            self.first_ring = crate::map::polar::first_invisible_ring(&self.raster);
        }
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raster() -> Vec<u8> {
        (0..3 * TILE_PX * TILE_PX).map(|i| (i * 7 % 251) as u8).collect()
    }

    #[test]
    fn rot90_is_numpys_and_four_turns_are_the_identity() {
        let r = raster();
        let n = TILE_PX;
        let once = augment_tile(&r, 1, Flip::None);
        // np.rot90(m, 1): out[i, j] = m[j, n - 1 - i]
        for (i, j) in [(0, 0), (3, 17), (199, 5), (120, 199)] {
            assert_eq!(once[n * n + i * n + j], r[n * n + j * n + (n - 1 - i)]);
        }
        let mut t = r.clone();
        for _ in 0..4 {
            t = augment_tile(&t, 1, Flip::None);
        }
        assert_eq!(t, r);
        assert_eq!(augment_tile(&r, 2, Flip::None), augment_tile(&once, 1, Flip::None));
        let cols = augment_tile(&r, 0, Flip::Columns);
        assert_eq!(cols[5 * n + 2], r[5 * n + n - 3]);
        let rows = augment_tile(&r, 0, Flip::Rows);
        assert_eq!(rows[5 * n + 2], r[(n - 6) * n + 2]);
    }

    #[test]
    fn augmentations_are_drawn_as_the_reference_draws_them() {
        let mut rng = Rng::new(5);
        let (mut rot, mut flip, mut yaw_max) = ([0usize; 4], [0usize; 3], 0);
        let n = 20000;
        for _ in 0..n {
            let a = Augmentation::draw(&mut rng);
            rot[a.rot as usize] += 1;
            flip[a.flip as usize] += 1;
            yaw_max = yaw_max.max(a.yaw);
        }
        assert!(rot.iter().all(|&c| (c as f64 / n as f64 - 0.25).abs() < 0.02), "{rot:?}");
        let share = |c: usize| c as f64 / n as f64;
        // P(none) = 0.25, P(columns) = 0.5, P(rows) = 0.25
        assert!((share(flip[0]) - 0.25).abs() < 0.02 && (share(flip[1]) - 0.5).abs() < 0.02, "{flip:?}");
        assert_eq!(yaw_max, YAW_SECTORS - 1);
    }
}
