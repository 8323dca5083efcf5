//! A Bayes filter over the road graph, as particles: each particle is a node of the graph and a
//! heading. Between frames every particle walks the odometry's distance along the graph
//! ([`RoadGraph::walk`]), turning as the odometry turned, with noise (a walk the road cuts short
//! is weighed by the distance it missed under that noise, so that particles do not pile up
//! where roads end); each frame's scores weigh
//! the particles through `exp((s - s_best) / T)` (sparse: the frame's top-K tiles and their
//! neighbours; every other node gets the K-th score) and are resampled. A share of the
//! particles is drawn anew from the frame's top-K each frame, more when the particles fit the
//! scans worse than they used to (augmented Monte Carlo localisation: Thrun, Burgard and Fox,
//! *Probabilistic Robotics*, §8.3.5), so the belief spreads again after a kidnap or off the
//! mapped roads instead of locking on a wrong road for ever.

use super::graph::{wrap, RoadGraph};
use super::motion::Motion;
use crate::util::rng::Rng;
use std::collections::HashMap;
use std::f64::consts::PI;

/// The filter's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterConfig {
    pub particles: usize,
    /// The likelihood's temperature, in the scores' unit (fit it on validation drives:
    /// [`super::calibrate`]).
    pub temperature: f64,
    /// The share of particles drawn anew from the frame's top-K at least and at most.
    pub inject_min: f64,
    pub inject_max: f64,
    /// The estimate leaves the cluster it follows only for one with this many times its
    /// particles (1: always the densest; hysteresis above it).
    pub switch_ratio: f64,
    pub seed: u64,
}

impl FilterConfig {
    pub fn new(temperature: f64, seed: u64) -> FilterConfig {
        FilterConfig {
            particles: PARTICLES,
            temperature,
            inject_min: 0.02,
            inject_max: 0.25,
            switch_ratio: SWITCH_RATIO,
            seed,
        }
    }
}

/// Particles by default.
pub const PARTICLES: usize = 2000;
/// The odometry's noise per frame: a share of the distance plus a constant (metres), and a
/// constant plus a share of the turn (radians).
pub const DISTANCE_SD: (f64, f64) = (0.05, 0.2);
pub const TURN_SD: (f64, f64) = (0.02, 0.05);
/// How fast the short- and long-term mean likelihoods follow (augmented MCL's α_fast, α_slow).
const ALPHA_FAST: f64 = 0.1;
const ALPHA_SLOW: f64 = 0.03;
/// The estimate is the mean of the particles within this radius of the densest spot; the
/// share of particles there is its confidence.
pub const CLUSTER_M: f64 = 10.0;
/// [`FilterConfig::switch_ratio`] by default, chosen on the validation drives with odometry
/// from the scans (docs/results/track.md): in a stretch the scans cannot place (open country),
/// the true cluster spreads while particles drawn anew gather at one look-alike place, and
/// without hysteresis the estimate jumps there and back.
pub const SWITCH_RATIO: f64 = 2.0;
/// A walk's chord sets the heading (half-way to it) when it is within this of the odometry's.
const ROAD_HEADING_WITHIN: f64 = PI / 4.0;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Particle {
    node: u32,
    heading: f64,
    /// Frames it has survived since it was drawn anew.
    age: u32,
    /// Whether it was in the estimate's cluster last frame (the hypothesis the estimate follows).
    followed: bool,
    /// The log-likelihood of its walks since it was last weighed: a walk the road cut short
    /// explains less of the odometry's distance than it measured.
    motion_ll: f64,
}

/// Where the filter believes the vehicle is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Metres in the graph's frame.
    pub xy: [f64; 2],
    /// Radians counter-clockwise from East.
    pub heading: f64,
    /// The share of the particles that count (those drawn anew this frame do not while others
    /// remain) within [`CLUSTER_M`] of `xy`.
    pub confidence: f64,
    /// Particles drawn anew this frame.
    pub injected: usize,
}

/// One frame's scores as log-likelihoods per node.
struct NodeScores {
    by_node: HashMap<u32, f64>,
    /// Every other node's.
    floor: f64,
    /// The scored nodes and their likelihoods summed up to each (a cumulative distribution, to
    /// draw new particles from by bisection).
    draws: Vec<(u32, f64)>,
}

