//! Odometry from the scans alone: each scan registered to the one before by point-to-plane ICP
//! on voxel grids, coarse to fine ([`LEVELS_M`]). At each level the previous scan is a plane
//! per voxel (the centroid and normal of all its points there, where they are flat), the scan
//! one point per voxel; each Gauss-Newton step pairs every point with the nearest plane in the
//! 3 x 3 x 3 voxels around it and minimises the Huber-weighted point-to-plane distances.

use crate::geo::positions::Pose;
use rayon::prelude::*;
use rustc_hash::FxHashMap as HashMap;

/// Voxel edges of the levels, coarse to fine (metres). The coarsest pairs points up to about
/// one and a half voxels apart, so a first guess may be 4-5 m off.
pub const LEVELS_M: [f64; 3] = [4.0, 2.0, 1.0];
/// Points used: beyond the vehicle's own body, within the range the scan resolves surfaces.
pub const MIN_RANGE_M: f64 = 3.0;
pub const MAX_RANGE_M: f64 = 60.0;
/// Gauss-Newton steps per level at most.
const ITERATIONS: usize = 25;
/// A level has converged when a step turns less than this and moves less than this.
const CONVERGED_RAD: f64 = 1e-5;
const CONVERGED_M: f64 = 1e-4;
/// Huber's threshold, in voxels.
const HUBER: f64 = 0.15;
/// The guess fits well unless its coarse energy is this many times the drive's typical one.
const WORSE_THAN_TYPICAL: f64 = 2.0;
/// How fast the typical energy follows the registrations.
const TYPICAL_FOLLOWS: f64 = 0.2;
/// Headings, evenly spread, the coarsest level also starts from (standing still and at the
/// guess's speed).
pub const TURNS: usize = 12;
/// The prior's weight per pair, against a point-to-plane distance squared (m²): a pose one
/// metre (or radian) off its guess costs what a thousandth of a metre per pair does.
const PRIOR: f64 = 1e-5;
/// Pairs a registration needs at the finest level to count.
pub const MIN_PAIRS: usize = 100;
/// The finest level's point-to-plane RMS (in voxels) above which a registration fails.
const MAX_RMS: f64 = 0.5;
/// The horizontal constraint ([`Registered::horizontal`]) under which a registration is blind
/// to the horizontal motion: the equivalent of fewer than 1 % of the pairs on walls square to
/// the direction it constrains least.
pub const BLIND_BELOW: f64 = 0.01;
/// The yaw constraint ([`Registered::yaw`], m²) under which a registration is blind to the
/// turn: the equivalent of fewer than 1 % of the pairs on walls 10 m along them (ground alone
/// turns freely about the vertical).
pub const YAW_BLIND_BELOW: f64 = 1.0;
/// A start turned by one of [`TURNS`] headings is taken over the guess's only where its coarse
/// fit costs at most this share of the guess's: a symmetric scene (open ground, a straight
/// street between parallel walls) fits turned, or turned round, about as well as straight.
const TURNED_FITS_BETTER: f64 = 0.75;

use super::linalg::{apply, cross, dot, jacobi_eigen, rotation, solve6, sub, V3};

type Key = (i32, i32, i32);

fn key(p: V3, voxel: f64) -> Key {
    ((p[0] / voxel).floor() as i32, (p[1] / voxel).floor() as i32, (p[2] / voxel).floor() as i32)
}

fn around(k: Key) -> impl Iterator<Item = Key> {
    (0..27).map(move |i| (k.0 + i % 3 - 1, k.1 + i / 3 % 3 - 1, k.2 + i / 9 - 1))
}

/// What a voxel holds of a scan: its first point in the scan's order (the one a registered scan
/// keeps, as KISS-ICP does) and the moments of all its points (for the reference's plane).
/// Moments add up, so a coarser voxel is the sum of the finer ones it holds.
#[derive(Clone, Copy)]
struct Cell {
    first: (usize, V3),
    n: u32,
    sum: V3,
    outer: [[f64; 3]; 3],
}

impl Cell {
    fn empty(first: (usize, V3)) -> Cell {
        Cell { first, n: 0, sum: [0.0; 3], outer: [[0.0; 3]; 3] }
    }

