//! The labels of the simulator's ground plane: a north-up raster of ground kinds over the
//! region, filled from the map's roads, paths and areas (polygons through the project's
//! OpenCV-exact `fill_poly`), looked up where a ray meets the plane.

use super::material::label;
use crate::map::raster::{fill_poly, Plane};

/// What covers the ground, in the order of precedence where several overlap (first wins).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
#[repr(u8)]
pub enum GroundKind {
    Road = 1,
    Parking,
    Sidewalk,
    OtherGround,
    Terrain,
}

impl GroundKind {
    /// The SemanticKITTI raw label of the kind.
    pub fn label(self) -> u16 {
        match self {
            GroundKind::Road => label::ROAD,
            GroundKind::Parking => label::PARKING,
            GroundKind::Sidewalk => label::SIDEWALK,
            GroundKind::OtherGround => label::OTHER_GROUND,
            GroundKind::Terrain => label::TERRAIN,
        }
    }

    fn of_code(code: u8) -> Option<GroundKind> {
        use GroundKind::*;
        [Road, Parking, Sidewalk, OtherGround, Terrain].into_iter().find(|k| *k as u8 == code)
    }
}

/// A raster of ground kinds; cells nothing covers (and the plane outside the raster) are
/// `default`.
#[derive(Debug, Clone)]
pub struct Ground {
    /// West and north edges of the raster, metres.
    west: f64,
    north: f64,
    cell: f64,
    nx: usize,
    ny: usize,
    /// Row-major from the north-west corner; 0 where nothing covers the cell.
    codes: Vec<u8>,
    default: u16,
}

impl Ground {
    /// Ground of one label everywhere.
    pub fn uniform(label: u16) -> Ground {
        Ground { west: 0.0, north: 0.0, cell: 1.0, nx: 0, ny: 0, codes: Vec::new(), default: label }
    }

    /// An empty raster of `cell`-metre cells over `[xmin, ymin, xmax, ymax]`.
    pub fn new(extent: [f64; 4], cell: f64, default: GroundKind) -> Ground {
        let nx = ((extent[2] - extent[0]) / cell).ceil() as usize;
        let ny = ((extent[3] - extent[1]) / cell).ceil() as usize;
        Ground { west: extent[0], north: extent[3], cell, nx, ny, codes: vec![0; nx * ny], default: default.label() }
    }

    /// Cover the polygon `rings` (outer and holes, even-odd) with `kind`, where no kind that
    /// precedes it is already.
    pub fn fill(&mut self, rings: &[Vec<[f64; 2]>], kind: GroundKind) {
        let px: Vec<Vec<[i64; 2]>> = rings
            .iter()
            .map(|r| {
                r.iter()
                    .map(|p| {
                        let (u, v) = ((p[0] - self.west) / self.cell - 0.5, (self.north - p[1]) / self.cell - 0.5);
                        [u.round() as i64, v.round() as i64]
                    })
                    .collect()
            })
            .collect();
        fill_poly(&mut Plane::new(&mut self.codes, self.nx, self.ny), &px, kind as u8);
    }

    /// The kind at a point, if the raster covers it with one.
    pub fn kind_at(&self, x: f64, y: f64) -> Option<GroundKind> {
        let (u, v) = ((x - self.west) / self.cell, (self.north - y) / self.cell);
        if u < 0.0 || v < 0.0 || u >= self.nx as f64 || v >= self.ny as f64 {
            return None;
        }
        GroundKind::of_code(self.codes[v as usize * self.nx + u as usize])
    }

    /// The label of the ground at a point.
    pub fn label_at(&self, x: f64, y: f64) -> u16 {
        self.kind_at(x, y).map_or(self.default, GroundKind::label)
    }
}

/// The strip beside the segment a-b between the offsets `from` and `to` (metres to its left;
/// negative: to its right), as a ring (`None` for a zero-length segment).
pub fn band(a: [f64; 2], b: [f64; 2], from: f64, to: f64) -> Option<Vec<[f64; 2]>> {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = dx.hypot(dy);
    if len == 0.0 {
        return None;
    }
    // the left normal; offsets from..to along it (negative: the right side)
    let (nx, ny) = (-dy / len, dx / len);
    let at = |p: [f64; 2], o: f64| [p[0] + nx * o, p[1] + ny * o];
    Some(vec![at(a, from), at(b, from), at(b, to), at(a, to)])
}

/// A regular 12-gon of radius `r` around `c` (round joints between road segments).
pub fn disc(c: [f64; 2], r: f64) -> Vec<[f64; 2]> {
    (0..12)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 12.0;
            [c[0] + r * a.cos(), c[1] + r * a.sin()]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_road_band_over_terrain_and_precedence() {
        let mut g = Ground::new([-50.0, -50.0, 50.0, 50.0], 0.25, GroundKind::Terrain);
        // a 7 m road along x with 2 m sidewalks on both sides
        for (from, to) in [(3.5, 5.5), (-5.5, -3.5)] {
            g.fill(&[band([-40.0, 0.0], [40.0, 0.0], from, to).unwrap()], GroundKind::Sidewalk);
        }
        g.fill(&[band([-40.0, 0.0], [40.0, 0.0], -3.5, 3.5).unwrap()], GroundKind::Road);
        // a parking area that overlaps the road: the road keeps its cells
        g.fill(&[vec![[10.0, -2.0], [20.0, -2.0], [20.0, -20.0], [10.0, -20.0]]], GroundKind::Parking);
        assert_eq!(g.label_at(0.0, 0.0), label::ROAD);
        assert_eq!(g.label_at(0.0, 3.0), label::ROAD);
        assert_eq!(g.label_at(0.0, 4.5), label::SIDEWALK);
        assert_eq!(g.label_at(0.0, -4.5), label::SIDEWALK);
        assert_eq!(g.label_at(0.0, 7.0), label::TERRAIN);
        assert_eq!(g.label_at(15.0, -1.0), label::ROAD);
        assert_eq!(g.label_at(15.0, -10.0), label::PARKING);
        assert_eq!(g.label_at(500.0, 0.0), label::TERRAIN, "outside the raster");
        let d = disc([0.0, 30.0], 2.0);
        assert!(d.iter().all(|p| ((p[0]).hypot(p[1] - 30.0) - 2.0).abs() < 1e-12));
    }
}
