//! The objects of a world as the builder collects them: each standing on the terrain, with the
//! ground they cover, where nothing else may stand, and the random stream of every purpose
//! (shared by the map's objects, [`super::build`], and the street's, [`super::street`]).

use super::config::WorldConfig;
use super::ground::{band, Ground, GroundKind};
use super::material::label;
use super::shapes::{prism_parts, Shape};
use super::terrain::Terrain;
use super::world::Object;
use crate::util::rng::Rng;
use serde::{Deserialize, Serialize};

/// No sensor of the simulator is higher than this, m (KITTI's: 1.73 m plus its lasers' offsets),
/// so roofs above it are never seen from below and are left out.
const EYE_MAX_M: f64 = 3.0;

/// What the world holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WorldStats {
    pub buildings: usize,
    pub buildings_left_out: usize,
    pub barrier_segments: usize,
    pub unmapped_barrier_segments: usize,
    pub unmapped_buildings: usize,
    pub canopies: usize,
    pub trees: usize,
    pub trees_left_out: usize,
    pub unmapped_trees: usize,
    pub poles: usize,
    pub unmapped_poles: usize,
    pub signs: usize,
    pub parked_cars: usize,
    pub objects: usize,
}

/// Random streams, one per purpose.
#[derive(Clone, Copy)]
pub(super) enum Stream {
    Building = 1,
    Tree,
    Cars,
    Unmapped,
    UnmappedBuildings,
    UnmappedBarriers,
}

pub(super) fn rng(seed: u64, stream: Stream, id: i64) -> Rng {
    Rng::derive(seed ^ (stream as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15), id as u64)
}

/// The objects as they are collected.
pub(super) struct Builder<'a> {
    pub(super) cfg: &'a WorldConfig,
    pub(super) seed: u64,
    pub(super) objects: Vec<Object>,
    pub(super) ground: Ground,
    /// Footprints of buildings and barriers, where nothing may be placed.
    pub(super) occupied: Ground,
    /// The heights the objects stand on.
    pub(super) terrain: Terrain,
    pub(super) stats: WorldStats,
}

impl Builder<'_> {
    /// Add an object, standing on the terrain at the middle of its extent.
    pub(super) fn push(&mut self, shape: Shape, label: u16, instance: u16) {
        let shape = if self.terrain.is_flat() {
            shape
        } else {
            let [x0, y0, x1, y1] = shape.extent();
            let dz = self.terrain.height((x0 + x1) / 2.0, (y0 + y1) / 2.0);
            let sink = dz - self.terrain.lowest([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]);
            shape.raised(dz, sink.max(0.0))
        };
        self.objects.push(Object { shape, label, instance });
    }

    /// A prism, in the parts a grid indexes well, standing on the terrain as one piece: level
    /// at the height of its corners' mean, its walls reaching down to the lowest corner.
    pub(super) fn solid(&mut self, rings: Vec<Vec<[f64; 2]>>, z0: f64, z1: f64, label: u16) {
        let (dz, sink) = if self.terrain.is_flat() {
            (0.0, 0.0)
        } else {
            let outer = &rings[0];
            let n = outer.len() as f64;
            let mid = outer.iter().fold([0.0, 0.0], |m, p| [m[0] + p[0] / n, m[1] + p[1] / n]);
            let dz = self.terrain.height(mid[0], mid[1]);
            (dz, (dz - self.terrain.lowest(outer.iter().copied())).max(0.0))
        };
        // a roof below the highest eye the terrain allows can be seen
        let eye = EYE_MAX_M + 2.0 * self.terrain.relief();
        for shape in prism_parts(rings, z0, z1, eye) {
            self.objects.push(Object { shape: shape.raised(dz, sink), label, instance: 0 });
        }
    }

    pub(super) fn tree(&mut self, at: [f64; 2], height: Option<f32>) {
        let h = height.map(f64::from).filter(|h| *h > 1.0).unwrap_or(self.cfg.tree_m);
        let r = self.cfg.crown_radius_m.min(h / 2.0);
        let base = 0.4 * h;
        self.push(Shape::Cylinder { centre: at, radius: 0.2, z0: 0.0, z1: base + 0.5 }, label::TRUNK, 0);
        let half = (h - base) / 2.0;
        self.push(Shape::Ellipsoid { centre: [at[0], at[1], base + half], radii: [r, r, half] }, label::VEGETATION, 0);
    }

    pub(super) fn pole(&mut self, at: [f64; 2], height: Option<f32>) {
        let h = height.map(f64::from).filter(|h| *h > 0.5).unwrap_or(self.cfg.pole_m);
        self.push(Shape::Cylinder { centre: at, radius: 0.12, z0: 0.0, z1: h }, label::POLE, 0);
    }

    pub(super) fn sign(&mut self, at: [f64; 2]) {
        let top = self.cfg.sign_m;
        self.push(Shape::Cylinder { centre: at, radius: 0.04, z0: 0.0, z1: top - 0.6 }, label::POLE, 0);
        self.push(Shape::Cylinder { centre: at, radius: 0.35, z0: top - 0.6, z1: top }, label::TRAFFIC_SIGN, 0);
    }

    /// A wall-like barrier along a line: one thin box per segment; the number of segments.
    pub(super) fn barrier(&mut self, xy: &[[f64; 2]], height: f64, thickness: f64, label: u16) -> usize {
        let mut n = 0;
        for w in xy.windows(2) {
            let (a, b) = (w[0], w[1]);
            let len = (b[0] - a[0]).hypot(b[1] - a[1]);
            if len == 0.0 {
                continue;
            }
            let centre = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0, height / 2.0];
            let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
            self.push(Shape::turned_box(centre, [len / 2.0, thickness / 2.0, height / 2.0], yaw), label, 0);
            if let Some(r) = band(a, b, -thickness / 2.0, thickness / 2.0) {
                self.occupied.fill(&[r], GroundKind::OtherGround);
            }
            n += 1;
        }
        n
    }

    /// Whether a footprint lies off the carriageways and buildings.
    pub(super) fn free(&self, corners: &[[f64; 2]]) -> bool {
        corners.iter().all(|p| self.ground.kind_at(p[0], p[1]) != Some(GroundKind::Road))
            && corners.iter().all(|p| self.occupied.kind_at(p[0], p[1]).is_none())
    }
}

/// The default height, the thickness (m) and the label of a fence, wall or hedge.
pub(super) fn barrier_style(cfg: &WorldConfig, name: &str) -> (f64, f64, u16) {
    match name {
        "fence" => (cfg.fence_m, 0.1, label::FENCE),
        "wall" => (cfg.wall_m, 0.3, label::FENCE),
        _ => (cfg.hedge_m, 0.8, label::VEGETATION),
    }
}
