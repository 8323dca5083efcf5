//! The compact form of an index: each tile's descriptor less the mean of the index's
//! descriptors, projected onto the `dims` leading principal axes (a PCA fitted on a strided
//! sample of the index) and quantised to int8 with one step per axis (the axis's largest
//! magnitude over the sample / 127, so that a trailing axis keeps as many levels as the first).
//! A query is projected without the mean: for a tile `t` and the mean `m`,
//! `q·t = q·(t − m) + q·m`, and `q·m` is the same for every tile, so ranking by `q·(t − m)` is
//! ranking by the cosine, and the part that all descriptors share (large for a network that has
//! learnt little) costs no code range. The query's projection, times each axis's step, is
//! quantised to int16 (its scale is the same for every tile and is dropped), and the approximate
//! score is the integer dot product of the two codes. The candidates this ranks first are
//! re-ranked with the exact float32 descriptors ([`super::search`]).
//!
//! Inner products between projected vectors depend only on the subspace, not on the axes chosen
//! within it, so the fit needs the leading subspace only: subspace iteration with Gram-Schmidt,
//! from a seeded start.

use crate::util::rng::Rng;
use burn::prelude::*;
use rayon::prelude::*;

/// Descriptors the projection is fitted on at most (every n-th tile of the index).
pub const FIT_SAMPLE: usize = 16384;
/// Subspace iterations of the fit.
const ITERATIONS: usize = 30;
/// Largest magnitude of a tile's code value (int8) and of a query's (int16).
const CODE_MAX: f32 = 127.0;
const QUERY_MAX: f32 = 32767.0;
/// The most axes a code may have (its dot products are summed in an i32).
pub const MAX_DIMS: usize = 512;

/// A projection onto `dims` orthonormal axes of `dim`-D descriptors, and their mean.
#[derive(Debug, Clone, PartialEq)]
pub struct Coder {
    pub dim: usize,
    pub dims: usize,
    /// The mean descriptor, subtracted from a tile's before it is coded.
    pub mean: Vec<f32>,
    /// `[dims, dim]`, row-major.
    pub axes: Vec<f32>,
    /// The quantisation step of each axis.
    pub steps: Vec<f32>,
}

impl Coder {
    /// Fit on `sample` (row-major `[n, dim]`, `n >= 1`): its mean and the leading `dims`-D
    /// subspace of its covariance, the products on `device`. `dims >= dim` keeps every
    /// coordinate (the identity).
    pub fn fit(sample: &[f32], dim: usize, dims: usize, seed: u64, device: &Device) -> Coder {
        let n = sample.len() / dim;
        let mut mean = vec![0f64; dim];
        for x in sample.chunks_exact(dim) {
            mean.iter_mut().zip(x).for_each(|(m, &v)| *m += v as f64);
        }
        let mean: Vec<f32> = mean.into_iter().map(|m| (m / n.max(1) as f64) as f32).collect();
        let centred: Vec<f32> =
            sample[..n * dim].chunks_exact(dim).flat_map(|x| x.iter().zip(&mean).map(|(v, m)| v - m)).collect();
        let axes = if dims >= dim {
            let mut axes = vec![0f32; dim * dim];
            (0..dim).for_each(|i| axes[i * dim + i] = 1.0);
            axes
        } else {
            leading_axes(&centred, n, dim, dims, seed, device)
        };
        assert!(dims.min(dim) <= MAX_DIMS, "at most {MAX_DIMS} axes");
        let mut coder = Coder { dim, dims: dims.min(dim), mean, axes, steps: Vec::new() };
        let mut peak = vec![0f32; coder.dims];
        for x in centred.chunks_exact(dim) {
            peak.iter_mut().zip(coder.project(x)).for_each(|(p, v)| *p = p.max(v.abs()));
        }
        coder.steps = peak.into_iter().map(|p| if p > 0.0 { p / CODE_MAX } else { 1.0 }).collect();
        coder
    }

    /// The projection of one vector.
    pub fn project(&self, d: &[f32]) -> Vec<f32> {
        self.axes.chunks_exact(self.dim).map(|a| a.iter().zip(d).map(|(x, y)| x * y).sum()).collect()
    }

    /// The code of a tile's descriptor: its projection less the mean's, in steps.
    pub fn encode_tile(&self, d: &[f32]) -> Vec<i8> {
        let centred: Vec<f32> = d.iter().zip(&self.mean).map(|(v, m)| v - m).collect();
        self.quantise_tile(&self.project(&centred))
    }

    fn quantise_tile(&self, p: &[f32]) -> Vec<i8> {
        p.iter().zip(&self.steps).map(|(v, s)| (v / s).round().clamp(-CODE_MAX, CODE_MAX) as i8).collect()
    }

