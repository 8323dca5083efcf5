//! Exact ray-primitive intersections for the simulator's world: the ground plane, prisms
//! (polygons with holes extruded between two heights: buildings, walls, canopies), vertical
//! cylinders (trunks, poles), axis-aligned ellipsoids (tree crowns) and boxes turned about the
//! vertical (parked cars). Each returns the distance along the ray of its first hit in
//! `(t_min, t_max]`.

use super::polygon::{inside, Polygon};
use std::sync::Arc;

/// A ray: origin and unit direction, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    pub origin: [f64; 3],
    pub dir: [f64; 3],
}

impl Ray {
    /// The point at distance `t`.
    pub fn at(&self, t: f64) -> [f64; 3] {
        [self.origin[0] + t * self.dir[0], self.origin[1] + t * self.dir[1], self.origin[2] + t * self.dir[2]]
    }
}

/// A primitive of the world.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// The plane z = 0, seen from above.
    Ground,
    /// A polygon (outer ring and holes, even-odd rule) extruded from `z0` to `z1`.
    Prism { rings: Vec<Vec<[f64; 2]>>, z0: f64, z1: f64 },
    /// One wall of a prism: the vertical rectangle over the segment `a`-`b` from `z0` to `z1`.
    Wall { a: [f64; 2], b: [f64; 2], z0: f64, z1: f64 },
    /// One cap of a prism: the polygon in the plane at height `z`, seen from both sides.
    Cap { polygon: Arc<Polygon>, z: f64 },
    /// A vertical cylinder from `z0` to `z1`, capped.
    Cylinder { centre: [f64; 2], radius: f64, z0: f64, z1: f64 },
    /// An ellipsoid with axis-aligned semi-axes `radii`.
    Ellipsoid { centre: [f64; 3], radii: [f64; 3] },
    /// A box of half-sizes `half` (along its own x, y, z) turned about the vertical so that its
    /// x axis points along the unit vector `axis` (see [`Shape::turned_box`]).
    Box { centre: [f64; 3], half: [f64; 3], axis: [f64; 2] },
}

/// The smaller root in `(lo, hi]` of `a t² + b t + c` (`a > 0`), else the larger one there.
fn quadratic(a: f64, b: f64, c: f64, lo: f64, hi: f64) -> Option<f64> {
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    // the numerically stable pair of roots
    let q = -0.5 * (b + b.signum() * s);
    let (mut r0, mut r1) = if q == 0.0 { (0.0, 0.0) } else { (q / a, c / q) };
    if r0 > r1 {
        std::mem::swap(&mut r0, &mut r1);
    }
    [r0, r1].into_iter().find(|&t| t > lo && t <= hi)
}

/// The first `t` in `(lo, hi]` where the ray meets the horizontal plane `z` inside `within`.
fn cap(ray: &Ray, z: f64, lo: f64, hi: f64, within: impl Fn([f64; 2]) -> bool) -> Option<f64> {
    if ray.dir[2] == 0.0 {
        return None;
    }
    let t = (z - ray.origin[2]) / ray.dir[2];
    (t > lo && t <= hi && within([ray.origin[0] + t * ray.dir[0], ray.origin[1] + t * ray.dir[1]])).then_some(t)
}

/// The first `t` in `(t_min, t_max]` where the ray meets the vertical rectangle over a-b from
/// `z0` to `z1`.
fn wall(ray: &Ray, a: [f64; 2], b: [f64; 2], z0: f64, z1: f64, t_min: f64, t_max: f64) -> Option<f64> {
    let [ox, oy, oz] = ray.origin;
    let [dx, dy, dz] = ray.dir;
    // o + t d = a + u (b - a) in the plane
    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
    let den = dx * ey - dy * ex;
    if den == 0.0 {
        return None;
    }
    let (wx, wy) = (a[0] - ox, a[1] - oy);
    let t = (wx * ey - wy * ex) / den;
    let u = (wx * dy - wy * dx) / den;
    let z = oz + t * dz;
    (t > t_min && t <= t_max && (0.0..=1.0).contains(&u) && z >= z0 && z <= z1).then_some(t)
}

fn min_opt(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(x), Some(y)) => Some(x.min(y)),
        (x, None) => x,
        (None, y) => y,
    }
}

impl Shape {
    /// A box turned by `yaw` (radians, counter-clockwise) about the vertical.
    pub fn turned_box(centre: [f64; 3], half: [f64; 3], yaw: f64) -> Shape {
        let (s, c) = yaw.sin_cos();
        Shape::Box { centre, half, axis: [c, s] }
    }