    fn add(&mut self, q: V3) {
        self.n += 1;
        for i in 0..3 {
            self.sum[i] += q[i];
            for j in 0..3 {
                self.outer[i][j] += q[i] * q[j];
            }
        }
    }

    fn merge(&mut self, o: &Cell) {
        if o.first.0 < self.first.0 {
            self.first = o.first;
        }
        self.n += o.n;
        for i in 0..3 {
            self.sum[i] += o.sum[i];
            for j in 0..3 {
                self.outer[i][j] += o.outer[i][j];
            }
        }
    }

    /// The centroid and the normal of the voxel's points, where it holds enough of them and
    /// they are flat.
    fn plane(&self) -> Option<(V3, V3)> {
        if self.n < PLANE_POINTS {
            return None;
        }
        let n = self.n as f64;
        let mean = self.sum.map(|c| c / n);
        let cov = [0, 1, 2].map(|i| [0, 1, 2].map(|j| self.outer[i][j] / n - mean[i] * mean[j]));
        plane_normal(cov).map(|normal| (mean, normal))
    }
}

/// The cells of `points` (x, y, z, intensity) within the range in voxels of edge `voxel`.
fn cells(points: &[[f32; 4]], voxel: f64) -> HashMap<Key, Cell> {
    let mut cells: HashMap<Key, Cell> = HashMap::default();
    for (i, q) in in_range(points).enumerate() {
        cells.entry(key(q, voxel)).or_insert_with(|| Cell::empty((i, q))).add(q);
    }
    cells
}

/// The cells of voxels twice the edge of `fine`'s.
fn coarser(fine: &HashMap<Key, Cell>) -> HashMap<Key, Cell> {
    let mut out: HashMap<Key, Cell> = HashMap::default();
    for (k, c) in fine {
        let up = (k.0.div_euclid(2), k.1.div_euclid(2), k.2.div_euclid(2));
        out.entry(up).and_modify(|e| e.merge(c)).or_insert(*c);
    }
    out
}

/// One point per voxel of `cells`: each voxel's first, in voxel order.
fn samples(cells: &HashMap<Key, Cell>) -> Vec<V3> {
    let mut v: Vec<(Key, V3)> = cells.iter().map(|(k, c)| (*k, c.first.1)).collect();
    v.sort_by_key(|e| e.0);
    v.into_iter().map(|e| e.1).collect()
}

/// A previous scan at one level: a plane per voxel, by voxel.
pub struct Target {
    voxel: f64,
    planes: HashMap<Key, (V3, V3)>,
}

/// Points a voxel needs for its plane.
const PLANE_POINTS: u32 = 5;

impl Target {
    /// The planes of `cells`, voxels of edge `voxel`.
    fn new(cells: &HashMap<Key, Cell>, voxel: f64) -> Target {
        Target { voxel, planes: cells.iter().filter_map(|(k, c)| c.plane().map(|p| (*k, p))).collect() }
    }

    /// The plane whose centroid is nearest `p` within one and a half voxels.
    fn nearest(&self, p: V3) -> Option<(V3, V3)> {
        let reach = 1.5 * self.voxel;
        around(key(p, self.voxel))
            .filter_map(|k| self.planes.get(&k).copied())
            .map(|(q, n)| (q, n, dot(sub(q, p), sub(q, p))))
            .filter(|e| e.2 <= reach * reach)
            .min_by(|a, b| a.2.total_cmp(&b.2))
            .map(|(q, n, _)| (q, n))
    }
}

/// The points of a scan (x, y, z, intensity) within the range, as f64.
fn in_range(points: &[[f32; 4]]) -> impl Iterator<Item = V3> + '_ {
    points.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]).filter(|q| {
        let r = q[0].hypot(q[1]);
        (MIN_RANGE_M..=MAX_RANGE_M).contains(&r) && q[2].is_finite()
    })
}

/// The unit normal of a covariance's plane (its least eigenvector), if the points are flat
/// enough (the least eigenvalue under a third of the middle one).
fn plane_normal(c: [[f64; 3]; 3]) -> Option<V3> {
    let (vals, vecs) = jacobi_eigen(c);
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| vals[a].total_cmp(&vals[b]));
    (vals[order[0]] < vals[order[1]] / 3.0).then(|| [vecs[0][order[0]], vecs[1][order[0]], vecs[2][order[0]]])
}

