//! The per-point arithmetic of the pre-processing (polar coordinates, grid indices, features,
//! visibility sectors) as plain loops over columns, compiled three times: for AVX-512, for AVX2
//! and for the baseline CPU, the widest one the CPU has picked at run time. The loops are the
//! same source and IEEE arithmetic has no freedom (Rust never fuses a multiply and an add), so
//! every variant gives the same bits (unit test); the wide ones are 2-3x faster because the
//! compiler can vectorise `atan2f`'s table lookup and the float64 divisions with them.

use super::{atan2f, cell_centre, cell_index, vis_sector};
use crate::consts::{LIDAR_KEEP_ABS_Z, LIDAR_KEEP_RANGE};

/// [`classify`]: a point with a non-finite coordinate.
pub(super) const NON_FINITE: u8 = 2;
/// [`classify`]: a point the range filter keeps (ρ < 50, |z| < 3, in float32).
pub(super) const IN_RANGE: u8 = 1;

/// [`NON_FINITE`], [`IN_RANGE`] or 0 (out of range) per point.
pub(super) fn classify(points: &[[f32; 4]]) -> Vec<u8> {
    let mut class = vec![0u8; points.len()];
    // SAFETY: as in `polar_with`.
    unsafe { (kernels().classify)(points, &mut class) };
    class
}

/// Polar data of the kept points, in their order.
pub(super) struct Polar {
    /// `(ρ, φ, z)` grid indices.
    pub grid: Vec<[i32; 3]>,
    /// The 8 features, float32.
    pub features: Vec<[f32; 8]>,
    /// ρ (float32).
    pub rho: Vec<f32>,
    /// The visibility sector (0..360), `u16::MAX` for a point out of the mask's range.
    pub sector: Vec<u16>,
}

/// Polar data of points given as columns.
pub(super) fn polar(x: &[f32], y: &[f32], z: &[f32]) -> Polar {
    polar_with(kernels(), x, y, z)
}

fn polar_with(k: &Kernels, x: &[f32], y: &[f32], z: &[f32]) -> Polar {
    let m = x.len();
    assert!(y.len() == m && z.len() == m, "columns of one length");
    let (mut rho, mut phi) = (vec![0f32; m], vec![0f32; m]);
    let mut g = [vec![0i32; m], vec![0i32; m], vec![0i32; m]];
    let mut features = vec![[0f32; 8]; m];
    let mut grid = vec![[0i32; 3]; m];
    let mut sector = vec![0u16; m];
    // SAFETY: `k` holds the loops of a variant whose target features this CPU has (`kernels`).
    unsafe {
        (k.rho_phi)(x, y, &mut rho, &mut phi);
        for (i, (v, g)) in [&rho[..], &phi[..], z].into_iter().zip(&mut g).enumerate() {
            (k.indices)(v, i, g);
        }
        (k.features)([&rho, &phi, z, x, y], &g, &mut features);
        (k.interleave)(&g, &mut grid);
        (k.sectors)(&rho, &phi, &mut sector);
    }
    Polar { grid, features, rho, sector }
}

/// The loops of one variant. They are called through pointers from code compiled for the
/// baseline: called from a function with the same target features, the compiler inlines them
/// into one (`#[inline(never)]` notwithstanding) and no longer vectorises `atan2f`. They write
/// into slices: collecting an iterator would run the standard library's loop, compiled for the
/// baseline.
struct Kernels {
    classify: unsafe fn(&[[f32; 4]], &mut [u8]),
    rho_phi: unsafe fn(&[f32], &[f32], &mut [f32], &mut [f32]),
    indices: unsafe fn(&[f32], usize, &mut [i32]),
    features: unsafe fn([&[f32]; 5], &[Vec<i32>; 3], &mut [[f32; 8]]),
    interleave: unsafe fn(&[Vec<i32>; 3], &mut [[i32; 3]]),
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

            $(#[target_feature(enable = $features)])?
            fn indices(v: &[f32], k: usize, g: &mut [i32]) {
                for (g, &v) in g.iter_mut().zip(v) {
                    *g = cell_index(v as f64, k);
                }
            }

            $(#[target_feature(enable = $features)])?
            fn features(c: [&[f32]; 5], g: &[Vec<i32>; 3], out: &mut [[f32; 8]]) {
                let [rho, phi, z, x, y] = c;
                for (j, f) in out.iter_mut().enumerate() {
                    let p = [rho[j] as f64, phi[j] as f64, z[j] as f64];
                    let c: [f64; 3] = std::array::from_fn(|k| cell_centre(g[k][j], k));
                    *f = [p[0] - c[0], p[1] - c[1], p[2] - c[2], p[0], p[1], p[2], x[j] as f64, y[j] as f64]
                        .map(|v| v as f32);
                }
            }

            $(#[target_feature(enable = $features)])?
            fn interleave(g: &[Vec<i32>; 3], out: &mut [[i32; 3]]) {
                for (j, o) in out.iter_mut().enumerate() {
                    *o = [g[0][j], g[1][j], g[2][j]];
                }
            }

            $(#[target_feature(enable = $features)])?
            fn sectors(rho: &[f32], phi: &[f32], out: &mut [u16]) {
                for ((s, &r), &p) in out.iter_mut().zip(rho).zip(phi) {
                    *s = vis_sector(r, p).map_or(u16::MAX, |s| s as u16);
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

    /// Every variant the CPU has gives the baseline's bits on a real scan.
    #[test]
    fn variants_agree() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/kitti/sequences/00/velodyne/000000.bin");
        let pts = super::super::read_bin(&path).unwrap();
        let col = |k: usize| pts.iter().map(|p| p[k]).collect::<Vec<f32>>();
        let (x, y, z) = (col(0), col(1), col(2));
        let want = polar_with(&baseline::KERNELS, &x, &y, &z);
        let same = |p: Polar| {
            assert_eq!(p.grid, want.grid);
            assert!(p
                .features
                .iter()
                .flatten()
                .zip(want.features.iter().flatten())
                .all(|(a, b)| a.to_bits() == b.to_bits()));
            assert_eq!(p.rho, want.rho);
            assert_eq!(p.sector, want.sector);
        };
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                same(polar_with(&avx2::KERNELS, &x, &y, &z));
            }
            if has_avx512() {
                same(polar_with(&avx512::KERNELS, &x, &y, &z));
            }
        }
        same(polar(&x, &y, &z));
    }
}
