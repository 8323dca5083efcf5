//! The per-point arithmetic of the pre-processing (polar coordinates, grid indices, features,
//! visibility sectors) as plain loops over columns, compiled three times: for AVX-512, for AVX2
//! and for the baseline CPU, the widest one the CPU has picked at run time. The loops are the
//! same source and IEEE arithmetic has no freedom (Rust never fuses a multiply and an add), so
//! every variant gives the same bits (unit test); the wide ones are 2-3x faster because the
//! compiler can vectorise `atan2f`'s table lookup and the float64 divisions with them.

use super::{atan2f, cell_centre, cell_index, interval, vis_sector};
use crate::consts::{LIDAR_KEEP_ABS_Z, LIDAR_KEEP_RANGE, LIDAR_MAX_BOUND, LIDAR_MIN_BOUND};

/// [`classify`]: a point with a non-finite coordinate.
pub(super) const NON_FINITE: u8 = 2;
/// [`classify`]: a point the range filter keeps (ρ < 50, |z| < 3, in float32).
pub(super) const IN_RANGE: u8 = 1;

/// Points per block of [`Block`]: its buffers take about 160 KB.
pub(super) const BLOCK: usize = 2048;

/// The buffers of one block of points, reused from block to block.
pub(super) struct Block {
    class: Vec<u8>,
    /// Input indices of the kept points (the first `m`, after [`Block::compact`]).
    pub kept: Vec<u32>,
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    /// ρ (float32) of the kept points.
    pub rho: Vec<f32>,
    phi: Vec<f32>,
    g: [Vec<i32>; 3],
    /// The visibility sector (0..360), [`super::NO_SECTOR`] for a point out of the mask's range.
    pub sector: Vec<u16>,
}

impl Default for Block {
    fn default() -> Block {
        Block {
            class: vec![0; BLOCK],
            kept: vec![0; BLOCK],
            x: vec![0.0; BLOCK],
            y: vec![0.0; BLOCK],
            z: vec![0.0; BLOCK],
            rho: vec![0.0; BLOCK],
            phi: vec![0.0; BLOCK],
            g: [vec![0; BLOCK], vec![0; BLOCK], vec![0; BLOCK]],
            sector: vec![0; BLOCK],
        }
    }
}

impl Block {
    /// [`NON_FINITE`], [`IN_RANGE`] or 0 (out of range) per point of `points` (at most
    /// [`BLOCK`]).
    pub fn classify(&mut self, points: &[[f32; 4]]) -> &mut [u8] {
        let class = &mut self.class[..points.len()];
        // SAFETY: `kernels` gives the loops of a variant whose target features this CPU has.
        unsafe { (kernels().classify)(points, class) };
        class
    }

    /// Keep the classified points that are [`IN_RANGE`] (their indices counted from `first`)
    /// as columns; returns how many. Without branches: every point is written, and the next
    /// one overwrites it unless it is kept.
    pub fn compact(&mut self, points: &[[f32; 4]], first: u32) -> usize {
        let mut m = 0;
        for ((i, &[x, y, z, _]), &c) in (first..).zip(points).zip(&self.class) {
            (self.kept[m], self.x[m], self.y[m], self.z[m]) = (i, x, y, z);
            m += (c == IN_RANGE) as usize;
        }
        m
    }

    /// Polar data of the first `grid.len()` kept points: their `(ρ, φ, z)` grid indices and
    /// 8 features (float32) into `grid` and `features`, ρ and the sector into the block.
    pub fn polar(&mut self, grid: &mut [[i32; 3]], features: &mut [[f32; 8]]) {
        polar_with(kernels(), self, grid, features);
    }
}

fn polar_with(k: &Kernels, b: &mut Block, grid: &mut [[i32; 3]], features: &mut [[f32; 8]]) {
    let m = grid.len();
    assert_eq!(features.len(), m);
    let (x, y, z) = (&b.x[..m], &b.y[..m], &b.z[..m]);
    let (rho, phi) = (&mut b.rho[..m], &mut b.phi[..m]);
    let [g0, g1, g2] = &mut b.g;
    let g = [&mut g0[..m], &mut g1[..m], &mut g2[..m]];
    // SAFETY: `k` holds the loops of a variant whose target features this CPU has (`kernels`).
    unsafe {
        (k.rho_phi)(x, y, rho, phi);
        (k.indices)(rho, 0, g[0]);
        (k.indices)(phi, 1, g[1]);
        (k.indices)(z, 2, g[2]);
        let g = [&*g[0], &*g[1], &*g[2]];
        (k.features)([rho, phi, z, x, y], g, features);
        (k.interleave)(g, grid);
        (k.sectors)(rho, phi, &mut b.sector[..m]);
    }
}

