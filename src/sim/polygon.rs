//! Point-in-polygon in about constant time for large polygons (forests, big building blocks):
//! a grid over the polygon's box holds, per cell, the edges that touch it and whether the
//! cell's centre is inside. A point's answer is its cell centre's, flipped at every edge that
//! the segment from the centre to the point crosses. The answer is the even-odd rule's.

/// A polygon (outer rings and holes, even-odd) with its grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Polygon {
    rings: Vec<Vec<[f64; 2]>>,
    /// `[xmin, ymin, xmax, ymax]`.
    bbox: [f64; 4],
    cell: f64,
    nx: usize,
    ny: usize,
    /// Edges touching each cell, row-major from `bbox`'s minimum.
    edges: Vec<Vec<[[f64; 2]; 2]>>,
    centre_inside: Vec<bool>,
}

/// The signed area of the triangle (a, b, c), doubled.
fn orient(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Whether the segments p-q and a-b cross.
fn crosses(p: [f64; 2], q: [f64; 2], a: [f64; 2], b: [f64; 2]) -> bool {
    let (d1, d2) = (orient(a, b, p), orient(a, b, q));
    let (d3, d4) = (orient(p, q, a), orient(p, q, b));
    // an end of a-b on the line p-q counts on one side only (half-open), as the ray rule does
    ((d1 > 0.0) != (d2 > 0.0)) && ((d3 > 0.0) != (d4 > 0.0))
}

impl Polygon {
    /// Index `rings` (each ring's closing edge implied). About two edges per cell.
    pub fn new(rings: Vec<Vec<[f64; 2]>>) -> Polygon {
        let b = crate::geo::bbox::bounds_xy(rings.iter().flatten().copied());
        let bbox = b.map_or([0.0; 4], |b| [b.min().x, b.min().y, b.max().x, b.max().y]);
        let n_edges: usize = rings.iter().map(Vec::len).sum();
        let (w, h) = ((bbox[2] - bbox[0]).max(1e-6), (bbox[3] - bbox[1]).max(1e-6));
        let cell = ((w * h * 2.0 / n_edges.max(1) as f64).sqrt()).max(w.max(h) / 256.0);
        let nx = ((w / cell).ceil() as usize).max(1);
        let ny = ((h / cell).ceil() as usize).max(1);
        let mut edges = vec![Vec::new(); nx * ny];
        let ix = |x: f64| (((x - bbox[0]) / cell).floor().max(0.0) as usize).min(nx - 1);
        let iy = |y: f64| (((y - bbox[1]) / cell).floor().max(0.0) as usize).min(ny - 1);
        for ring in &rings {
            for (k, &a) in ring.iter().enumerate() {
                let b = ring[(k + 1) % ring.len()];
                for j in iy(a[1].min(b[1]))..=iy(a[1].max(b[1])) {
                    for i in ix(a[0].min(b[0]))..=ix(a[0].max(b[0])) {
                        edges[j * nx + i].push([a, b]);
                    }
                }
            }
        }
        // the centres' answers, a row at a time: crossings of the row's line right of a centre
        let mut centre_inside = vec![false; nx * ny];
        for j in 0..ny {
            let y = bbox[1] + (j as f64 + 0.5) * cell;
            let mut xs: Vec<f64> = Vec::new();
            for ring in &rings {
                for (k, a) in ring.iter().enumerate() {
                    let b = ring[(k + 1) % ring.len()];
                    if (a[1] > y) != (b[1] > y) {
                        xs.push(a[0] + (y - a[1]) / (b[1] - a[1]) * (b[0] - a[0]));
                    }
                }
            }
            xs.sort_by(f64::total_cmp);
            for i in 0..nx {
                let x = bbox[0] + (i as f64 + 0.5) * cell;
                let right = xs.len() - xs.partition_point(|&c| c <= x);
                centre_inside[j * nx + i] = right % 2 == 1;
            }
        }
        Polygon { rings, bbox, cell, nx, ny, edges, centre_inside }
    }

    /// The rings as given.
    pub fn rings(&self) -> &[Vec<[f64; 2]>] {
        &self.rings
    }

    /// `[xmin, ymin, xmax, ymax]`.
    pub fn bbox(&self) -> [f64; 4] {
        self.bbox
    }

    /// Whether `p` is inside (even-odd).
    pub fn contains(&self, p: [f64; 2]) -> bool {
        let b = &self.bbox;
        if p[0] < b[0] || p[1] < b[1] || p[0] > b[2] || p[1] > b[3] {
            return false;
        }
        let i = (((p[0] - b[0]) / self.cell) as usize).min(self.nx - 1);
        let j = (((p[1] - b[1]) / self.cell) as usize).min(self.ny - 1);
        let k = j * self.nx + i;
        let c = [b[0] + (i as f64 + 0.5) * self.cell, b[1] + (j as f64 + 0.5) * self.cell];
        let flips = self.edges[k].iter().filter(|e| crosses(c, p, e[0], e[1])).count();
        self.centre_inside[k] ^ (flips % 2 == 1)
    }
}

/// Whether `p` is inside the rings by the even-odd rule (testing every edge).
pub(super) fn inside(rings: &[Vec<[f64; 2]>], p: [f64; 2]) -> bool {
    let mut odd = false;
    for ring in rings {
        for (k, a) in ring.iter().enumerate() {
            let b = ring[(k + 1) % ring.len()];
            if (a[1] > p[1]) != (b[1] > p[1]) && p[0] < a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]) {
                odd = !odd;
            }
        }
    }
    odd
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;

    #[test]
    fn the_grid_answers_as_the_even_odd_rule_on_a_ragged_polygon_with_a_hole() {
        // a star of 400 spikes around a square hole
        let outer: Vec<[f64; 2]> = (0..800)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 800.0;
                let r = if k % 2 == 0 { 100.0 } else { 80.0 };
                [r * a.cos(), r * a.sin()]
            })
            .collect();
        let hole = vec![[-20.0, -20.0], [20.0, -20.0], [20.0, 20.0], [-20.0, 20.0]];
        let rings = vec![outer, hole];
        let poly = Polygon::new(rings.clone());
        let mut rng = Rng::new(9);
        let mut hits = 0;
        for _ in 0..20000 {
            let p = [rng.unit() * 240.0 - 120.0, rng.unit() * 240.0 - 120.0];
            assert_eq!(poly.contains(p), inside(&rings, p), "{p:?}");
            hits += poly.contains(p) as usize;
        }
        assert!(hits > 8000, "{hits}");
        assert!(!poly.contains([0.0, 0.0]) && poly.contains([50.0, 0.0]));
    }
}
