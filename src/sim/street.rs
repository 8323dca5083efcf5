//! What stands along a street in the world and not on its map: parked cars on the parking
//! strips, unmapped trees and poles along the sidewalks, and the map-world discrepancies that
//! line streets (buildings the map lacks behind the sidewalks, fences, walls and hedges along
//! their back edges). Each road draws from its own random streams.

use super::builder::{barrier_style, rng, Builder, Stream};
use super::config::{urban, CAR_SIZE_M};
use super::ground::GroundKind;
use super::material::label;
use super::shapes::Shape;
use crate::map::osm::physical::Physical;
use crate::util::rng::Rng;

/// Parked cars on the road's parking strips, unmapped trees and poles along its sidewalks, and,
/// on urban roads, the buildings and barriers the map lacks.
pub(super) fn street_side(b: &mut Builder, id: i64, xy: &[[f64; 2]], phys: &Physical, w: f64, strip: f64, walk: f64) {
    let cfg = b.cfg;
    let mut cars = rng(b.seed, Stream::Cars, id);
    let mut things = rng(b.seed, Stream::Unmapped, id);
    let mut buildings = rng(b.seed, Stream::UnmappedBuildings, id);
    let mut barriers = rng(b.seed, Stream::UnmappedBarriers, id);
    for s in xy.windows(2) {
        let (a, c) = (s[0], s[1]);
        let len = (c[0] - a[0]).hypot(c[1] - a[1]);
        if len < 1.0 {
            continue;
        }
        let (ux, uy) = ((c[0] - a[0]) / len, (c[1] - a[1]) / len);
        let at = |along: f64, left: f64| [a[0] + ux * along - uy * left, a[1] + uy * along + ux * left];
        for side in [1.0, -1.0] {
            // cars: gaps drawn uniformly around the mean spacing that the density gives
            if strip > 0.0 {
                let spacing = 100.0 / cfg.parked_cars_per_100m;
                let mut along = cars.unit() * spacing;
                while along + CAR_SIZE_M[0] / 2.0 < len {
                    let centre = at(along, side * (w / 2.0 + strip / 2.0));
                    let [l, wd, h] = CAR_SIZE_M;
                    let corners = [-1.0, 1.0].map(|i| {
                        [-1.0, 1.0].map(|j| at(along + i * l / 2.0, side * (w / 2.0 + strip / 2.0) + j * wd / 2.0))
                    });
                    if along > l / 2.0 && b.free(corners.as_flattened()) && b.stats.parked_cars < u16::MAX as usize {
                        b.stats.parked_cars += 1;
                        let yaw = uy.atan2(ux) + 0.05 * (cars.unit() - 0.5);
                        let half = [l / 2.0, wd / 2.0, h / 2.0];
                        b.push(
                            Shape::turned_box([centre[0], centre[1], h / 2.0], half, yaw),
                            label::CAR,
                            b.stats.parked_cars as u16,
                        );
                    }
                    along += l + (2.0 * cars.unit()) * (spacing - l).max(0.5);
                }
            }
            if !urban(phys.road) {
                continue;
            }
            let back = w / 2.0 + strip + walk;
            unmapped_barriers(b, &mut barriers, a, c, side, back);
            unmapped_buildings(b, &mut buildings, a, c, side, back);
            for (density, pole) in [(cfg.unmapped_poles_per_100m, true), (cfg.unmapped_trees_per_100m, false)] {
                if density <= 0.0 {
                    continue;
                }
                let spacing = 100.0 / density;
                let mut along = things.unit() * spacing;
                while along < len {
                    let offset = w / 2.0 + strip + if pole { 0.3 } else { walk + 0.8 };
                    let p = at(along, side * offset);
                    if b.free(&[p]) {
                        if pole {
                            b.pole(p, None);
                            b.stats.unmapped_poles += 1;
                        } else {
                            b.tree(p, None);
                            b.stats.unmapped_trees += 1;
                        }
                    }
                    along += 2.0 * things.unit() * spacing;
                }
            }
        }
    }
}