/// The loops of one variant. They are called through pointers from code compiled for the
/// baseline: called from a function with the same target features, the compiler inlines them
/// into one (`#[inline(never)]` notwithstanding) and no longer vectorises `atan2f`. They write
/// into slices: collecting an iterator would run the standard library's loop, compiled for the
/// baseline.
#[allow(clippy::type_complexity)] // the signatures of the loops, each written out once
struct Kernels {
    classify: unsafe fn(&[[f32; 4]], &mut [u8]),
    rho_phi: unsafe fn(&[f32], &[f32], &mut [f32], &mut [f32]),
    indices: unsafe fn(&[f32], usize, &mut [i32]),
    features: unsafe fn([&[f32]; 5], [&[i32]; 3], &mut [[f32; 8]]),
    interleave: unsafe fn([&[i32]; 3], &mut [[i32; 3]]),
    sectors: unsafe fn(&[f32], &[f32], &mut [u16]),
}

/// The widest variant this CPU runs.
fn kernels() -> &'static Kernels {
    #[cfg(target_arch = "x86_64")]
    {
        if has_avx512() {
            return &avx512::KERNELS;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return &avx2::KERNELS;
        }
    }
    &baseline::KERNELS
}

#[cfg(target_arch = "x86_64")]
fn has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512dq")
        && std::arch::is_x86_feature_detected!("avx512vl")
}