impl NodeScores {
    /// `top` (index rows and scores, higher better; non-finite ones ignored) at temperature `t`;
    /// `None` when no score is finite.
    fn new(graph: &RoadGraph, top: &[(usize, f32)], t: f64) -> Option<NodeScores> {
        let finite: Vec<(u32, f64)> =
            top.iter().filter(|s| s.1.is_finite()).map(|&(row, s)| (graph.node_of_row[row], s as f64)).collect();
        let best = finite.iter().map(|s| s.1).fold(f64::NEG_INFINITY, f64::max);
        let worst = finite.iter().map(|s| s.1).fold(f64::INFINITY, f64::min);
        if finite.is_empty() {
            return None;
        }
        let mut by_node: HashMap<u32, f64> = HashMap::with_capacity(4 * finite.len());
        let mut direct: HashMap<u32, f64> = HashMap::with_capacity(finite.len());
        for &(node, s) in &finite {
            let ll = (s - best) / t;
            for n in std::iter::once(node).chain(graph.neighbours(node).iter().copied()) {
                let e = by_node.entry(n).or_insert(f64::NEG_INFINITY);
                *e = e.max(ll);
            }
            let e = direct.entry(node).or_insert(f64::NEG_INFINITY);
            *e = e.max(ll);
        }
        let mut draws: Vec<(u32, f64)> = direct.into_iter().map(|(n, ll)| (n, ll.exp())).collect();
        draws.sort_by_key(|d| d.0);
        let mut acc = 0.0;
        for d in &mut draws {
            acc += d.1;
            d.1 = acc;
        }
        Some(NodeScores { by_node, floor: (worst - best) / t, draws })
    }

    fn log_likelihood(&self, node: u32) -> f64 {
        self.by_node.get(&node).copied().unwrap_or(self.floor)
    }
}

/// The filter.
pub struct Filter<'g> {
    graph: &'g RoadGraph,
    cfg: FilterConfig,
    particles: Vec<Particle>,
    rng: Rng,
    w_fast: f64,
    w_slow: f64,
}

