//! The motion between frames a tracker moves its belief by: how far the vehicle went and how
//! much it turned, from poses (KITTI odometry, OXTS, a trajectory with headings) or from the
//! scans ([`super::icp`]); a stated drift added for experiments; and the drift of an odometry
//! measured against the true track.

use super::graph::wrap;
use crate::error::{Error, Result};

/// The vehicle's pose in the plane: metres in a fixed frame and its heading (counter-clockwise
/// from the frame's x axis).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Planar {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// The motion from one frame to the next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    /// The chord's length, negative when the vehicle moved backwards.
    pub metres: f64,
    /// The heading's change, radians counter-clockwise.
    pub turn: f64,
    /// The distance's noise (standard deviation, metres) where the odometry could not measure
    /// it and `metres` is a stand-in; `None`: measured, the filter's own noise applies.
    pub unmeasured_sd: Option<f64>,
    /// The turn's noise (radians) where the odometry could not measure it and `turn` is a
    /// stand-in; `None`: measured.
    pub unmeasured_turn_sd: Option<f64>,
}

impl Motion {
    pub const STILL: Motion = Motion { metres: 0.0, turn: 0.0, unmeasured_sd: None, unmeasured_turn_sd: None };

    /// The motion from `a` to `b`.
    pub fn between(a: Planar, b: Planar) -> Motion {
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        let forward = dx * a.yaw.cos() + dy * a.yaw.sin();
        Motion { metres: dx.hypot(dy).copysign(forward), turn: wrap(b.yaw - a.yaw), ..Motion::STILL }
    }

    /// The motion of a relative transform (the next frame in this one's vehicle frame: x
    /// forward, y left): its planar chord and yaw.
    pub fn of_transform(t: &crate::geo::positions::Pose) -> Motion {
        Motion { metres: t.t[0].hypot(t.t[1]).copysign(t.t[0]), turn: t.r[1][0].atan2(t.r[0][0]), ..Motion::STILL }
    }

    /// `p` moved by this motion (the chord leaves at half the turn, as on a circular arc).
    pub fn apply(self, p: Planar) -> Planar {
        let h = p.yaw + self.turn / 2.0;
        Planar { x: p.x + self.metres * h.cos(), y: p.y + self.metres * h.sin(), yaw: wrap(p.yaw + self.turn) }
    }
}

/// A systematic odometry error: distances scaled by `1 + scale`, and the heading turning by
/// `deg_per_100m` degrees per 100 m driven (`--odometry-noise SCALE:DEG_PER_100M`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drift {
    pub scale: f64,
    pub deg_per_100m: f64,
}

impl Drift {
    /// `SCALE:DEG_PER_100M`, e.g. `0.02:1` (2 % long, 1° per 100 m to the left).
    pub fn parse(s: &str) -> Result<Drift> {
        let bad = || Error::Usage(format!("odometry noise {s:?}: expected SCALE:DEG_PER_100M, e.g. 0.02:1"));
        let (a, b) = s.split_once(':').ok_or_else(bad)?;
        let n = |v: &str| v.trim().parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(bad);
        Ok(Drift { scale: n(a)?, deg_per_100m: n(b)? })
    }

    pub fn apply(self, m: Motion) -> Motion {
        Motion {
            metres: m.metres * (1.0 + self.scale),
            turn: m.turn + self.deg_per_100m.to_radians() * m.metres.abs() / 100.0,
            unmeasured_sd: m.unmeasured_sd.map(|sd| sd * (1.0 + self.scale)),
            unmeasured_turn_sd: m.unmeasured_turn_sd,
        }
    }
}

/// How far an odometry drifts from the truth: over every stretch of [`DRIFT_SEGMENT_M`] of true
/// driving, the end of the integrated odometry against the true end, per 100 m.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DriftStats {
    /// Mean position error per 100 m driven, metres (a percentage of the distance).
    pub metres_per_100m: f64,
    /// Mean heading error per 100 m driven, degrees.
    pub degrees_per_100m: f64,
    /// Stretches measured.
    pub segments: usize,
}

