//! The compact form of an index: each descriptor projected onto the `dims` leading axes of the
//! descriptors' second moment (an uncentred PCA, fitted on a strided sample of the index) and
//! quantised to int8 with one scale per tile. A query is coded the same way; its approximate
//! cosine with a tile is the integer dot product of their codes times the tile's scale (the
//! query's own scale is the same for every tile). The candidates this ranks first are re-ranked
//! with the exact float32 descriptors ([`super::search`]).
//!
//! Inner products between projected descriptors depend only on the subspace, not on the axes
//! chosen within it, so the fit needs the leading subspace only: subspace iteration with
//! Gram-Schmidt, from a seeded start.

use crate::util::rng::Rng;
use burn::prelude::*;
use rayon::prelude::*;

/// Descriptors the projection is fitted on at most (every n-th tile of the index).
pub const FIT_SAMPLE: usize = 16384;
/// Subspace iterations of the fit.
const ITERATIONS: usize = 30;
/// Largest magnitude of a code value.
const CODE_MAX: f32 = 127.0;

/// A projection onto `dims` orthonormal axes of `dim`-D descriptors.
#[derive(Debug, Clone, PartialEq)]
pub struct Coder {
    pub dim: usize,
    pub dims: usize,
    /// `[dims, dim]`, row-major.
    pub axes: Vec<f32>,
}

impl Coder {
    /// Fit on `sample` (row-major `[n, dim]`): the leading `dims`-D subspace of its second
    /// moment, the products on `device`. `dims >= dim` keeps every coordinate (the identity).
    pub fn fit(sample: &[f32], dim: usize, dims: usize, seed: u64, device: &Device) -> Coder {
        if dims >= dim {
            let mut axes = vec![0f32; dim * dim];
            (0..dim).for_each(|i| axes[i * dim + i] = 1.0);
            return Coder { dim, dims: dim, axes };
        }
        let n = sample.len() / dim;
        let x = Tensor::<2>::from_data(TensorData::new(sample[..n * dim].to_vec(), [n, dim]), device);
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
        Coder { dim, dims, axes: v.into_iter().map(|x| x as f32).collect() }
    }

    /// The projection of one descriptor.
    pub fn project(&self, d: &[f32]) -> Vec<f32> {
        self.axes.chunks_exact(self.dim).map(|a| a.iter().zip(d).map(|(x, y)| x * y).sum()).collect()
    }

    /// The int8 code of one descriptor and its scale (projection ≈ scale × code).
    pub fn encode(&self, d: &[f32]) -> (Vec<i8>, f32) {
        let p = self.project(d);
        let peak = p.iter().fold(0f32, |m, v| m.max(v.abs()));
        let scale = if peak > 0.0 { peak / CODE_MAX } else { 1.0 };
        (p.iter().map(|v| (v / scale).round().clamp(-CODE_MAX, CODE_MAX) as i8).collect(), scale)
    }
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
    pub scales: Vec<f32>,
}

impl Codes {
    pub fn len(&self) -> usize {
        self.scales.len()
    }

    pub fn is_empty(&self) -> bool {
        self.scales.is_empty()
    }

    /// The `r` tiles of highest approximate similarity to a query coded `query`, best first
    /// (ties to the lower row).
    pub fn candidates(&self, query: &[i8], r: usize) -> Vec<usize> {
        let scores: Vec<f32> = self
            .codes
            .par_chunks(self.dims * 1024)
            .zip(self.scales.par_chunks(1024))
            .flat_map_iter(|(codes, scales)| {
                codes.chunks_exact(self.dims).zip(scales).map(|(c, s)| dot_i8(c, query) as f32 * s)
            })
            .collect();
        let mut idx: Vec<usize> = (0..scores.len()).collect();
        let better = |a: &usize, b: &usize| scores[*b].total_cmp(&scores[*a]).then(a.cmp(b));
        let r = r.min(idx.len());
        if r < idx.len() {
            idx.select_nth_unstable_by(r, better);
            idx.truncate(r);
        }
        idx.sort_by(better);
        idx
    }
}

/// The integer dot product of two codes (in blocks of 16 that the compiler vectorises; a
/// block's sum fits an i32 easily: 16 × 127² < 2^19).
fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
    let (ca, ra) = a.as_chunks::<16>();
    let (cb, rb) = b.as_chunks::<16>();
    let mut acc = [0i32; 16];
    for (x, y) in ca.iter().zip(cb) {
        for k in 0..16 {
            acc[k] += x[k] as i32 * y[k] as i32;
        }
    }
    acc.iter().sum::<i32>() + ra.iter().zip(rb).map(|(&x, &y)| x as i32 * y as i32).sum::<i32>()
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
        let mut codes = Codes { dims: dim, ..Default::default() };
        for d in &db {
            let (c, s) = coder.encode(d);
            codes.codes.extend(c);
            codes.scales.push(s);
        }
        for q in 0..20 {
            // a query near tile q: the tile is the exact best and the compact one too
            let query: Vec<f32> = db[q].iter().map(|v| v + 0.01 * rng.normal() as f32).collect();
            let best = codes.candidates(&coder.encode(&query).0, 3);
            assert_eq!(best[0], q, "query {q}: {best:?}");
        }
        assert_eq!(dot_i8(&[1; 37], &[-2; 37]), -74);
    }
}