impl<'g> Filter<'g> {
    pub fn new(graph: &'g RoadGraph, cfg: FilterConfig) -> Filter<'g> {
        Filter { graph, cfg, particles: Vec::new(), rng: Rng::new(cfg.seed), w_fast: 0.0, w_slow: 0.0 }
    }

    /// Move the belief by `motion`, then weigh it by the frame's `top` tiles (index rows and
    /// scores, higher better; `None` or no finite score: a frame with nothing to go by, the
    /// belief only moves). `None` until a frame has had scores.
    pub fn step(&mut self, motion: Motion, top: Option<&[(usize, f32)]>) -> Option<Estimate> {
        self.predict(motion);
        let scores = top.and_then(|t| NodeScores::new(self.graph, t, self.cfg.temperature));
        let injected = match &scores {
            Some(s) if self.particles.is_empty() => {
                self.particles = (0..self.cfg.particles).map(|_| self.draw_new(s)).collect();
                self.cfg.particles
            }
            Some(s) => self.update(s),
            None => 0,
        };
        self.estimate(injected)
    }

    fn predict(&mut self, m: Motion) {
        let graph = self.graph;
        for p in &mut self.particles {
            let (d, t) = self.rng.normal_pair();
            let sd = m.unmeasured_sd.unwrap_or(DISTANCE_SD.0 * m.metres.abs() + DISTANCE_SD.1);
            let metres = m.metres + d * sd;
            let turn = m.turn + t * m.unmeasured_turn_sd.unwrap_or(TURN_SD.0 + TURN_SD.1 * m.turn.abs());
            let back = if metres < 0.0 { PI } else { 0.0 };
            let w = graph.walk(p.node, p.heading + back, turn, metres.abs(), &mut self.rng);
            let heading = wrap(p.heading + turn);
            if w.ended {
                p.motion_ll -= 0.5 * ((metres.abs() - w.moved) / sd).powi(2);
            }
            p.node = w.node;
            p.heading = match w.chord.filter(|_| w.moved >= 1.0) {
                Some(chord) => {
                    let off = wrap(chord - back + turn / 2.0 - heading);
                    if off.abs() < ROAD_HEADING_WITHIN {
                        wrap(heading + off / 2.0)
                    } else {
                        heading
                    }
                }
                None => heading,
            };
        }
    }

    /// Weigh, resample and draw new particles; returns how many were drawn anew.
    fn update(&mut self, s: &NodeScores) -> usize {
        let lik: Vec<f64> = self.particles.iter().map(|p| (s.log_likelihood(p.node) + p.motion_ll).exp()).collect();
        let mean = lik.iter().sum::<f64>() / lik.len() as f64;
        if self.w_slow == 0.0 {
            (self.w_fast, self.w_slow) = (mean, mean);
        } else {
            self.w_fast += ALPHA_FAST * (mean - self.w_fast);
            self.w_slow += ALPHA_SLOW * (mean - self.w_slow);
        }
        let share =
            (1.0 - self.w_fast / self.w_slow.max(f64::MIN_POSITIVE)).clamp(self.cfg.inject_min, self.cfg.inject_max);
        let n = self.particles.len();
        let fresh = ((share * n as f64).round() as usize).min(n);
        let total: f64 = lik.iter().sum();
        let mut next = Vec::with_capacity(n);
        if total > 0.0 {
            // systematic resampling of n - fresh particles
            let keep = n - fresh;
            let (mut acc, mut i) = (lik[0], 0);
            let u0 = self.rng.unit();
            for k in 0..keep {
                let u = (u0 + k as f64) / keep as f64 * total;
                while acc < u && i + 1 < n {
                    i += 1;
                    acc += lik[i];
                }
                next.push(Particle {
                    age: self.particles[i].age.saturating_add(1),
                    motion_ll: 0.0,
                    ..self.particles[i]
                });
            }
        }
        let fresh = n - next.len();
        for _ in 0..fresh {
            let p = self.draw_new(s);
            next.push(p);
        }
        self.particles = next;
        fresh
    }

    /// A particle at one of the scored nodes (drawn by likelihood), leaving on one of its roads.
    fn draw_new(&mut self, s: &NodeScores) -> Particle {
        let total = s.draws[s.draws.len() - 1].1;
        let u = self.rng.unit() * total;
        let node = s.draws[s.draws.partition_point(|d| d.1 <= u).min(s.draws.len() - 1)].0;
        let ways: Vec<f64> = self.graph.bearings(node).collect();
        let heading = if ways.is_empty() {
            (self.rng.unit() * 2.0 - 1.0) * PI
        } else {
            ways[self.rng.below(ways.len() as u64) as usize]
        };
        Particle { node, heading, age: 0, followed: false, motion_ll: 0.0 }
    }

    /// The mean of the particles around the densest [`CLUSTER_M`] cell, refined three times;
    /// the cluster the estimate followed last frame (its particles, moved and resampled) is
    /// kept unless the densest holds [`FilterConfig::switch_ratio`] times its particles.
    /// Particles drawn anew this frame count only once they have survived a frame (unless no
    /// other is left), so that one frame's wrong top-1 does not move the estimate.
    fn estimate(&mut self, injected: usize) -> Option<Estimate> {
        let graph = self.graph;
        let xy = |p: &Particle| graph.xy[p.node as usize];
        let settled: Vec<&Particle> = self.particles.iter().filter(|p| p.age > 0).collect();
        let pool: Vec<&Particle> = if settled.is_empty() { self.particles.iter().collect() } else { settled };
        let densest = |among: &[&Particle]| {
            let mut cells: HashMap<(i64, i64), (usize, [f64; 2])> = HashMap::new();
            for p in among {
                let q = xy(p);
                let e =
                    cells.entry(((q[0] / CLUSTER_M).floor() as i64, (q[1] / CLUSTER_M).floor() as i64)).or_default();
                e.0 += 1;
                e.1 = [e.1[0] + q[0], e.1[1] + q[1]];
            }
            let (_, &(n, sum)) = cells.iter().max_by(|a, b| a.1 .0.cmp(&b.1 .0).then(b.0.cmp(a.0)))?;
            Some(refine(&pool, [sum[0] / n as f64, sum[1] / n as f64], xy))
        };
        let best = densest(&pool)?;
        let followed: Vec<&Particle> = pool.iter().copied().filter(|p| p.followed).collect();
        let (centre, members) = match densest(&followed) {
            Some(kept) if best.1.len() as f64 <= self.cfg.switch_ratio * kept.1.len() as f64 => kept,
            _ => best,
        };
        let (s, c) = members.iter().fold((0.0, 0.0), |a, p| (a.0 + p.heading.sin(), a.1 + p.heading.cos()));
        let estimate = Estimate {
            xy: centre,
            heading: s.atan2(c),
            confidence: members.len() as f64 / pool.len() as f64,
            injected,
        };
        for p in &mut self.particles {
            let q = graph.xy[p.node as usize];
            p.followed = (q[0] - centre[0]).hypot(q[1] - centre[1]) <= CLUSTER_M;
        }
        Some(estimate)
    }
}

/// The mean of the particles of `pool` within [`CLUSTER_M`] of `centre`, refined three times,
/// and those particles.
fn refine<'p>(
    pool: &[&'p Particle],
    mut centre: [f64; 2],
    xy: impl Fn(&Particle) -> [f64; 2],
) -> ([f64; 2], Vec<&'p Particle>) {
    let mut members = Vec::new();
    for _ in 0..3 {
        members =
            pool.iter().copied().filter(|p| (xy(p)[0] - centre[0]).hypot(xy(p)[1] - centre[1]) <= CLUSTER_M).collect();
        if members.is_empty() {
            break;
        }
        let k = members.len() as f64;
        centre = [members.iter().map(|p| xy(p)[0]).sum::<f64>() / k, members.iter().map(|p| xy(p)[1]).sum::<f64>() / k];
    }
    (centre, members)
}
