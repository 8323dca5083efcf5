//! Building footprints as vectors, for the map side of the Building descriptor (Cho et al.,
//! RA-L 2022): from a point, 360 rays at 1°, each the distance to the first crossing of a
//! building's outer ring, computed from the footprint polygons themselves (not from the
//! rasterised outline, whose 1-px line rays can slip through and whose crop centre is up to
//! 0.7 m from the tile's position).

use crate::consts::{BUILDING_RANGE_M, BUILDING_RAYS};
use crate::map::classes::Class;
use crate::map::mapdata::MapData;
use rustc_hash::FxHashMap;

/// Edge of the grid cells the edges are filed in, m.
const CELL_M: f64 = 25.0;

/// A crossing at a vertex is one of two edges' ends: parameters this far outside `[0, 1]` still
/// count, so that a ray through a corner (or grazing one) is not lost to rounding.
const END_TOLERANCE: f64 = 1e-9;

/// The outer-ring edges of every building of a map, filed in a grid.
#[derive(Debug, Clone, Default)]
pub struct Footprints {
    /// Edges as `[x0, y0, x1, y1]`, metres in the map's frame.
    edges: Vec<[f64; 4]>,
    /// Grid cell -> the edges whose bounding box touches it.
    cells: FxHashMap<(i64, i64), Vec<u32>>,
}

fn cell(v: f64) -> i64 {
    (v / CELL_M).floor() as i64
}

impl Footprints {
    /// The outer rings of the map's building areas (the class `building`; inner rings, the
    /// courtyards, are not walls a street sees).
    pub fn of(map: &MapData) -> Footprints {
        let rings = map.areas.iter().filter(|a| a.class == Class::BUILDING).flat_map(|a| &a.rings[..a.outers]);
        Footprints::from_rings(rings.map(|r| r.iter().map(|c| [c.x, c.y]).collect::<Vec<_>>()))
    }

    /// Footprints of closed rings (the last point may repeat the first or not).
    pub fn from_rings(rings: impl IntoIterator<Item = Vec<[f64; 2]>>) -> Footprints {
        let mut f = Footprints::default();
        for ring in rings {
            let n = ring.len();
            for i in 0..n {
                let (p, q) = (ring[i], ring[(i + 1) % n]);
                if p != q {
                    f.add([p[0], p[1], q[0], q[1]]);
                }
            }
        }
        f
    }

    fn add(&mut self, e: [f64; 4]) {
        let id = self.edges.len() as u32;
        self.edges.push(e);
        for i in cell(e[0].min(e[2]))..=cell(e[0].max(e[2])) {
            for j in cell(e[1].min(e[3]))..=cell(e[1].max(e[3])) {
                self.cells.entry((i, j)).or_default().push(id);
            }
        }
    }

    /// Edges of the map.
    pub fn len(&self) -> usize {
        self.edges.len()
    }

    pub fn is_empty(&self) -> bool {
        self.edges.is_empty()
    }

    /// The Building descriptor's map side at `centre` (metres in the map's frame): for ray j at
    /// j° counter-clockwise from east, the distance to the first crossing of an outer ring,
    /// up to [`BUILDING_RANGE_M`]; 0 where the ray meets none. A ray through a vertex or along
    /// an edge crosses it there; a centre on an edge is at distance 0 in that direction (and so
    /// indistinguishable from none).
    pub fn rays(&self, centre: [f64; 2]) -> [f32; BUILDING_RAYS] {
        let mut best = [f64::INFINITY; BUILDING_RAYS];
        let (cx, cy) = (centre[0], centre[1]);
        let r = BUILDING_RANGE_M;
        let mut seen: Vec<u32> = Vec::new();
        for i in cell(cx - r)..=cell(cx + r) {
            for j in cell(cy - r)..=cell(cy + r) {
                seen.extend(self.cells.get(&(i, j)).into_iter().flatten());
            }
        }
        seen.sort_unstable();
        seen.dedup();
        for &id in &seen {
            let [x0, y0, x1, y1] = self.edges[id as usize];
            cast(&mut best, [x0 - cx, y0 - cy], [x1 - cx, y1 - cy]);
        }
        best.map(|t| if t <= r { t as f32 } else { 0.0 })
    }
}

/// The ray directions, one per degree.
fn direction(j: usize) -> [f64; 2] {
    let a = (j as f64).to_radians();
    [a.cos(), a.sin()]
}

