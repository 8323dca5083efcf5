//! `building-rms`: this project's own variant of the Building match, kept beside the authors'
//! two stages because it is strong on real scans: every tile (no key), ranked by the smallest,
//! over the circular shifts, root mean square difference over the bins valid in both
//! descriptors, among the shifts that pair enough bins ([`MIN_OVERLAP`]).
//!
//! The shift distance of one query against many tiles is computed at once by circular
//! correlation in the frequency domain: for descriptors `a`, `b` with validity masks `m_a`,
//! `m_b`, the sum of squared differences over the bins valid in both at shift k is
//! `Σ m_a a² · m_b[i+k] - 2 Σ m_a a · (m_b b)[i+k] + Σ m_a · (m_b b²)[i+k]` and their number
//! `Σ m_a · m_b[i+k]`: four correlations, one inverse transform per pair (the sum as its real
//! part, the count as its imaginary part). O(n log n) per pair instead of the direct O(n²) of
//! [`shift_distance`], the definition.

use super::building::EMPTY;
use rustfft::num_complex::Complex64;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

/// Transforms of one length, shared between threads.
#[derive(Clone)]
pub struct Correlator {
    bins: usize,
    forward: Arc<dyn Fft<f64>>,
    inverse: Arc<dyn Fft<f64>>,
}

/// The spectra of the tile side of many descriptors: per descriptor `F(m)`, `F(m b)`,
/// `F(m b²)`, and the number of valid bins.
pub struct TileSpectra {
    bins: usize,
    spectra: Vec<Complex64>,
    valid: Vec<usize>,
}

impl TileSpectra {
    fn of(&self, i: usize) -> [&[Complex64]; 3] {
        let s = &self.spectra[3 * i * self.bins..3 * (i + 1) * self.bins];
        [&s[..self.bins], &s[self.bins..2 * self.bins], &s[2 * self.bins..]]
    }
}

/// The query side: `F(m a²)`, `F(m a)`, `F(m)` and the number of valid bins.
pub struct QuerySpectra {
    parts: [Vec<Complex64>; 3],
    valid: usize,
}

impl Correlator {
    pub fn new(bins: usize) -> Correlator {
        let mut planner = FftPlanner::new();
        Correlator { bins, forward: planner.plan_fft_forward(bins), inverse: planner.plan_fft_inverse(bins) }
    }

    fn spectrum(&self, values: impl Iterator<Item = f64>) -> Vec<Complex64> {
        let mut s: Vec<Complex64> = values.map(|v| Complex64::new(v, 0.0)).collect();
        self.forward.process(&mut s);
        s
    }

    /// The three parts of one descriptor, `f` of each valid value (0 where empty).
    fn parts(&self, d: &[f32], f: [fn(f64) -> f64; 3]) -> [Vec<Complex64>; 3] {
        assert_eq!(d.len(), self.bins, "a descriptor of {} bins for a {}-bin correlator", d.len(), self.bins);
        f.map(|f| self.spectrum(d.iter().map(|&v| if v == EMPTY { 0.0 } else { f(v as f64) })))
    }

    /// The tile-side spectra of the rows of `descriptors` (row-major, `bins` per row).
    pub fn tiles(&self, descriptors: &[f32]) -> TileSpectra {
        use rayon::prelude::*;
        let rows: Vec<&[f32]> = descriptors.chunks_exact(self.bins).collect();
        let parts: Vec<([Vec<Complex64>; 3], usize)> =
            rows.par_iter().map(|d| (self.parts(d, [|_| 1.0, |v| v, |v| v * v]), valid(d))).collect();
        let valid = parts.iter().map(|p| p.1).collect();
        let spectra = parts.into_iter().flat_map(|(p, _)| p.into_iter().flatten()).collect();
        TileSpectra { bins: self.bins, spectra, valid }
    }

    pub fn query(&self, d: &[f32]) -> QuerySpectra {
        QuerySpectra { parts: self.parts(d, [|v| v * v, |v| v, |_| 1.0]), valid: valid(d) }
    }

