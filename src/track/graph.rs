//! The road graph of a road database: its tiles (1 m samples along OSM's road ways, see
//! [`crate::map::roads`]) as nodes, joined to the samples next to them along a way and, where
//! ways meet, across the junction. The samples of a way's shared nodes repeat (one per way), so
//! tiles at one spot are merged into one node first; then every pair of nodes closer than
//! [`LINK_M`] is an edge. A drive moves along these edges ([`RoadGraph::walk`]).

use crate::util::rng::Rng;
use std::collections::HashMap;
use std::f64::consts::PI;

/// Tiles closer than this are one node (a shared OSM node repeated by each of its ways).
pub const MERGE_M: f64 = 0.25;
/// Nodes closer than this are joined: the 1 m sampling step, with room for the shorter last
/// step of a segment and for the samples of crossing ways at a junction.
pub const LINK_M: f64 = 1.5;
/// The hash grid's cell: at least [`LINK_M`], so that a node's links lie in its 3 x 3 cells.
const CELL_M: f64 = 2.0;

/// The angle `a` in `(-pi, pi]`.
pub fn wrap(a: f64) -> f64 {
    let r = a.rem_euclid(2.0 * PI);
    if r > PI {
        r - 2.0 * PI
    } else {
        r
    }
}

/// Nodes, their tiles and their links.
#[derive(Debug, Clone)]
pub struct RoadGraph {
    /// Each node's position (metres East/North in the index's frame).
    pub xy: Vec<[f64; 2]>,
    /// The node of each tile (index row).
    pub node_of_row: Vec<u32>,
    /// Compressed adjacency: node `n`'s neighbours are `links[offsets[n]..offsets[n + 1]]`.
    offsets: Vec<u32>,
    links: Vec<u32>,
    /// Nodes by grid cell.
    grid: HashMap<(i64, i64), Vec<u32>>,
}

fn cell(p: [f64; 2]) -> (i64, i64) {
    ((p[0] / CELL_M).floor() as i64, (p[1] / CELL_M).floor() as i64)
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// How the road continues from a node: a neighbour chosen by how well its bearing matches the
/// heading the drive wants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Walked {
    pub node: u32,
    /// Metres moved along the graph (less than asked where the road ended).
    pub moved: f64,
    /// The bearing from the start to the end (counter-clockwise from East), when it moved.
    pub chord: Option<f64>,
    /// Whether it stopped because no branch lay within 90° of the wanted heading (the road
    /// ended, or went another way) before `metres`.
    pub ended: bool,
}

/// Sharpness of the choice between branches: a branch `d` radians off the wanted heading is
/// taken with weight `exp(KAPPA (cos d - 1))` (30° off: 0.34, 60° off: 0.02).
const KAPPA: f64 = 8.0;
/// A branch more than about 87° off the wanted heading is never taken.
const MIN_COS: f64 = 0.05;

impl RoadGraph {
    /// The graph of tiles at `xy` (one per index row).
    pub fn build(xy: &[[f64; 2]]) -> RoadGraph {
        let mut grid: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
        let mut nodes: Vec<[f64; 2]> = Vec::new();
        let mut node_of_row = Vec::with_capacity(xy.len());
        for &p in xy {
            let (cx, cy) = cell(p);
            let near = (-1..=1)
                .flat_map(|dx| (-1..=1).map(move |dy| (cx + dx, cy + dy)))
                .filter_map(|c| grid.get(&c))
                .flatten()
                .copied()
                .find(|&n| dist(nodes[n as usize], p) < MERGE_M);
            let n = near.unwrap_or_else(|| {
                nodes.push(p);
                let n = (nodes.len() - 1) as u32;
                grid.entry((cx, cy)).or_default().push(n);
                n
            });
            node_of_row.push(n);
        }
        let mut offsets = Vec::with_capacity(nodes.len() + 1);
        let mut links = Vec::new();
        offsets.push(0);
        for (n, &p) in nodes.iter().enumerate() {
            let (cx, cy) = cell(p);
            let mut mine: Vec<u32> = (-1..=1)
                .flat_map(|dx| (-1..=1).map(move |dy| (cx + dx, cy + dy)))
                .filter_map(|c| grid.get(&c))
                .flatten()
                .copied()
                .filter(|&m| m as usize != n && dist(nodes[m as usize], p) < LINK_M)
                .collect();
            mine.sort_unstable();
            links.extend(mine);
            offsets.push(links.len() as u32);
        }
        RoadGraph { xy: nodes, node_of_row, offsets, links, grid }
    }

