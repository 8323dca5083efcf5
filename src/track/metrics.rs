//! How well a drive was tracked: the share of frames within 5 m and 10 m, overall and after the
//! first fix; the distance driven to the first fix; after a kidnap, the distance driven to
//! recover; and the single-scan top-1's shares beside them.

use serde::Serialize;

/// A fix: the estimate within this of the truth...
pub const FIX_M: f64 = 10.0;
/// ...and staying so for this much driving.
pub const FIX_HOLD_M: f64 = 50.0;

/// The first frame from `from` on after which every estimate stays within [`FIX_M`] for
/// [`FIX_HOLD_M`] of driving (`driven`: metres driven up to each frame); `None` if there is
/// none, or too little drive is left to tell.
pub fn first_fix(errors: &[f64], driven: &[f64], from: usize) -> Option<usize> {
    let n = errors.len();
    (from..n).find(|&i| {
        let hold = (i..n).take_while(|&j| driven[j] - driven[i] <= FIX_HOLD_M);
        let mut last = i;
        for j in hold {
            if errors[j] > FIX_M || errors[j].is_nan() {
                return false;
            }
            last = j;
        }
        // the stretch held must reach the hold distance (or the next frame beyond it)
        last + 1 < n || driven[last] - driven[i] >= FIX_HOLD_M
    })
}

/// The share of `errors` at most `m` metres (NaN: no estimate, a miss).
pub fn share_within(errors: &[f64], m: f64) -> f64 {
    if errors.is_empty() {
        return 0.0;
    }
    errors.iter().filter(|&&e| e <= m).count() as f64 / errors.len() as f64
}

/// Recovery from a kidnap.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Recovery {
    /// The frame (of the track) from which the scans were replaced.
    pub frame: i32,
    /// By the scans this many frames later.
    pub offset: usize,
    /// Metres driven from the kidnap to the fix after it (`None`: never recovered).
    pub recovered_after_m: Option<f64>,
}

/// The figures of a tracked drive with known positions.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackMetrics {
    pub frames: usize,
    pub driven_m: f64,
    pub within_5m: f64,
    pub within_10m: f64,
    /// Metres driven to the first fix, and its frame (`None`: never fixed).
    pub first_fix_m: Option<f64>,
    pub first_fix_frame: Option<i32>,
    /// Shares from the first fix on (`None` without one).
    pub after_fix_within_5m: Option<f64>,
    pub after_fix_within_10m: Option<f64>,
    /// The single-scan top-1's shares.
    pub single_within_5m: f64,
    pub single_within_10m: f64,
    pub kidnap: Option<Recovery>,
}

impl TrackMetrics {
    /// The metrics of a drive: per frame its number, the tracked and the single-scan errors
    /// and the metres driven up to it; `kidnap`: the track's index of the kidnapped frame and
    /// the offset.
    pub fn of(frames: &[i32], errors: &[f64], single: &[f64], driven: &[f64], kidnap: Option<(usize, usize)>) -> Self {
        let fix = first_fix(errors, driven, 0);
        let after = |m: f64| fix.map(|f| share_within(&errors[f..], m));
        let kidnap = kidnap.map(|(k, offset)| Recovery {
            frame: frames[k],
            offset,
            recovered_after_m: first_fix(errors, driven, k).map(|f| driven[f] - driven[k]),
        });
        TrackMetrics {
            frames: frames.len(),
            driven_m: driven.last().copied().unwrap_or(0.0),
            within_5m: share_within(errors, 5.0),
            within_10m: share_within(errors, 10.0),
            first_fix_m: fix.map(|f| driven[f]),
            first_fix_frame: fix.map(|f| frames[f]),
            after_fix_within_5m: after(5.0),
            after_fix_within_10m: after(10.0),
            single_within_5m: share_within(single, 5.0),
            single_within_10m: share_within(single, 10.0),
            kidnap,
        }
    }

    /// Two columns, single scans and tracked, one row per figure.
    pub fn table(&self) -> String {
        let pct = |v: f64| format!("{:5.1} %", 100.0 * v);
        let opt = |v: Option<f64>, f: &dyn Fn(f64) -> String| v.map_or("    -".to_string(), f);
        let m = |v: f64| format!("{v:5.0} m");
        let mut s = format!("{:<28} {:>10} {:>10}\n", "", "single", "tracked");
        s += &format!("{:<28} {:>10} {:>10}\n", "frames within 5 m", pct(self.single_within_5m), pct(self.within_5m));
        s +=
            &format!("{:<28} {:>10} {:>10}\n", "frames within 10 m", pct(self.single_within_10m), pct(self.within_10m));
        s += &format!("{:<28} {:>10} {:>10}\n", "within 5 m after first fix", "", opt(self.after_fix_within_5m, &pct));
        s += &format!("{:<28} {:>10} {:>10}\n", "driven to first fix", "", opt(self.first_fix_m, &m));
        if let Some(k) = &self.kidnap {
            let what = format!("recovered after kidnap @{}", k.frame);
            s += &format!("{:<28} {:>10} {:>10}\n", what, "", opt(k.recovered_after_m, &m));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_fix_is_the_first_frame_that_holds_for_50_m() {
        // 4 m per frame; within 10 m from frame 5 on but for frame 9 (a 20 m miss)
        let driven: Vec<f64> = (0..60).map(|i| 4.0 * i as f64).collect();
        let mut errors = vec![30.0; 60];
        for e in &mut errors[5..] {
            *e = 3.0;
        }
        errors[9] = 20.0;
        // a kidnap at 30: lost for 3 frames, then fixed again
        for e in &mut errors[30..33] {
            *e = 200.0;
        }
        assert_eq!(first_fix(&errors, &driven, 0), Some(10));
        let frames: Vec<i32> = (0..60).collect();
        let single = vec![3.0; 60];
        let m = TrackMetrics::of(&frames, &errors, &single, &driven, Some((30, 40)));
        assert_eq!((m.first_fix_m, m.first_fix_frame), (Some(40.0), Some(10)));
        assert_eq!(m.kidnap.unwrap().recovered_after_m, Some(12.0));
        assert!((m.within_5m - 51.0 / 60.0).abs() < 1e-12);
        assert!((m.after_fix_within_5m.unwrap() - 47.0 / 50.0).abs() < 1e-12);
        assert_eq!(m.single_within_5m, 1.0);
        // a fix too near the end to hold for 50 m does not count
        let mut late = vec![30.0; 60];
        for e in &mut late[55..] {
            *e = 1.0;
        }
        assert_eq!(first_fix(&late, &driven, 0), None);
        assert!(m.table().contains("recovered after kidnap @30"));
    }
}