    /// The codes of many tiles' descriptors (`[n, dim]`, row-major), the projection as one
    /// matrix product on `device`: [`Coder::encode_tile`] of each row, to float32 rounding.
    pub fn encode_tiles(&self, d: &[f32], device: &Device) -> Vec<i8> {
        let n = d.len() / self.dim;
        if n == 0 {
            return Vec::new();
        }
        let centred: Vec<f32> =
            d.chunks_exact(self.dim).flat_map(|x| x.iter().zip(&self.mean).map(|(v, m)| v - m)).collect();
        let x = Tensor::<2>::from_data(TensorData::new(centred, [n, self.dim]), device);
        let axes = Tensor::<2>::from_data(TensorData::new(self.axes.clone(), [self.dims, self.dim]), device);
        let p = x.matmul(axes.transpose()).into_data().try_into_vec::<f32>().expect("float32");
        p.chunks_exact(self.dims).flat_map(|row| self.quantise_tile(row)).collect()
    }

    /// The code of a query's descriptor: its projection times the steps, to int16.
    pub fn encode_query(&self, d: &[f32]) -> Vec<i16> {
        let y: Vec<f32> = self.project(d).iter().zip(&self.steps).map(|(v, s)| v * s).collect();
        let peak = y.iter().fold(0f32, |m, v| m.max(v.abs()));
        let scale = if peak > 0.0 { peak / QUERY_MAX } else { 1.0 };
        y.iter().map(|v| (v / scale).round().clamp(-QUERY_MAX, QUERY_MAX) as i16).collect()
    }
}

/// The leading `dims`-D subspace of the covariance of `centred` (`[n, dim]`), as orthonormal
/// rows.
fn leading_axes(centred: &[f32], n: usize, dim: usize, dims: usize, seed: u64, device: &Device) -> Vec<f32> {
    let x = Tensor::<2>::from_data(TensorData::new(centred.to_vec(), [n, dim]), device);
    let moment = x.clone().transpose().matmul(x).div_scalar(n.max(1) as f32);
    let mut rng = Rng::new(seed);
    let mut v: Vec<f64> = (0..dims * dim).map(|_| rng.normal()).collect();
    orthonormalise(&mut v, dim);
    for _ in 0..ITERATIONS {
        let rows: Vec<f32> = v.iter().map(|&a| a as f32).collect();
        let t = Tensor::<2>::from_data(TensorData::new(rows, [dims, dim]), device).matmul(moment.clone());
        v = t.into_data().try_into_vec::<f32>().expect("float32").into_iter().map(f64::from).collect();
        orthonormalise(&mut v, dim);
    }
    v.into_iter().map(|x| x as f32).collect()
}

/// Modified Gram-Schmidt on the rows (of `dim` values) of `v`; a row in the span of the rows
/// before it (data of lower rank than the axes asked for) is replaced by the first unit vector
/// that is not.
fn orthonormalise(v: &mut [f64], dim: usize) {
    // the unit vectors not tried yet (one that failed for a row fails for the later ones too)
    let mut unit = 0..dim;
    for i in 0..v.len() / dim {
        let (done, rest) = v.split_at_mut(i * dim);
        let row = &mut rest[..dim];
        loop {
            for d in done.chunks_exact(dim) {
                let dot: f64 = row.iter().zip(d).map(|(a, b)| a * b).sum();
                row.iter_mut().zip(d).for_each(|(a, b)| *a -= dot * b);
            }
            let norm = row.iter().map(|a| a * a).sum::<f64>().sqrt();
            if norm > 1e-6 {
                row.iter_mut().for_each(|a| *a /= norm);
                break;
            }
            let k = unit.next().expect("fewer axes than coordinates");
            row.iter_mut().enumerate().for_each(|(j, a)| *a = (j == k) as u8 as f64);
        }
    }
}

/// The codes of every tile of an index, in index order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Codes {
    pub dims: usize,
    /// `[n, dims]`, row-major.
    pub codes: Vec<i8>,
}

impl Codes {
    pub fn len(&self) -> usize {
        self.codes.len().checked_div(self.dims).unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.codes.is_empty()
    }

    /// The `r` tiles of highest approximate similarity to a query coded `query`, best first
    /// (ties to the lower row): each block of tiles scored and its best `r` kept in parallel,
    /// then the best `r` of those.
    pub fn candidates(&self, query: &[i16], r: usize) -> Vec<usize> {
        const BLOCK: usize = 1 << 14;
        let (n, d) = (self.len(), self.dims);
        let mut best: Vec<(i32, usize)> = (0..n.div_ceil(BLOCK))
            .into_par_iter()
            .flat_map_iter(|b| {
                let rows = b * BLOCK..((b + 1) * BLOCK).min(n);
                let codes = self.codes[rows.start * d..rows.end * d].chunks_exact(d);
                let mut scored: Vec<(i32, usize)> = codes.zip(rows).map(|(c, t)| (dot(c, query), t)).collect();
                keep_best(&mut scored, r);
                scored
            })
            .collect();
        keep_best(&mut best, r);
        best.into_iter().map(|(_, t)| t).collect()
    }
}

