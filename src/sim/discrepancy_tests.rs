//! Each map-world discrepancy option changes the world as stated and not the map: on the
//! Karlsruhe sample, every option alone against the world without discrepancy.

use super::build::testing::karlsruhe_map;
use super::build::{build_world, WorldStats};
use super::config::WorldConfig;
use super::material::label;
use super::polygon::inside;
use super::scan::{simulate, Pose, ScanConfig};
use super::shapes::Shape;
use super::world::{Object, World};
use crate::map::classes::Class;

const EXTENT: [f64; 4] = [-400.0, -400.0, 400.0, 400.0];

/// The world of `cfg` on top of no discrepancy and, with `quiet`, no distractors either; the
/// map is checked unchanged by the build.
fn world(cfg: impl Fn(WorldConfig) -> WorldConfig, quiet: bool) -> (World, WorldStats) {
    world_of_seed(cfg, quiet, 3)
}

fn world_of_seed(cfg: impl Fn(WorldConfig) -> WorldConfig, quiet: bool, seed: u64) -> (World, WorldStats) {
    let (osm, map, proj) = karlsruhe_map();
    let before = map.clone();
    let base = WorldConfig::default().without_discrepancy();
    let base = if quiet { base.without_distractors() } else { base };
    let out = build_world(&osm, &map, &proj, EXTENT, &cfg(base), seed);
    assert!(map.areas == before.areas && map.lines == before.lines, "the world leaves the map as it is");
    out
}

/// The outer rings of the mapped buildings, without their closing vertex.
fn mapped_buildings() -> Vec<Vec<[f64; 2]>> {
    let (_, map, _) = karlsruhe_map();
    map.areas
        .iter()
        .filter(|a| a.class == Class::BUILDING)
        .map(|a| {
            let mut r: Vec<[f64; 2]> = a.rings[0].iter().map(|c| [c.x, c.y]).collect();
            r.pop();
            r
        })
        .collect()
}

fn building_wall_starts(w: &World) -> Vec<[f64; 2]> {
    w.objects()
        .iter()
        .filter_map(|o| match o.shape {
            Shape::Wall { a, .. } if o.label == label::BUILDING => Some(a),
            _ => None,
        })
        .collect()
}

/// Per mapped building, the move of each corner to the nearest wall corner of the world.
fn corner_moves(w: &World) -> Vec<Vec<[f64; 2]>> {
    let starts = building_wall_starts(w);
    mapped_buildings()
        .iter()
        .map(|ring| {
            ring.iter()
                .map(|v| {
                    let d = |s: &[f64; 2]| (s[0] - v[0]).hypot(s[1] - v[1]);
                    let s = starts.iter().min_by(|a, b| d(a).total_cmp(&d(b))).unwrap();
                    [s[0] - v[0], s[1] - v[1]]
                })
                .collect()
        })
        .collect()
}

fn rigid(moves: &[[f64; 2]]) -> bool {
    moves.iter().all(|m| (m[0] - moves[0][0]).abs() < 1e-9 && (m[1] - moves[0][1]).abs() < 1e-9)
}