/// Points per parallel chunk of a Gauss-Newton step.
const CHUNK: usize = 512;

/// The normal equations of a Gauss-Newton step, summed over pairs.
#[derive(Default)]
struct Normal {
    h: [[f64; 6]; 6],
    g: [f64; 6],
    n: usize,
    sq: f64,
}

impl Normal {
    /// The pair of `q` (a scan point where the pose puts it) and `m` (the reference's, with its
    /// normal), Huber-weighted beyond `huber`.
    fn add(&mut self, q: V3, m: V3, normal: V3, huber: f64) {
        let r = dot(normal, sub(q, m));
        let w = if r.abs() <= huber { 1.0 } else { huber / r.abs() };
        let c = cross(q, normal);
        let j = [c[0], c[1], c[2], normal[0], normal[1], normal[2]];
        for a in 0..6 {
            for b in 0..6 {
                self.h[a][b] += w * j[a] * j[b];
            }
            self.g[a] -= w * j[a] * r;
        }
        self.n += 1;
        self.sq += r * r;
    }

    fn merge(mut self, o: Normal) -> Normal {
        for a in 0..6 {
            for b in 0..6 {
                self.h[a][b] += o.h[a][b];
            }
            self.g[a] += o.g[a];
        }
        self.n += o.n;
        self.sq += o.sq;
        self
    }
}

/// How far `t` is from `guess`, to first order: the rotation vector and the translation of
/// `t guess^-1`.
fn deviation(t: &Pose, guess: &Pose) -> [f64; 6] {
    let d = t.then(&guess.inverse());
    let r = d.r;
    [(r[2][1] - r[1][2]) / 2.0, (r[0][2] - r[2][0]) / 2.0, (r[1][0] - r[0][1]) / 2.0, d.t[0], d.t[1], d.t[2]]
}

/// One level's registration of `source` to `target` from `guess`: the pose, the final pairs and
/// point-to-plane RMS (metres), and how well the pairs pin the horizontal motion and the turn
/// down ([`horizontal_constraint`] and [`yaw_constraint`] of the last step's normal equations). A weak prior ([`PRIOR`] per pair) holds the pose to the
/// guess along what the scans cannot tell (along a street with no walls across it, all of the
/// horizontal motion), and costs nothing where they can.
fn register_level(source: &[V3], target: &Target, guess: Pose) -> (Pose, usize, f64, [f64; 2]) {
    let mut t = guess;
    let huber = HUBER * target.voxel;
    let (mut pairs, mut rms, mut constraints) = (0, f64::INFINITY, [0.0; 2]);
    for _ in 0..ITERATIONS {
        let Normal { mut h, mut g, n, sq } = source
            .par_chunks(CHUNK)
            .map(|chunk| {
                let mut acc = Normal::default();
                for &p in chunk {
                    let q = apply(&t, p);
                    if let Some((m, normal)) = target.nearest(q) {
                        acc.add(q, m, normal, huber);
                    }
                }
                acc
            })
            .reduce(Normal::default, Normal::merge);
        (pairs, rms) = (n, (sq / n.max(1) as f64).sqrt());
        constraints = [horizontal_constraint(&h, n), yaw_constraint(&h, n)];
        if n < 6 {
            break;
        }
        let lambda = PRIOR * n as f64;
        let dev = deviation(&t, &guess);
        for a in 0..6 {
            h[a][a] += lambda;
            g[a] -= lambda * dev[a];
        }
        let Some(d) = solve6(h, g) else {
            break;
        };
        let step = Pose { r: rotation([d[0], d[1], d[2]]), t: [d[3], d[4], d[5]] };
        t = step.then(&t);
        if dot([d[0], d[1], d[2]], [d[0], d[1], d[2]]).sqrt() < CONVERGED_RAD
            && dot([d[3], d[4], d[5]], [d[3], d[4], d[5]]).sqrt() < CONVERGED_M
        {
            break;
        }
    }
    (t, pairs, rms, constraints)
}