/// The `r` highest scores of `v`, best first (ties to the lower row).
fn keep_best(v: &mut Vec<(i32, usize)>, r: usize) {
    let order = |a: &(i32, usize), b: &(i32, usize)| b.0.cmp(&a.0).then(a.1.cmp(&b.1));
    if r < v.len() {
        v.select_nth_unstable_by(r, order);
        v.truncate(r);
    }
    v.sort_by(order);
}

/// The integer dot product of a tile's code and a query's: a plain sum of widened products,
/// which the compiler turns into pairwise multiply-adds (`pmaddwd`), with AVX2's 16 lanes where
/// the CPU has them. It fits an i32 for up to [`MAX_DIMS`] axes (512 × 127 × 32767 < 2^31).
fn dot(a: &[i8], b: &[i16]) -> i32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above), the only requirement of the function.
        return unsafe { dot_avx2(a, b) };
    }
    dot_plain(a, b)
}

#[inline(always)]
fn dot_plain(a: &[i8], b: &[i16]) -> i32 {
    a.iter().zip(b).map(|(&x, &y)| x as i32 * y as i32).sum()
}

/// [`dot_plain`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn dot_avx2(a: &[i8], b: &[i16]) -> i32 {
    dot_plain(a, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_finds_the_subspace_the_data_lies_in() {
        // 200 points in the span of two fixed directions of R^8, plus a little noise
        let (dim, mut rng) = (8, Rng::new(3));
        let u = [1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0].map(|v: f32| v / 2f32.sqrt());
        let w = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0f32];
        let sample: Vec<f32> = (0..200)
            .flat_map(|_| {
                let (a, b) = (rng.normal() as f32, rng.normal() as f32);
                (0..dim).map(|k| a * u[k] + b * w[k] + 1e-3 * rng.normal() as f32).collect::<Vec<_>>()
            })
            .collect();
        let c = Coder::fit(&sample, dim, 2, 9, &Device::flex());
        // both directions keep (almost) all their length in the projection, an orthogonal one none
        let len = |d: &[f32]| c.project(d).iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((len(&u) - 1.0).abs() < 1e-3 && (len(&w) - 1.0).abs() < 1e-3, "{} {}", len(&u), len(&w));
        assert!(len(&[0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]) < 1e-2);
        // the axes are orthonormal
        for i in 0..2 {
            for j in 0..2 {
                let d: f32 = (0..dim).map(|k| c.axes[i * dim + k] * c.axes[j * dim + k]).sum();
                assert!((d - (i == j) as u8 as f32).abs() < 1e-5, "{i} {j} {d}");
            }
        }
    }

    #[test]
    fn codes_rank_like_the_exact_similarity() {
        let (dim, n, mut rng) = (32, 500, Rng::new(5));
        let unit = |rng: &mut Rng| {
            let v: Vec<f32> = (0..dim).map(|_| rng.normal() as f32).collect();
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.into_iter().map(|x| x / norm).collect::<Vec<f32>>()
        };
        let db: Vec<Vec<f32>> = (0..n).map(|_| unit(&mut rng)).collect();
        let coder = Coder::fit(&db.concat(), dim, dim, 1, &Device::flex());
        let codes = Codes { dims: dim, codes: db.iter().flat_map(|d| coder.encode_tile(d)).collect() };
        // the batched encoding agrees (but for a rounding tie, one step at most)
        let batched = coder.encode_tiles(&db.concat(), &Device::flex());
        assert!(batched.iter().zip(&codes.codes).all(|(a, b)| (*a as i32 - *b as i32).abs() <= 1));
        for (q, tile) in db.iter().enumerate().take(20) {
            // a query near tile q: the tile is the exact best and the compact one too
            let query: Vec<f32> = tile.iter().map(|v| v + 0.01 * rng.normal() as f32).collect();
            let best = codes.candidates(&coder.encode_query(&query), 3);
            assert_eq!(best[0], q, "query {q}: {best:?}");
        }
        assert_eq!(dot(&[1; 37], &[-2; 37]), -74);
        assert_eq!(dot(&[127; MAX_DIMS], &[32767; MAX_DIMS]), 127 * 32767 * MAX_DIMS as i32);
        // the AVX2 build of the kernel and the plain one agree, at every length
        for n in [1, 15, 16, 17, 255, 256, 512] {
            let a: Vec<i8> = (0..n).map(|_| rng.below(255) as i8).collect();
            let b: Vec<i16> = (0..n).map(|_| rng.below(65535) as i16).collect();
            assert_eq!(dot(&a, &b), dot_plain(&a, &b), "{n}");
        }
        assert_eq!(dot(&[-127; MAX_DIMS], &[32767; MAX_DIMS]), -127 * 32767 * MAX_DIMS as i32);
    }
}