    /// The shift distance (see [`shift_distance`]) of the query to tile `i`,
    /// with the shift; `scratch` holds `bins` values between calls.
    pub fn distance(
        &self,
        q: &QuerySpectra,
        tiles: &TileSpectra,
        i: usize,
        scratch: &mut Vec<Complex64>,
    ) -> Option<(f32, usize)> {
        let need = min_overlap(q.valid, tiles.valid[i])?;
        let [b1, b2, b3] = tiles.of(i);
        let [a1, a2, a3] = &q.parts;
        scratch.clear();
        scratch.extend((0..self.bins).map(|f| {
            let sum = a1[f].conj() * b1[f] - 2.0 * a2[f].conj() * b2[f] + a3[f].conj() * b3[f];
            let count = a3[f].conj() * b1[f];
            sum + Complex64::i() * count
        }));
        self.inverse.process(scratch);
        let n = self.bins as f64;
        let mut best: Option<(f64, usize)> = None;
        for (k, z) in scratch.iter().enumerate() {
            let count = (z.im / n).round();
            if count >= need as f64 {
                let d = (z.re / n).max(0.0) / count;
                if best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, k));
                }
            }
        }
        best.map(|(d, k)| (d.sqrt() as f32, k))
    }
}

/// Valid (non-empty) bins of a descriptor.
pub fn valid(d: &[f32]) -> usize {
    d.iter().filter(|&&v| v != EMPTY).count()
}

/// The bins a shift must pair for descriptors with `a` and `b` valid bins; `None` when either
/// has none.
pub fn min_overlap(a: usize, b: usize) -> Option<usize> {
    (a > 0 && b > 0).then(|| ((MIN_OVERLAP * a.max(b) as f32).ceil() as usize).max(1))
}

/// The share of the denser descriptor's valid bins that a shift must pair to count: without
/// it, a tile that sees few buildings would match any scan on the few bins that line up by
/// chance (on a simulated drive, a share of the sparser descriptor's bins let such tiles take
/// most of the top-1 places).
pub const MIN_OVERLAP: f32 = 0.5;

/// The RMS shift distance of two descriptors and the shift that gives it: the smallest, over
/// circular shifts k, root mean square of `a[i] - b[(i + k) mod n]` over the bins valid in
/// both, among the shifts where those bins are at least [`MIN_OVERLAP`] of the denser
/// descriptor's valid bins; `None` when no shift qualifies (for instance when either side sees
/// no building). Ties go to the smaller shift.
pub fn shift_distance(a: &[f32], b: &[f32]) -> Option<(f32, usize)> {
    assert_eq!(a.len(), b.len(), "descriptors of different sizes");
    let n = a.len();
    let need = min_overlap(valid(a), valid(b))?;
    let mut best: Option<(f32, usize)> = None;
    for k in 0..n {
        let (mut sum, mut count) = (0.0f64, 0usize);
        for (i, &x) in a.iter().enumerate() {
            let y = b[(i + k) % n];
            if x != EMPTY && y != EMPTY {
                sum += ((x - y) as f64).powi(2);
                count += 1;
            }
        }
        if count >= need {
            let d = (sum / count as f64).sqrt() as f32;
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, k));
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;

    #[test]
    fn the_correlation_gives_the_direct_shift_distance() {
        let mut rng = Rng::new(7);
        let bins = 360;
        let c = Correlator::new(bins);
        let mut row = |empty: f64| -> Vec<f32> {
            (0..bins).map(|_| if rng.unit() < empty { EMPTY } else { (0.1 + rng.unit() * 49.9) as f32 }).collect()
        };
        let rows: Vec<Vec<f32>> = [0.0, 0.3, 0.7, 0.95, 1.0].iter().map(|&e| row(e)).collect();
        let tiles = c.tiles(&rows.concat());
        let mut scratch = Vec::new();
        for a in &rows {
            let q = c.query(a);
            for (i, b) in rows.iter().enumerate() {
                let direct = shift_distance(a, b);
                let fast = c.distance(&q, &tiles, i, &mut scratch);
                match (direct, fast) {
                    (None, None) => {}
                    (Some((d, k)), Some((f, j))) => {
                        assert!((d - f).abs() < 1e-3, "{d} vs {f}");
                        // the same shift, or one at the same distance
                        assert!(k == j || (shift_distance_at(a, b, j) - d).abs() < 1e-3, "shift {k} vs {j}");
                    }
                    other => panic!("{other:?}"),
                }
            }
        }
    }

    fn shift_distance_at(a: &[f32], b: &[f32], k: usize) -> f32 {
        let n = a.len();
        let pairs: Vec<f32> = (0..n)
            .filter(|&i| a[i] != EMPTY && b[(i + k) % n] != EMPTY)
            .map(|i| (a[i] - b[(i + k) % n]).powi(2))
            .collect();
        (pairs.iter().sum::<f32>() / pairs.len() as f32).sqrt()
    }
}