    pub fn len(&self) -> usize {
        self.xy.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xy.is_empty()
    }

    pub fn neighbours(&self, n: u32) -> &[u32] {
        &self.links[self.offsets[n as usize] as usize..self.offsets[n as usize + 1] as usize]
    }

    /// The bearing from node `a` to node `b`, counter-clockwise from East.
    pub fn bearing(&self, a: u32, b: u32) -> f64 {
        let (p, q) = (self.xy[a as usize], self.xy[b as usize]);
        (q[1] - p[1]).atan2(q[0] - p[0])
    }

    /// The node nearest `p` within `radius` metres.
    pub fn nearest(&self, p: [f64; 2], radius: f64) -> Option<(u32, f64)> {
        let (cx, cy) = cell(p);
        let r = (radius / CELL_M).ceil() as i64;
        let mut best: Option<(u32, f64)> = None;
        for dx in -r..=r {
            for dy in -r..=r {
                for &n in self.grid.get(&(cx + dx, cy + dy)).into_iter().flatten() {
                    let d = dist(self.xy[n as usize], p);
                    if d <= radius && best.is_none_or(|b| d < b.1 || (d == b.1 && n < b.0)) {
                        best = Some((n, d));
                    }
                }
            }
        }
        best
    }

    /// The bearings a drive can leave node `n` on (towards each neighbour).
    pub fn bearings(&self, n: u32) -> impl Iterator<Item = f64> + '_ {
        self.neighbours(n).iter().map(move |&m| self.bearing(n, m))
    }

    /// Move `metres` along the graph from `from`, leaving on the branch that best matches
    /// `heading` and turning by `turn` radians over the way (the heading wanted after `s` metres
    /// is `heading + turn s / metres`); the step that would pass `metres` is taken with the chance
    /// of the share of it left. At a fork each branch within reach of the wanted heading
    /// is drawn with weight `exp(KAPPA (cos d - 1))`; the walk never steps back to the node it
    /// came from unless that is the only way on, and stops where no branch lies within 90° of
    /// the wanted heading (the road ends, or the drive left it).
    pub fn walk(&self, from: u32, heading: f64, turn: f64, metres: f64, rng: &mut Rng) -> Walked {
        let (mut node, mut prev, mut moved, mut ended) = (from, u32::MAX, 0.0, false);
        let mut weights: Vec<(u32, f64)> = Vec::with_capacity(8);
        while moved < metres {
            let want = heading + turn * (moved / metres);
            weights.clear();
            for &m in self.neighbours(node) {
                let c = (self.bearing(node, m) - want).cos();
                if m != prev && c > MIN_COS {
                    weights.push((m, (KAPPA * (c - 1.0)).exp()));
                }
            }
            let Some(next) = draw(&weights, rng) else {
                ended = true;
                break;
            };
            // the last step is taken with the chance of the share of it still to go, so that
            // the walk moves the asked distance on average, not up to a step more
            let step = dist(self.xy[node as usize], self.xy[next as usize]);
            if moved + step > metres && rng.unit() * step >= metres - moved {
                break;
            }
            moved += step;
            (prev, node) = (node, next);
        }
        let chord = (node != from).then(|| self.bearing(from, node));
        Walked { node, moved, chord, ended }
    }
}

