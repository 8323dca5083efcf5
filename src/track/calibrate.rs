//! The likelihood's temperature, fitted on drives with known positions (validation drives, never
//! the test): the filter is run over the drive at each temperature of a log-spaced grid around
//! the scores' natural unit, and the temperature that keeps the most frames within 5 m wins.
//! (Calibrating the scores of single frames instead, a softmax over the tiles, gives a much
//! colder temperature: it treats the frames as independent, and a filter so sharp follows every
//! wrong top-1 of a run of them.)

use serde::Serialize;

/// The grid: the unit times 10^e, e from −2 to 1 in steps of 1/8.
pub fn temperature_grid(unit: f64) -> Vec<f64> {
    (0..=24).map(|i| unit * 10f64.powf(-2.0 + i as f64 / 8.0)).collect()
}

/// The median spread (best minus worst finite score) of the frames' top-K lists: the scores'
/// natural unit (cosine similarity for OPAL, metres or counts for the baselines).
pub fn median_spread<'a>(tops: impl IntoIterator<Item = &'a [(usize, f32)]>) -> Option<f64> {
    let mut v: Vec<f64> = tops
        .into_iter()
        .filter_map(|t| {
            let finite = t.iter().map(|s| s.1 as f64).filter(|s| s.is_finite());
            let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |a, s| (a.0.min(s), a.1.max(s)));
            (hi > lo).then_some(hi - lo)
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// The fitted temperature, with what each tried gave.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Fit {
    pub temperature: f64,
    /// The share of frames within 5 m at that temperature.
    pub within_5m: f64,
    /// Every temperature tried and its share.
    pub tried: Vec<[f64; 2]>,
}

/// The best of `tried` (temperature, share within 5 m): the highest share, ties to the colder.
pub fn best_of(tried: Vec<[f64; 2]>) -> Option<Fit> {
    let best = tried.iter().copied().reduce(|a, b| if b[1] > a[1] || (b[1] == a[1] && b[0] < a[0]) { b } else { a })?;
    Some(Fit { temperature: best[0], within_5m: best[1], tried })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_spans_three_decades_and_the_best_share_wins() {
        let g = temperature_grid(0.2);
        assert_eq!(g.len(), 25);
        assert!((g[0] - 0.002).abs() < 1e-12 && (g[24] - 2.0).abs() < 1e-9 && (g[16] - 0.2).abs() < 1e-12);
        let fit = best_of(vec![[0.1, 0.5], [0.2, 0.9], [0.05, 0.9], [0.4, 0.7]]).unwrap();
        assert_eq!((fit.temperature, fit.within_5m), (0.05, 0.9));
        assert!(best_of(Vec::new()).is_none());
        let tops =
            [vec![(0, 0.9), (1, 0.5)], vec![(0, 0.8), (1, 0.7), (2, f32::NEG_INFINITY)], vec![(0, 1.0), (1, 0.8)]];
        assert!((median_spread(tops.iter().map(Vec::as_slice)).unwrap() - 0.2).abs() < 1e-6);
    }
}