/// Setback of an unmapped building from the back of the sidewalk, and its frontage, depth and
/// height, m: uniform draws over these ranges (sheds, garages and small new builds; a choice).
const UNMAPPED_BUILDING_SETBACK_M: [f64; 2] = [1.0, 12.0];
const UNMAPPED_BUILDING_FRONTAGE_M: [f64; 2] = [4.0, 12.0];
const UNMAPPED_BUILDING_DEPTH_M: [f64; 2] = [4.0, 10.0];
const UNMAPPED_BUILDING_HEIGHT_M: [f64; 2] = [2.5, 9.0];

/// Length of the pieces an unmapped barrier is laid in, m (each piece only where it is free).
const BARRIER_PIECE_M: f64 = 2.0;

fn between(r: &mut Rng, [lo, hi]: [f64; 2]) -> f64 {
    lo + (hi - lo) * r.unit()
}

/// Buildings the map lacks on one side (`side`: 1 left, -1 right) of the segment a-c, behind
/// the sidewalk whose back edge is `back` metres from the centre line: boxes at a mean spacing
/// the density gives, each only where its footprint is free. They join the occupied ground.
fn unmapped_buildings(b: &mut Builder, r: &mut Rng, a: [f64; 2], c: [f64; 2], side: f64, back: f64) {
    let density = b.cfg.unmapped_buildings_per_100m;
    if density <= 0.0 {
        return;
    }
    let len = (c[0] - a[0]).hypot(c[1] - a[1]);
    let (ux, uy) = ((c[0] - a[0]) / len, (c[1] - a[1]) / len);
    let at = |along: f64, left: f64| [a[0] + ux * along - uy * left, a[1] + uy * along + ux * left];
    let spacing = 100.0 / density;
    let mut along = r.unit() * spacing;
    while along < len {
        let (setback, frontage, depth, height) = (
            between(r, UNMAPPED_BUILDING_SETBACK_M),
            between(r, UNMAPPED_BUILDING_FRONTAGE_M),
            between(r, UNMAPPED_BUILDING_DEPTH_M),
            between(r, UNMAPPED_BUILDING_HEIGHT_M),
        );
        let (near, far) = (back + setback, back + setback + depth);
        let corners = [
            at(along, side * near),
            at(along + frontage, side * near),
            at(along + frontage, side * far),
            at(along, side * far),
        ];
        // the corners, edge midpoints and centre must all be free
        let probe: Vec<[f64; 2]> = (0..9)
            .map(|k| at(along + frontage * (k % 3) as f64 / 2.0, side * (near + depth * (k / 3) as f64 / 2.0)))
            .collect();
        if b.free(&probe) {
            let ring = corners.to_vec();
            b.occupied.fill(std::slice::from_ref(&ring), GroundKind::OtherGround);
            b.solid(vec![ring], 0.0, height, label::BUILDING);
            b.stats.unmapped_buildings += 1;
        }
        along += frontage + 2.0 * r.unit() * spacing;
    }
}

/// A fence, wall or hedge the map lacks along the back edge of the sidewalk (`back` metres
/// from the centre line) of one side of the segment a-c, with the chance the configured share
/// gives; laid in pieces, each where it is free.
fn unmapped_barriers(b: &mut Builder, r: &mut Rng, a: [f64; 2], c: [f64; 2], side: f64, back: f64) {
    let share = b.cfg.unmapped_barriers;
    if share <= 0.0 || r.unit() >= share {
        return;
    }
    let name = ["fence", "wall", "hedge"][r.below(3) as usize];
    let (height, thickness, label) = barrier_style(b.cfg, name);
    let len = (c[0] - a[0]).hypot(c[1] - a[1]);
    let (ux, uy) = ((c[0] - a[0]) / len, (c[1] - a[1]) / len);
    let offset = side * (back + thickness / 2.0 + 0.1);
    let at = |along: f64| [a[0] + ux * along - uy * offset, a[1] + uy * along + ux * offset];
    let pieces = (len / BARRIER_PIECE_M).ceil() as usize;
    for k in 0..pieces {
        let (p, q) = (at(k as f64 * len / pieces as f64), at((k + 1) as f64 * len / pieces as f64));
        if b.free(&[p, q]) {
            b.stats.unmapped_barrier_segments += b.barrier(&[p, q], height, thickness, label);
        }
    }
}