/// How well `n` pairs with the normal equations `h` pin the horizontal translation down: the
/// least eigenvalue of its 2 x 2 block per pair, the mean squared horizontal component of the
/// (Huber-weighted) normals along the direction they constrain least. Near 0 where the scans
/// see only ground (no horizontal motion can be told) or only walls along the street (no motion
/// along it); the share of pairs on walls facing that direction where there are walls both
/// ways (1/2 for a scan of walls only, facing every way alike).
fn horizontal_constraint(h: &[[f64; 6]; 6], n: usize) -> f64 {
    let (a, b, c) = (h[3][3], h[3][4], h[4][4]);
    let least = (a + c) / 2.0 - (((a - c) / 2.0).powi(2) + b * b).sqrt();
    least.max(0.0) / n.max(1) as f64
}

/// How well `n` pairs with the normal equations `h` pin the turn down: the yaw's diagonal per
/// pair, the mean squared (Huber-weighted) lever arm of the pairs about the vertical axis
/// (m²). 0 for ground alone.
fn yaw_constraint(h: &[[f64; 6]; 6], n: usize) -> f64 {
    h[2][2].max(0.0) / n.max(1) as f64
}

/// A scan prepared for registration, as the scan registered and as the reference of the next:
/// at every level its sampled points and its planes.
pub struct Prepared {
    samples: Vec<Vec<V3>>,
    planes: Vec<Target>,
}

impl Prepared {
    /// `points` (x, y, z, intensity) within the range, voxelised once at the finest level; each
    /// coarser level (twice the edge) merges the voxels of the one below.
    pub fn new(points: &[[f32; 4]]) -> Prepared {
        let finest = LEVELS_M.len() - 1;
        let mut levels = vec![cells(points, LEVELS_M[finest])];
        for _ in 0..finest {
            levels.push(coarser(levels.last().expect("the finest level")));
        }
        levels.reverse();
        Prepared {
            samples: levels.iter().map(samples).collect(),
            planes: levels.iter().zip(LEVELS_M).map(|(c, v)| Target::new(c, v)).collect(),
        }
    }
}

/// How badly `t` fits `source` to `target`: each point's squared point-to-plane distance,
/// capped at two Huber thresholds, and a point with no plane within reach counts the cap.
fn energy(source: &[V3], target: &Target, t: &Pose) -> f64 {
    let cap = (2.0 * HUBER * target.voxel).powi(2);
    source
        .par_iter()
        .map(|&p| {
            let q = apply(t, p);
            target.nearest(q).map_or(cap, |(m, n)| dot(n, sub(q, m)).powi(2).min(cap))
        })
        .sum()
}

/// A scan registered to the one before.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registered {
    /// The scan's pose in the reference's frame.
    pub pose: Pose,
    /// The coarsest level's energy per point.
    pub energy: f64,
    /// [`horizontal_constraint`] at the finest level: under [`BLIND_BELOW`] the pose's
    /// horizontal motion is the prior's (the guess), not the scans'.
    pub horizontal: f64,
    /// [`yaw_constraint`] at the finest level: under [`YAW_BLIND_BELOW`] the turn is the
    /// prior's, not the scans'.
    pub yaw: f64,
}

impl Registered {
    /// Whether the scans could not tell the horizontal motion.
    pub fn blind(&self) -> bool {
        self.horizontal < BLIND_BELOW
    }

    /// Whether the scans could not tell the turn.
    pub fn turn_blind(&self) -> bool {
        self.yaw < YAW_BLIND_BELOW
    }
}