/// The stretch [`drift`] measures over, as KITTI's odometry benchmark's shortest.
pub const DRIFT_SEGMENT_M: f64 = 100.0;

/// The drift of `motions` (`motions[i]`: frame `i` to `i + 1`) against the true poses `truth`
/// (one per frame); `None` when the drive is shorter than one stretch.
pub fn drift(motions: &[Motion], truth: &[Planar]) -> Option<DriftStats> {
    let n = truth.len().min(motions.len() + 1);
    let mut driven = vec![0.0; n];
    for i in 1..n {
        driven[i] = driven[i - 1] + (truth[i].x - truth[i - 1].x).hypot(truth[i].y - truth[i - 1].y);
    }
    let (mut pos, mut head, mut segments) = (0.0, 0.0, 0usize);
    for i in 0..n {
        let Some(j) = (i + 1..n).find(|&j| driven[j] - driven[i] >= DRIFT_SEGMENT_M) else {
            break;
        };
        let start = Planar { x: 0.0, y: 0.0, yaw: 0.0 };
        let end = motions[i..j].iter().fold(start, |p, m| m.apply(p));
        // the true end in frame i's vehicle frame
        let (dx, dy) = (truth[j].x - truth[i].x, truth[j].y - truth[i].y);
        let (s, c) = truth[i].yaw.sin_cos();
        let (tx, ty) = (c * dx + s * dy, -s * dx + c * dy);
        let per = 100.0 / (driven[j] - driven[i]);
        pos += (end.x - tx).hypot(end.y - ty) * per;
        head += wrap(end.yaw - (truth[j].yaw - truth[i].yaw)).abs().to_degrees() * per;
        segments += 1;
    }
    (segments > 0).then(|| DriftStats {
        metres_per_100m: pos / segments as f64,
        degrees_per_100m: head / segments as f64,
        segments,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A drive around a circle of radius 50 m, 2 m per frame.
    fn circle(frames: usize) -> Vec<Planar> {
        (0..frames)
            .map(|i| {
                let a = i as f64 * 2.0 / 50.0;
                Planar { x: 50.0 * a.sin(), y: 50.0 - 50.0 * a.cos(), yaw: a }
            })
            .collect()
    }

    #[test]
    fn motions_between_poses_integrate_back_to_the_poses() {
        let truth = circle(200);
        let motions: Vec<Motion> = truth.windows(2).map(|w| Motion::between(w[0], w[1])).collect();
        let end = motions.iter().fold(truth[0], |p, m| m.apply(p));
        assert!((end.x - truth[199].x).abs() < 1e-9 && (end.y - truth[199].y).abs() < 1e-9);
        let d = drift(&motions, &truth).unwrap();
        assert!(d.metres_per_100m < 1e-9 && d.degrees_per_100m < 1e-9, "{d:?}");
        // backwards: negative distances
        let back = Motion::between(truth[1], truth[0]);
        assert!(back.metres < 0.0);
    }

    #[test]
    fn a_stated_drift_is_measured_as_stated() {
        let truth = circle(200);
        let drifted = Drift::parse("0.0:2").unwrap();
        let motions: Vec<Motion> = truth.windows(2).map(|w| drifted.apply(Motion::between(w[0], w[1]))).collect();
        let d = drift(&motions, &truth).unwrap();
        // 2° per 100 m of heading: measured over stretches just over 100 m
        assert!((d.degrees_per_100m - 2.0).abs() < 0.05, "{d:?}");
        let scaled = Drift::parse("0.05:0").unwrap();
        let motions: Vec<Motion> = truth.windows(2).map(|w| scaled.apply(Motion::between(w[0], w[1]))).collect();
        let d = drift(&motions, &truth).unwrap();
        // the ends 5 % of the chord apart: on this circle a 100 m arc has a chord of
        // 100 sin(1) m
        assert!((d.metres_per_100m - 5.0 * 1f64.sin()).abs() < 0.1, "{d:?}");
        assert!(Drift::parse("2").is_err() && Drift::parse("a:1").is_err());
    }
}