/// One of `weights` drawn in proportion to its weight (`None` when empty).
fn draw(weights: &[(u32, f64)], rng: &mut Rng) -> Option<u32> {
    match weights {
        [] => None,
        [(n, _)] => Some(*n),
        _ => {
            let total: f64 = weights.iter().map(|w| w.1).sum();
            let mut u = rng.unit() * total;
            for &(n, w) in weights {
                if u < w {
                    return Some(n);
                }
                u -= w;
            }
            weights.last().map(|w| w.0)
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// 1 m samples from `a` to `b` (both included), as the road sampler writes them.
    pub(crate) fn samples(a: [f64; 2], b: [f64; 2]) -> Vec<[f64; 2]> {
        let n = dist(a, b).round() as usize;
        (0..=n).map(|k| k as f64 / n as f64).map(|t| [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]).collect()
    }

    /// A crossroads at the origin: a road West-East and one South-North, 100 m each way.
    pub(crate) fn crossroads() -> Vec<[f64; 2]> {
        let mut xy = samples([-100.0, 0.0], [100.0, 0.0]);
        xy.extend(samples([0.0, -100.0], [0.0, 100.0]));
        xy
    }

    #[test]
    fn shared_nodes_merge_and_junctions_join_the_ways() {
        let g = RoadGraph::build(&crossroads());
        // 201 + 201 samples, the crossing (0, 0) written by both ways
        assert_eq!(g.node_of_row.len(), 402);
        assert_eq!(g.len(), 401);
        let centre = g.nearest([0.0, 0.0], 0.1).unwrap().0;
        assert_eq!(g.node_of_row[100], centre);
        assert_eq!(g.node_of_row[301], centre);
        // the crossing links to all four arms; a sample along a road to the two beside it
        assert_eq!(g.neighbours(centre).len(), 4);
        let east = g.nearest([50.0, 0.0], 0.1).unwrap().0;
        assert_eq!(g.neighbours(east).len(), 2);
        // a road's end has one neighbour
        assert_eq!(g.neighbours(g.nearest([100.0, 0.0], 0.1).unwrap().0).len(), 1);
    }

    #[test]
    fn a_walk_follows_the_heading_through_a_junction_and_stops_where_the_road_ends() {
        let g = RoadGraph::build(&crossroads());
        let start = g.nearest([-20.0, 0.0], 0.1).unwrap().0;
        let mut rng = Rng::new(1);
        // eastwards 40 m: straight over the crossroads (40 steps of 1 m exactly)
        let w = g.walk(start, 0.0, 0.0, 40.0, &mut rng);
        assert!(dist(g.xy[w.node as usize], [20.0, 0.0]) < 1.01, "{:?}", g.xy[w.node as usize]);
        assert!(w.chord.unwrap().abs() < 1e-9);
        // 20 m East, then turning left by 90° at the crossing: up the northern arm
        let w = g.walk(start, 0.0, PI / 2.0, 40.0, &mut rng);
        let p = g.xy[w.node as usize];
        assert!(p[0].abs() < 1e-9 && p[1] > 5.0, "{p:?}");
        // westwards from x = -20: the road ends at x = -100 after 80 m
        let w = g.walk(start, PI, 0.0, 200.0, &mut rng);
        assert_eq!(g.xy[w.node as usize], [-100.0, 0.0]);
        assert!((w.moved - 80.0).abs() < 1e-9 && w.ended);
        // a heading across the road: no branch within 90°, no move
        let w = g.walk(g.nearest([-50.0, 0.0], 0.1).unwrap().0, PI / 2.0, 0.0, 10.0, &mut rng);
        assert_eq!((w.moved, w.chord, w.ended), (0.0, None, true));
        // a walk that went its whole way did not end
        assert!(!g.walk(start, 0.0, 0.0, 10.0, &mut rng).ended);
    }

    #[test]
    fn angles_wrap_into_minus_pi_to_pi() {
        assert!((wrap(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-12);
        assert!((wrap(PI) - PI).abs() < 1e-12);
    }
}