/// The pose of `scan` in `reference`'s frame (a point `p` of the scan is at `T p` in the
/// reference's), from the last motion `guess` and from straight on at its speed; `None` when the
/// finest level pairs fewer than [`MIN_PAIRS`] points or fits them badly (an empty or
/// featureless scan). Where neither fits as well as `typical` allows ([`WORSE_THAN_TYPICAL`];
/// always when there is no typical yet) the coarsest level also starts turned by each of
/// [`TURNS`] headings, standing still and at the guess's speed along half the turn (a simulated
/// drive turns at a junction, or U-turns, in one frame); the best of those goes on to the finer
/// levels where it fits clearly better than the guess ([`TURNED_FITS_BETTER`]).
pub fn register(scan: &Prepared, reference: &Prepared, guess: Pose, typical: Option<f64>) -> Option<Registered> {
    let (src, tgt) = (&scan.samples[0], &reference.planes[0]);
    let per_point = |e: f64| e / src.len().max(1) as f64;
    let fit = |g: Pose| {
        let t = register_level(src, tgt, g).0;
        (per_point(energy(src, tgt, &t)), t)
    };
    let best = |v: Vec<(f64, Pose)>| v.into_iter().min_by(|a, b| a.0.total_cmp(&b.0)).expect("at least one start");
    let speed = guess.t[0].hypot(guess.t[1]);
    let straight = Pose { r: Pose::IDENTITY.r, t: [speed, 0.0, 0.0] };
    let mut coarse = best(vec![fit(guess), fit(straight)]);
    if typical.is_none_or(|t| coarse.0 > WORSE_THAN_TYPICAL * t) {
        let turned = (0..TURNS).flat_map(|k| {
            let yaw = k as f64 * 2.0 * std::f64::consts::PI / TURNS as f64;
            let still = Pose::from_rpy(0.0, 0.0, yaw);
            let moving = Pose { t: [speed * (yaw / 2.0).cos(), speed * (yaw / 2.0).sin(), 0.0], ..still };
            [still, moving]
        });
        let turned = best(turned.map(fit).collect());
        if turned.0 <= TURNED_FITS_BETTER * coarse.0 {
            coarse = turned;
        }
    }
    let (mut t, mut pairs, mut rms, mut constraints) = (coarse.1, 0, f64::INFINITY, [0.0; 2]);
    for (src, tgt) in scan.samples.iter().zip(&reference.planes).skip(1) {
        (t, pairs, rms, constraints) = register_level(src, tgt, t);
    }
    let ok = pairs >= MIN_PAIRS && rms <= MAX_RMS * LEVELS_M[LEVELS_M.len() - 1];
    ok.then_some(Registered { pose: t, energy: coarse.0, horizontal: constraints[0], yaw: constraints[1] })
}

/// A registration whose horizontal step exceeds this many times the drive's typical step, plus
/// this many metres, is not trusted (a car does not go from its typical speed to several times
/// it in one frame; a registration of a featureless scene can slide far).
const MAX_STEP_TIMES_TYPICAL: (f64, f64) = (2.0, 2.0);

/// Scan-to-scan odometry along a drive: the last motion (the next registration's guess) and
/// how well the drive's registrations typically fit and how far they typically step (running
/// means of their coarse energy and of the horizontal step of those not blind to it).
#[derive(Debug, Clone)]
pub struct Odometer {
    last: Pose,
    typical: Option<f64>,
    typical_step: Option<f64>,
}

impl Default for Odometer {
    fn default() -> Odometer {
        Odometer { last: Pose::IDENTITY, typical: None, typical_step: None }
    }
}

impl Odometer {
    /// `scan` registered to `reference` ([`register`]); `None` when the registration fails or
    /// steps further than the typical step allows ([`MAX_STEP_TIMES_TYPICAL`]; then
    /// [`Odometer::last`] is still the last motion found).
    pub fn next(&mut self, scan: &Prepared, reference: &Prepared) -> Option<Registered> {
        let found = register(scan, reference, self.last, self.typical)?;
        let step = found.pose.t[0].hypot(found.pose.t[1]);
        if !self.plausible(step) {
            return None;
        }
        let follow = |typical: Option<f64>, v: f64| Some(typical.map_or(v, |t| t + TYPICAL_FOLLOWS * (v - t)));
        self.typical = follow(self.typical, found.energy);
        // a blind registration's step is its guess's: it says nothing of the drive's speed (and
        // ground alone from a standing start would teach a step of 0 that no later one passes)
        if !found.blind() {
            self.typical_step = follow(self.typical_step, step);
        }
        self.last = found.pose;
        Some(found)
    }

    /// Whether a horizontal step of `metres` is within what the drive's typical step allows.
    fn plausible(&self, metres: f64) -> bool {
        let (times, plus) = MAX_STEP_TIMES_TYPICAL;
        self.typical_step.is_none_or(|t| metres <= times * t + plus)
    }

    pub fn last(&self) -> Pose {
        self.last
    }
}

#[cfg(test)]
#[path = "icp_tests.rs"]
mod tests;