    /// The shape moved up by `dz`; a part that stands on the ground (its bottom at 0) also
    /// reaches `sink` further down, so that on a slope it stands on the ground everywhere.
    pub fn raised(self, dz: f64, sink: f64) -> Shape {
        let base = |z0: f64| if z0 <= 0.0 { z0 + dz - sink } else { z0 + dz };
        match self {
            Shape::Ground => Shape::Ground,
            Shape::Prism { rings, z0, z1 } => Shape::Prism { rings, z0: base(z0), z1: z1 + dz },
            Shape::Wall { a, b, z0, z1 } => Shape::Wall { a, b, z0: base(z0), z1: z1 + dz },
            Shape::Cap { polygon, z } => Shape::Cap { polygon, z: z + dz },
            Shape::Cylinder { centre, radius, z0, z1 } => Shape::Cylinder { centre, radius, z0: base(z0), z1: z1 + dz },
            Shape::Ellipsoid { centre: [x, y, z], radii } => Shape::Ellipsoid { centre: [x, y, z + dz], radii },
            Shape::Box { centre: [x, y, z], half, axis } => Shape::Box { centre: [x, y, z + dz], half, axis },
        }
    }

    /// The distance of the first hit in `(t_min, t_max]`, if any.
    pub fn hit(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<f64> {
        let [ox, oy, oz] = ray.origin;
        let [dx, dy, dz] = ray.dir;
        match self {
            Shape::Ground => cap(ray, 0.0, t_min, t_max, |_| true).filter(|_| dz < 0.0),
            Shape::Prism { rings, z0, z1 } => {
                let mut best = None::<f64>;
                for ring in rings {
                    for (k, &a) in ring.iter().enumerate() {
                        let b = ring[(k + 1) % ring.len()];
                        if let Some(t) = wall(ray, a, b, *z0, *z1, t_min, best.unwrap_or(t_max)) {
                            best = Some(t);
                        }
                    }
                }
                let hi = best.unwrap_or(t_max);
                let caps = min_opt(
                    cap(ray, *z1, t_min, hi, |p| inside(rings, p)),
                    cap(ray, *z0, t_min, hi, |p| inside(rings, p)),
                );
                min_opt(best, caps)
            }
            Shape::Wall { a, b, z0, z1 } => wall(ray, *a, *b, *z0, *z1, t_min, t_max),
            Shape::Cap { polygon, z } => cap(ray, *z, t_min, t_max, |p| polygon.contains(p)),
            Shape::Cylinder { centre, radius, z0, z1 } => {
                let (px, py) = (ox - centre[0], oy - centre[1]);
                let a = dx * dx + dy * dy;
                let side = (a > 0.0)
                    .then(|| {
                        quadratic(a, 2.0 * (px * dx + py * dy), px * px + py * py - radius * radius, t_min, t_max)
                            .filter(|&t| (*z0..=*z1).contains(&(oz + t * dz)))
                    })
                    .flatten();
                let disk = |p: [f64; 2]| (p[0] - centre[0]).hypot(p[1] - centre[1]) <= *radius;
                min_opt(side, min_opt(cap(ray, *z1, t_min, t_max, disk), cap(ray, *z0, t_min, t_max, disk)))
            }
            Shape::Ellipsoid { centre, radii } => {
                // scaled to the unit sphere
                let p = [(ox - centre[0]) / radii[0], (oy - centre[1]) / radii[1], (oz - centre[2]) / radii[2]];
                let d = [dx / radii[0], dy / radii[1], dz / radii[2]];
                let a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                let b = 2.0 * (p[0] * d[0] + p[1] * d[1] + p[2] * d[2]);
                let c = p[0] * p[0] + p[1] * p[1] + p[2] * p[2] - 1.0;
                quadratic(a, b, c, t_min, t_max)
            }
            Shape::Box { centre, half, axis: [c, s] } => {
                // the ray in the box's frame, then the slab method
                let (c, s) = (*c, *s);
                let (px, py) = (ox - centre[0], oy - centre[1]);
                let o = [c * px + s * py, -s * px + c * py, oz - centre[2]];
                let d = [c * dx + s * dy, -s * dx + c * dy, dz];
                let (mut near, mut far) = (f64::NEG_INFINITY, f64::INFINITY);
                for k in 0..3 {
                    if d[k] == 0.0 {
                        if o[k].abs() > half[k] {
                            return None;
                        }
                        continue;
                    }
                    let (t0, t1) = ((-half[k] - o[k]) / d[k], (half[k] - o[k]) / d[k]);
                    near = near.max(t0.min(t1));
                    far = far.min(t0.max(t1));
                }
                if near > far {
                    return None;
                }
                [near, far].into_iter().find(|&t| t > t_min && t <= t_max)
            }
        }
    }

    /// The shape's extent in the plane, `[xmin, ymin, xmax, ymax]` (the ground: unbounded).
    pub fn extent(&self) -> [f64; 4] {
        let around = |c: [f64; 2], r: [f64; 2]| [c[0] - r[0], c[1] - r[1], c[0] + r[0], c[1] + r[1]];
        match self {
            Shape::Ground => [f64::NEG_INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::INFINITY],
            Shape::Prism { rings, .. } => {
                let b = crate::geo::bbox::bounds_xy(rings.iter().flatten().copied());
                b.map_or([0.0; 4], |b| [b.min().x, b.min().y, b.max().x, b.max().y])
            }
            Shape::Wall { a, b, .. } => [a[0].min(b[0]), a[1].min(b[1]), a[0].max(b[0]), a[1].max(b[1])],
            Shape::Cap { polygon, .. } => polygon.bbox(),
            Shape::Cylinder { centre, radius, .. } => around(*centre, [*radius; 2]),
            Shape::Ellipsoid { centre, radii } => around([centre[0], centre[1]], [radii[0], radii[1]]),
            Shape::Box { centre, half, axis: [c, s] } => {
                let r = [half[0] * c.abs() + half[1] * s.abs(), half[0] * s.abs() + half[1] * c.abs()];
                around([centre[0], centre[1]], r)
            }
        }
    }
}

/// A prism as walls and caps, which a grid can index one by one (a ray then tests the walls of
/// the cells it crosses, not every edge of a forest). Every wall is kept; a cap only where a ray
/// from a point outside the prism and below `eye_max` can reach it: the bottom when it is above
/// the ground, the top when it is below `eye_max`.
pub fn prism_parts(rings: Vec<Vec<[f64; 2]>>, z0: f64, z1: f64, eye_max: f64) -> Vec<Shape> {
    let mut parts = Vec::new();
    for ring in &rings {
        for (k, &a) in ring.iter().enumerate() {
            let b = ring[(k + 1) % ring.len()];
            if a != b {
                parts.push(Shape::Wall { a, b, z0, z1 });
            }
        }
    }
    let (bottom, top) = (z0 > 0.0, z1 < eye_max);
    if bottom || top {
        let polygon = Arc::new(Polygon::new(rings));
        if bottom {
            parts.push(Shape::Cap { polygon: polygon.clone(), z: z0 });
        }
        if top {
            parts.push(Shape::Cap { polygon, z: z1 });
        }
    }
    parts
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(origin: [f64; 3], to: [f64; 3]) -> Ray {
        let d = [to[0] - origin[0], to[1] - origin[1], to[2] - origin[2]];
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        Ray { origin, dir: [d[0] / n, d[1] / n, d[2] / n] }
    }

    fn close(t: Option<f64>, want: f64) {
        let t = t.unwrap_or_else(|| panic!("no hit, expected {want}"));
        assert!((t - want).abs() < 1e-9, "{t} vs {want}");
    }

    #[test]
    fn ground_is_hit_from_above_only() {
        let r = ray([0.0, 0.0, 1.73], [10.0, 0.0, 0.0]);
        close(Shape::Ground.hit(&r, 0.0, 120.0), 1.73f64.hypot(10.0));
        assert_eq!(Shape::Ground.hit(&ray([0.0, 0.0, 1.73], [10.0, 0.0, 2.0]), 0.0, 120.0), None);
        assert_eq!(Shape::Ground.hit(&r, 0.0, 5.0), None, "beyond the range");
    }

    #[test]
    fn a_box_building_is_hit_on_its_walls_roof_and_not_in_its_courtyard() {
        // a 10 m x 10 m block 10 m ahead, 8 m high, with a 4 m x 4 m courtyard
        let outer = vec![[10.0, -5.0], [20.0, -5.0], [20.0, 5.0], [10.0, 5.0]];
        let hole = vec![[13.0, -2.0], [17.0, -2.0], [17.0, 2.0], [13.0, 2.0]];
        let b = Shape::Prism { rings: vec![outer, hole], z0: 0.0, z1: 8.0 };
        let o = [0.0, 0.0, 1.73];
        close(b.hit(&ray(o, [1.0, 0.0, 1.73]), 0.0, 120.0), 10.0);
        // a slanted ray meets the front wall at x = 10
        let r = ray(o, [10.0, 3.0, 5.0]);
        close(b.hit(&r, 0.0, 120.0), (100.0f64 + 9.0 + (5.0f64 - 1.73).powi(2)).sqrt());
        // from above: the roof at 8 m, or the courtyard's inner wall
        let down = ray([11.0, 0.0, 30.0], [11.0, 0.0, 0.0]);
        close(b.hit(&down, 0.0, 120.0), 22.0);
        let court = ray([15.0, 0.0, 30.0], [15.0, 0.0, 0.0]);
        assert_eq!(b.hit(&court, 0.0, 120.0), None, "straight down into the courtyard");
        // passing above the roof misses
        assert_eq!(b.hit(&ray(o, [1.0, 0.0, 2.5]), 0.0, 120.0), None);
    }

    #[test]
    fn cylinders_ellipsoids_and_turned_boxes() {
        let o = [0.0, 0.0, 1.0];
        let pole = Shape::Cylinder { centre: [5.0, 0.0], radius: 0.1, z0: 0.0, z1: 6.0 };
        close(pole.hit(&ray(o, [1.0, 0.0, 1.0]), 0.0, 120.0), 4.9);
        assert_eq!(pole.hit(&ray(o, [1.0, 0.2, 1.0]), 0.0, 120.0), None);
        close(pole.hit(&ray([5.0, 0.05, 10.0], [5.0, 0.05, 0.0]), 0.0, 120.0), 4.0);
        let crown = Shape::Ellipsoid { centre: [10.0, 0.0, 5.0], radii: [2.0, 2.0, 3.0] };
        close(crown.hit(&ray([10.0, 0.0, 20.0], [10.0, 0.0, 0.0]), 0.0, 120.0), 12.0);
        close(crown.hit(&ray([0.0, 0.0, 5.0], [1.0, 0.0, 5.0]), 0.0, 120.0), 8.0);
        // a car (4 x 2 x 1.5 m) turned by 90 degrees: its long side across the ray
        let car = Shape::turned_box([8.0, 0.0, 0.75], [2.0, 1.0, 0.75], std::f64::consts::FRAC_PI_2);
        close(car.hit(&ray(o, [1.0, 0.0, 1.0]), 0.0, 120.0), 7.0);
        let ext = car.extent();
        assert!((ext[0] - 7.0).abs() < 1e-12 && (ext[1] + 2.0).abs() < 1e-12);
        assert_eq!(car.hit(&ray(o, [1.0, 0.0, 1.0]), 0.0, 6.5), None, "beyond t_max");
    }

    #[test]
    fn a_prism_in_parts_is_hit_where_the_prism_is() {
        // an L-shaped canopy from 3 m to 20 m and a low wall block from 0 to 1.2 m
        let l = vec![vec![[10.0, -10.0], [30.0, -10.0], [30.0, 10.0], [20.0, 10.0], [20.0, 0.0], [10.0, 0.0]]];
        for (z0, z1) in [(3.0, 20.0), (0.0, 1.2), (0.0, 12.0)] {
            let whole = Shape::Prism { rings: l.clone(), z0, z1 };
            let parts = prism_parts(l.clone(), z0, z1, 3.0);
            assert_eq!(parts.len(), 6 + (z0 > 0.0) as usize + (z1 < 3.0) as usize);
            let mut hits = 0;
            for a in 0..720 {
                for el in [-0.4f64, -0.1, 0.0, 0.05, 0.2, 0.6] {
                    let az = (a as f64 / 2.0).to_radians();
                    let r = Ray { origin: [0.0, 0.0, 1.9], dir: [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()] };
                    let want = whole.hit(&r, 1e-6, 120.0);
                    let got = parts.iter().filter_map(|p| p.hit(&r, 1e-6, 120.0)).min_by(f64::total_cmp);
                    assert_eq!(got.is_some(), want.is_some(), "{r:?}");
                    if let (Some(g), Some(w)) = (got, want) {
                        assert!((g - w).abs() < 1e-9, "{r:?}: {g} vs {w}");
                        hits += 1;
                    }
                }
            }
            assert!(hits > 40, "{hits}");
        }
    }
}