/// Lower `best[j]` to the distance at which ray j meets the edge `a`-`b` (relative to the
/// centre), for the rays within the edge's angular span.
fn cast(best: &mut [f64; BUILDING_RAYS], a: [f64; 2], b: [f64; 2]) {
    let e = [b[0] - a[0], b[1] - a[1]];
    // the edge's nearest point: beyond the range, no ray can meet it within it
    let len2 = e[0] * e[0] + e[1] * e[1];
    let s = (-(a[0] * e[0] + a[1] * e[1]) / len2).clamp(0.0, 1.0);
    if (a[0] + s * e[0]).hypot(a[1] + s * e[1]) > BUILDING_RANGE_M {
        return;
    }
    // the rays between the two ends' azimuths, the short way round (an edge through the
    // centre spans half a turn), one ray beyond each end for rounding
    let (da, db) = (a[1].atan2(a[0]).to_degrees(), b[1].atan2(b[0]).to_degrees());
    let mut span = (db - da).rem_euclid(360.0);
    let mut start = da;
    if span > 180.0 {
        span = 360.0 - span;
        start = db;
    }
    let first = start.floor() as i64 - 1;
    let last = (start + span).ceil() as i64 + 1;
    let n = BUILDING_RAYS as i64;
    for k in first..=last.min(first + n - 1) {
        let j = k.rem_euclid(n) as usize;
        let u = direction(j);
        let denom = u[0] * e[1] - u[1] * e[0];
        if denom == 0.0 {
            // parallel: along the edge, the nearer end (if the ray points at it)
            let along = |p: [f64; 2]| {
                let t = p[0] * u[0] + p[1] * u[1];
                let off = p[0] * u[1] - p[1] * u[0];
                (t >= 0.0 && off.abs() <= END_TOLERANCE).then_some(t)
            };
            for t in [along(a), along(b)].into_iter().flatten() {
                best[j] = best[j].min(t);
            }
            continue;
        }
        let t = (a[0] * e[1] - a[1] * e[0]) / denom;
        let s = (a[0] * u[1] - a[1] * u[0]) / denom;
        if t >= 0.0 && (-END_TOLERANCE..=1.0 + END_TOLERANCE).contains(&s) {
            best[j] = best[j].min(t);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An axis-aligned square building of side `side` with its lower-left corner at `(x, y)`.
    fn square(x: f64, y: f64, side: f64) -> Vec<[f64; 2]> {
        vec![[x, y], [x + side, y], [x + side, y + side], [x, y + side], [x, y]]
    }

    #[test]
    fn a_square_seen_from_a_known_point_gives_each_rays_distance() {
        // a 20 m square 10 m east of the centre, from y = -10 to 10: its west wall spans
        // atan(10/10) = 45° either side of east
        let f = Footprints::from_rings([square(10.0, -10.0, 20.0)]);
        let d = f.rays([0.0, 0.0]);
        for (j, &v) in d.iter().enumerate() {
            let a = (j as f64).to_radians();
            let want = if j <= 45 || j >= 315 { 10.0 / a.cos() } else { 0.0 };
            assert!((v as f64 - want).abs() < 1e-4, "ray {j}: {v} vs {want}");
        }
        // the same from a point moved: the descriptor follows the exact point, not a pixel
        let moved = f.rays([0.3, -0.2]);
        assert!((moved[0] as f64 - 9.7).abs() < 1e-5, "{}", moved[0]);
        // out of range: a square whose nearest wall is 60 m away is seen by no ray
        assert!(Footprints::from_rings([square(60.0, -10.0, 20.0)]).rays([0.0, 0.0]).iter().all(|&v| v == 0.0));
    }

    #[test]
    fn a_ray_through_a_corner_or_grazing_one_stops_there() {
        // the corner (10, 10) lies on ray 45 exactly and the square beyond it (ray 45 enters the
        // square at its corner); a second square, [-20, -10] x [0, 10], touches ray 135 only at
        // its corner (-10, 10) and lies wholly below the ray
        let f = Footprints::from_rings([square(10.0, 10.0, 5.0), square(-20.0, 0.0, 10.0)]);
        let d = f.rays([0.0, 0.0]);
        let corner = 200f64.sqrt();
        assert!((d[45] as f64 - corner).abs() < 1e-4, "ray 45: {}", d[45]);
        assert!((d[135] as f64 - corner).abs() < 1e-4, "ray 135 grazing: {}", d[135]);
        // the neighbours of the grazed corner: ray 134 passes above the second square, ray 136
        // crosses its east wall (x = -10) just below the corner
        assert_eq!(d[134], 0.0);
        let want = 10.0 / -136f64.to_radians().cos();
        assert!((d[136] as f64 - want).abs() < 1e-4, "ray 136: {}", d[136]);
    }

    #[test]
    fn a_ray_through_a_gap_between_two_buildings_reaches_the_one_behind() {
        // two buildings 20 m north, their walls 1 m apart around ray 90 (x from -0.5 to 0.5),
        // and a wall across 40 m north behind the gap
        let left = vec![[-10.5, 20.0], [-0.5, 20.0], [-0.5, 30.0], [-10.5, 30.0]];
        let right = vec![[0.5, 20.0], [10.5, 20.0], [10.5, 30.0], [0.5, 30.0]];
        let behind = square(-5.0, 40.0, 10.0);
        let f = Footprints::from_rings([left, right, behind]);
        let d = f.rays([0.0, 0.0]);
        assert!((d[90] - 40.0).abs() < 1e-4, "ray 90 through the gap: {}", d[90]);
        for j in [88, 92] {
            let want = 20.0 / (j as f64).to_radians().sin();
            assert!((d[j] as f64 - want).abs() < 1e-4, "ray {j}: {} vs {want}", d[j]);
        }
    }

    #[test]
    fn only_outer_rings_of_buildings_count() {
        use crate::map::mapdata::MapArea;
        use geo::coord;
        let ring = |pts: &[[f64; 2]]| pts.iter().map(|p| coord! { x: p[0], y: p[1] }).collect::<Vec<_>>();
        let outer = ring(&square(-20.0, -20.0, 40.0));
        let court = ring(&square(-5.0, -5.0, 10.0));
        let building = MapArea {
            id: 1,
            relation: true,
            class: Class::BUILDING,
            outers: 1,
            rings: vec![outer, court],
            nesting: None,
        };
        let grass = Class { channel: crate::map::classes::Channel::Areas, index: 4 };
        let park = MapArea {
            id: 2,
            relation: false,
            class: grass,
            outers: 1,
            rings: vec![ring(&square(-3.0, -3.0, 6.0))],
            nesting: None,
        };
        let map = MapData { areas: vec![building, park], ..Default::default() };
        let d = Footprints::of(&map).rays([0.0, 0.0]);
        // from the courtyard's centre: the outer wall at 20 m east, not the courtyard at 5 m
        assert!((d[0] - 20.0).abs() < 1e-5, "{}", d[0]);
    }
}