/// The move most of a building's corners share, if at least half do: terraced houses share
/// corners with their neighbours, whose own corners may then be nearer.
fn common_move(moves: &[[f64; 2]]) -> Option<[f64; 2]> {
    let same = |a: &[f64; 2], b: &[f64; 2]| (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9;
    let best = moves.iter().max_by_key(|m| moves.iter().filter(|o| same(m, o)).count())?;
    (2 * moves.iter().filter(|o| same(best, o)).count() >= moves.len()).then_some(*best)
}

#[test]
fn footprint_offsets_shift_each_building_whole_by_their_spread() {
    let (w, stats) = world(|c| WorldConfig { footprint_offset_m: 0.2, ..c }, true);
    assert_eq!(stats.buildings, 170);
    let moves = corner_moves(&w);
    let moved_whole = moves.iter().filter(|m| common_move(m).is_some()).count();
    assert!(moved_whole >= 150, "{moved_whole} of 170 buildings moved whole");
    // the spread, from the detached buildings (no corner within 2 m of another building's,
    // so that each corner's nearest world corner is its own) over ten seeds
    let rings = mapped_buildings();
    let detached: Vec<usize> = (0..rings.len())
        .filter(|&i| {
            let others = rings.iter().enumerate().filter(|(j, _)| *j != i).flat_map(|(_, r)| r);
            others.into_iter().all(|q| rings[i].iter().all(|v| (q[0] - v[0]).hypot(q[1] - v[1]) >= 2.0))
        })
        .collect();
    let mut shifts = Vec::new();
    for seed in 0..10 {
        let moves = corner_moves(&world_of_seed(|c| WorldConfig { footprint_offset_m: 0.2, ..c }, true, seed).0);
        let whole: Vec<usize> = detached.iter().copied().filter(|&i| rigid(&moves[i])).collect();
        assert!(
            whole.len() + 1 >= detached.len(),
            "{} of {} detached buildings moved whole",
            whole.len(),
            detached.len()
        );
        shifts.extend(whole.iter().map(|&i| moves[i][0]));
    }
    assert!(shifts.len() >= 100, "{}", shifts.len());
    let sd = |k: usize| (shifts.iter().map(|s| s[k] * s[k]).sum::<f64>() / shifts.len() as f64).sqrt();
    assert!((sd(0) - 0.2).abs() < 0.04 && (sd(1) - 0.2).abs() < 0.04, "{} {}", sd(0), sd(1));
    // without the option every corner stands where it is mapped
    let (flat, _) = world(|c| c, true);
    assert!(corner_moves(&flat).iter().flatten().all(|m| m[0] == 0.0 && m[1] == 0.0));
}

#[test]
fn shape_error_moves_corners_each_on_its_own_within_a_quarter_edge() {
    let (w, _) = world(|c| WorldConfig { footprint_shape_m: 0.3, ..c }, true);
    let moves = corner_moves(&w);
    let bent = moves.iter().filter(|m| !rigid(m)).count();
    assert!(bent >= 150, "{bent} of 170 buildings changed shape");
    let mut within = 0;
    let mut corners = 0;
    for (ring, m) in mapped_buildings().iter().zip(&moves) {
        let n = ring.len();
        for k in 0..n {
            let (a, p, b) = (ring[(k + n - 1) % n], ring[k], ring[(k + 1) % n]);
            let edge = (p[0] - a[0]).hypot(p[1] - a[1]).min((b[0] - p[0]).hypot(b[1] - p[1]));
            within += (m[k][0].hypot(m[k][1]) <= edge / 4.0 + 1e-9) as usize;
            corners += 1;
        }
    }
    assert!(within as f64 >= 0.97 * corners as f64, "{within} of {corners}");
}

/// The objects of `a` that `b` lacks.
fn extra(a: &World, b: &World) -> Vec<Object> {
    a.objects().iter().filter(|o| !b.objects().contains(o)).cloned().collect()
}

#[test]
fn unmapped_buildings_stand_off_the_roads_and_the_mapped_buildings() {
    let (w, stats) = world(|c| WorldConfig { unmapped_buildings_per_100m: 2.0, ..c }, true);
    let (plain, plain_stats) = world(|c| c, true);
    assert_eq!((stats.buildings, plain_stats.unmapped_buildings), (170, 0));
    assert!(stats.unmapped_buildings > 20, "{stats:?}");
    let added = extra(&w, &plain);
    let walls: Vec<&Object> = added.iter().filter(|o| matches!(o.shape, Shape::Wall { .. })).collect();
    assert!(added.iter().all(|o| o.label == label::BUILDING));
    assert_eq!(walls.len(), 4 * stats.unmapped_buildings, "four walls each");
    let mapped = mapped_buildings();
    for o in walls {
        let Shape::Wall { a, b, .. } = o.shape else { unreachable!() };
        let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
        assert_ne!(w.ground_label(mid[0], mid[1]), label::ROAD, "{o:?}");
        assert!(mapped.iter().all(|r| !inside(std::slice::from_ref(r), mid)), "{o:?} inside a mapped building");
    }
}

#[test]
fn unmapped_barriers_line_the_sidewalks_off_the_roads() {
    let (w, stats) = world(|c| WorldConfig { unmapped_barriers: 0.5, ..c }, true);
    let (plain, _) = world(|c| c, true);
    let added = extra(&w, &plain);
    assert!(stats.unmapped_barrier_segments > 100, "{stats:?}");
    assert_eq!(added.len(), stats.unmapped_barrier_segments);
    let mapped = mapped_buildings();
    for o in &added {
        assert!(matches!(o.label, label::FENCE | label::VEGETATION), "{o:?}");
        let Shape::Box { centre, half, .. } = o.shape else { panic!("{o:?}: a barrier is a box") };
        assert!(half[2] * 2.0 <= 2.0 + 1e-9, "{o:?}: no barrier is higher than a wall");
        assert_ne!(w.ground_label(centre[0], centre[1]), label::ROAD, "{o:?}");
        assert!(mapped.iter().all(|r| !inside(std::slice::from_ref(r), [centre[0], centre[1]])), "{o:?}");
    }
    // the three kinds appear
    for l in [label::FENCE, label::VEGETATION] {
        assert!(added.iter().any(|o| o.label == l));
    }
}

#[test]
fn on_terrain_things_stand_on_the_ground_and_the_tilted_scan_lands_on_it() {
    let (w, stats) = world(|c| WorldConfig { terrain_grade: 0.04, terrain_wavelength_m: 300.0, ..c }, false);
    let t = w.terrain();
    assert!(!t.is_flat() && t.relief() > 1.0);
    assert_eq!(stats.buildings, 170);
    // every wall and trunk reaches down to the ground under it, and up above it
    for o in w.objects() {
        match o.shape {
            Shape::Wall { a, b, z0, z1 } if o.label == label::BUILDING => {
                assert!(z0 <= t.height(a[0], a[1]).min(t.height(b[0], b[1])) + 1e-9, "{o:?}");
                assert!(z1 > t.height(a[0], a[1]).max(t.height(b[0], b[1])), "{o:?}");
            }
            // trunks and poles (a sign's plate is up on its pole)
            Shape::Cylinder { centre, z0, .. } if o.label != label::TRAFFIC_SIGN => {
                assert!(z0 <= t.height(centre[0], centre[1]) + 1e-9, "{o:?}")
            }
            _ => {}
        }
    }
    // a scan on a slope: the sensor 1.73 m over the ground, tilted with it; its ground points,
    // taken back to the world through the sensor's attitude, lie on the terrain
    let (x, y) = (12.0, -30.0);
    let pose = Pose::level([x, y, 1.73], 0.6).on(t);
    assert!((pose.position[2] - t.height(x, y) - 1.73).abs() < 1e-12 && pose.tilt != [0.0, 0.0]);
    let cfg = ScanConfig { range_noise: 0.0, ..ScanConfig::default() };
    let scan = simulate(&w, &crate::sim::sensor::Sensor::kitti(), pose, &cfg);
    let tilt = super::terrain::tilt_of(pose.tilt[0], pose.tilt[1]);
    let (s, c) = pose.heading.sin_cos();
    let mut ground = 0;
    for (p, &l) in scan.points.iter().zip(&scan.labels) {
        if !matches!(l as u16, label::ROAD | label::SIDEWALK | label::PARKING | label::TERRAIN | label::OTHER_GROUND) {
            continue;
        }
        let [px, py, pz] = [p[0] as f64, p[1] as f64, p[2] as f64];
        let level = [c * px - s * py, s * px + c * py, pz];
        let d = super::terrain::rotate(&tilt, level);
        let q = [pose.position[0] + d[0], pose.position[1] + d[1], pose.position[2] + d[2]];
        assert!(
            (q[2] - t.height(q[0], q[1])).abs() < 1e-3,
            "a ground point {:.3} m off the terrain",
            q[2] - t.height(q[0], q[1])
        );
        ground += 1;
    }
    assert!(ground > 50_000, "{ground}");
}