/// One variant: the loops, each a function of its own, compiled with the given target features.
macro_rules! variant {
    ($name:ident $(, $features:literal)?) => {
        mod $name {
            use super::*;

            pub(super) const KERNELS: Kernels = Kernels { classify, rho_phi, indices, features, interleave, sectors };

            $(#[target_feature(enable = $features)])?
            fn classify(points: &[[f32; 4]], out: &mut [u8]) {
                for (c, &[x, y, z, _]) in out.iter_mut().zip(points) {
                    let finite = x.is_finite() & y.is_finite() & z.is_finite();
                    let keep = ((x * x + y * y).sqrt() < LIDAR_KEEP_RANGE) & (z.abs() < LIDAR_KEEP_ABS_Z);
                    *c = if finite { keep as u8 } else { NON_FINITE };
                }
            }

            $(#[target_feature(enable = $features)])?
            fn rho_phi(x: &[f32], y: &[f32], rho: &mut [f32], phi: &mut [f32]) {
                for ((r, &x), &y) in rho.iter_mut().zip(x).zip(y) {
                    *r = (x * x + y * y).sqrt();
                }
                for ((p, &x), &y) in phi.iter_mut().zip(x).zip(y) {
                    *p = atan2f(y, x);
                }
            }

            /// [`cell_index`] with a multiplication by the reciprocal of the interval instead
            /// of the division: the two quotients are within 2 ulps of each other, so their
            /// integer parts can differ only when the product is within 1e-9 of an integer;
            /// a block of points with one such product takes the division. Clamped values
            /// (ρ < 3 m, z > 1.5 m: many) have their index from the division, precomputed.
            $(#[target_feature(enable = $features)])?
            fn indices(v: &[f32], k: usize, g: &mut [i32]) {
                let (lo, hi) = (LIDAR_MIN_BOUND[k], LIDAR_MAX_BOUND[k]);
                let inv = 1.0 / interval(k);
                let top = cell_index(hi, k);
                for (gs, vs) in g.chunks_mut(16).zip(v.chunks(16)) {
                    let mut near = false;
                    for (g, &v) in gs.iter_mut().zip(vs) {
                        let v = v as f64;
                        let q = (v.max(lo) - lo) * inv;
                        let floor = q.floor();
                        let f = q - floor;
                        // `&` and `|`, not `&&` and `||`: no branches in the loop
                        #[allow(clippy::manual_range_contains)]
                        let edge = (f < 1e-9) | (f > 1.0 - 1e-9);
                        near |= edge & (v > lo) & (v < hi);
                        // the integer `floor` (>= 0, < 2^31) in the low bits of 1.5 * 2^52 + floor:
                        // unlike `as i32`, it vectorises
                        let t = (floor + 6_755_399_441_055_744.0).to_bits() as u32 as i32;
                        *g = if v >= hi { top } else { t };
                    }
                    if near {
                        for (g, &v) in gs.iter_mut().zip(vs) {
                            *g = cell_index(v as f64, k);
                        }
                    }
                }
            }

            $(#[target_feature(enable = $features)])?
            fn features(c: [&[f32]; 5], g: [&[i32]; 3], out: &mut [[f32; 8]]) {
                let [rho, phi, z, x, y] = c;
                for (j, f) in out.iter_mut().enumerate() {
                    let p = [rho[j] as f64, phi[j] as f64, z[j] as f64];
                    let c: [f64; 3] = std::array::from_fn(|k| cell_centre(g[k][j], k));
                    *f = [p[0] - c[0], p[1] - c[1], p[2] - c[2], p[0], p[1], p[2], x[j] as f64, y[j] as f64]
                        .map(|v| v as f32);
                }
            }

            $(#[target_feature(enable = $features)])?
            fn interleave(g: [&[i32]; 3], out: &mut [[i32; 3]]) {
                for (j, o) in out.iter_mut().enumerate() {
                    *o = [g[0][j], g[1][j], g[2][j]];
                }
            }

            $(#[target_feature(enable = $features)])?
            fn sectors(rho: &[f32], phi: &[f32], out: &mut [u16]) {
                for ((s, &r), &p) in out.iter_mut().zip(rho).zip(phi) {
                    *s = vis_sector(r, p);
                }
            }
        }
    };
}

variant!(baseline);
#[cfg(target_arch = "x86_64")]
variant!(avx2, "avx2");
#[cfg(target_arch = "x86_64")]
variant!(avx512, "avx512f,avx512dq,avx512vl");

#[cfg(test)]
mod tests {
    use super::*;

    /// The fast grid indices and visibility sectors equal the reference's formulas, on cell
    /// boundaries (the float32 values nearest to them and their neighbours), clamped values
    /// and random ones.
    #[test]
    fn fast_paths_equal_the_formulas() {
        use crate::consts::{LIDAR_GRID, VIS_SECTORS};
        let mut rng = crate::util::rng::Rng::new(3);
        for k in 0..3 {
            let (lo, hi) = (LIDAR_MIN_BOUND[k], LIDAR_MAX_BOUND[k]);
            let mut v: Vec<f32> = (0..=LIDAR_GRID[k])
                .flat_map(|i| {
                    let b = (lo + i as f64 * interval(k)) as f32;
                    [b, b.next_down(), b.next_up()]
                })
                .collect();
            v.extend((0..100_000).map(|_| (lo - 1.0 + rng.unit() * (hi - lo + 2.0)) as f32));
            v.extend([lo as f32, hi as f32, -0.0, 0.0]);
            let mut g = vec![0; v.len()];
            // SAFETY: the baseline variant needs no target features.
            unsafe { (baseline::KERNELS.indices)(&v, k, &mut g) };
            for (&v, &g) in v.iter().zip(&g) {
                assert_eq!(g, cell_index(v as f64, k), "axis {k}, value {v:e}");
            }
        }
        let step = (2.0 * std::f64::consts::PI / VIS_SECTORS as f64) as f32;
        let pi = std::f64::consts::PI as f32;
        for i in 0..=VIS_SECTORS {
            let b = i as f32 * step - pi;
            for phi in [b, b.next_down(), b.next_up(), -pi, pi] {
                for rho in [2.9, 3.0, 10.0, 50.0, 50.1] {
                    let want = (3.0..=50.0)
                        .contains(&rho)
                        .then(|| (((phi + pi) / step) as i64).clamp(0, VIS_SECTORS as i64 - 1) as u16);
                    assert_eq!(vis_sector(rho, phi), want.unwrap_or(super::super::NO_SECTOR), "ρ {rho}, φ {phi:e}");
                }
            }
        }
    }

    /// Every variant the CPU has gives the baseline's bits on a real scan.
    #[test]
    fn variants_agree() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/kitti/sequences/00/velodyne/000000.bin");
        let pts = super::super::read_bin(&path).unwrap();
        // class, grid, feature bits, ρ bits and sector of every point, block by block
        let run = |k: &Kernels| {
            let (mut b, mut out) = (Block::default(), (vec![], vec![], vec![], vec![], vec![]));
            for (first, block) in (0..).step_by(BLOCK).zip(pts.chunks(BLOCK)) {
                // SAFETY: `run` is given only variants the CPU was checked for.
                unsafe { (k.classify)(block, &mut b.class[..block.len()]) };
                out.0.extend_from_slice(&b.class[..block.len()]);
                let m = b.compact(block, first);
                let (mut grid, mut features) = (vec![[0; 3]; m], vec![[0.0; 8]; m]);
                polar_with(k, &mut b, &mut grid, &mut features);
                out.1.extend_from_slice(&grid);
                out.2.extend(features.as_flattened().iter().map(|v| v.to_bits()));
                out.3.extend(b.rho[..m].iter().map(|v| v.to_bits()));
                out.4.extend_from_slice(&b.sector[..m]);
            }
            out
        };
        let want = run(&baseline::KERNELS);
        assert!(want.1.len() > 100_000);
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                assert!(run(&avx2::KERNELS) == want, "AVX2");
            }
            if has_avx512() {
                assert!(run(&avx512::KERNELS) == want, "AVX-512");
            }
        }
    }
}
