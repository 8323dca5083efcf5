//! Scan registration on synthetic scenes: a known motion, flat ground, turns in one frame, an
//! empty scan, the voxel levels and the plane fits.

use super::*;

/// A street scene seen from `pose`: ground, two house fronts along the street with recesses
/// and their side walls, and a wall across its end, sampled every 0.2 m, in the sensor's frame.
fn scene_from(pose: &Pose) -> Vec<[f32; 4]> {
    let mut world = Vec::new();
    let mut add = |p: V3| world.push(p);
    for i in 0..300 {
        for j in 0..100 {
            let (x, y) = (-20.0 + i as f64 * 0.2, -10.0 + j as f64 * 0.2);
            add([x, y, -1.7]);
        }
    }
    for i in 0..300 {
        for k in 0..40 {
            let (x, z) = (-20.0 + i as f64 * 0.2, -1.7 + k as f64 * 0.2);
            // fronts with a recess every 10 m, so the street is not the same all along
            let recess = if (i / 50) % 2 == 0 { 0.0 } else { 1.5 };
            add([x, 10.0 + recess, z]);
            add([x, -10.0 - recess, z]);
        }
    }
    for j in 0..100 {
        for k in 0..40 {
            add([40.0, -10.0 + j as f64 * 0.2, -1.7 + k as f64 * 0.2]);
        }
    }
    // the recesses' side walls, across the street
    for r in 1..8 {
        for j in 0..8 {
            for k in 0..40 {
                let (x, y, z) = (-20.0 + 10.0 * r as f64, 10.0 + j as f64 * 0.2, -1.7 + k as f64 * 0.2);
                add([x, y, z]);
                add([x, -y, z]);
            }
        }
    }
    let inv = pose.inverse();
    world.into_iter().map(|p| apply(&inv, p)).map(|p| [p[0] as f32, p[1] as f32, p[2] as f32, 0.0]).collect()
}

#[test]
fn a_known_motion_is_recovered() {
    let a = Pose::IDENTITY;
    let mut b = crate::geo::positions::Pose::from_rpy(0.01, -0.005, 0.08);
    b.t = [3.2, 0.4, 0.02];
    let reference = Prepared::new(&scene_from(&a));
    let found = register(&Prepared::new(&scene_from(&b)), &reference, Pose::IDENTITY, None).expect("registered");
    assert!(!found.blind(), "{found:?}");
    let found = found.pose;
    for i in 0..3 {
        assert!((found.t[i] - b.t[i]).abs() < 0.05, "{:?} against {:?}", found.t, b.t);
    }
    let yaw = found.r[1][0].atan2(found.r[0][0]);
    assert!((yaw - 0.08).abs() < 0.005, "{yaw}");
}

/// A bumpy field (ground only, some relief to fit roll and pitch) seen from `dx` metres on.
fn field(dx: f64) -> Vec<[f32; 4]> {
    let mut v = Vec::new();
    for i in 0..300 {
        for j in 0..200 {
            let (x, y) = (-30.0 + i as f64 * 0.2, -20.0 + j as f64 * 0.2);
            v.push([(x - dx) as f32, y as f32, (-1.7 + 0.02 * (x * 0.3).sin()) as f32, 0.0]);
        }
    }
    v
}

#[test]
fn flat_ground_alone_registers_blind_to_the_horizontal_motion() {
    // the field and the same field 3 m on
    let found = register(&Prepared::new(&field(3.0)), &Prepared::new(&field(0.0)), Pose::IDENTITY, None);
    let found = found.expect("the ground fits");
    assert!(found.blind() && found.turn_blind(), "{found:?}");
    // ground turns freely: no turned start fits clearly better, so the turn stays the guess's
    let yaw = found.pose.r[1][0].atan2(found.pose.r[0][0]);
    assert!(yaw.abs() < 0.01, "{yaw}");
    // the street scene pins it down
    let reference = Prepared::new(&scene_from(&Pose::IDENTITY));
    let street = register(&reference, &reference, Pose::IDENTITY, None).expect("registered");
    assert!(street.horizontal > 10.0 * BLIND_BELOW && street.yaw > 10.0 * YAW_BLIND_BELOW, "{street:?}");
}

/// The pose found for `scene_from(truth)` against `scene_from(IDENTITY)` from `guess`, and the
/// largest error of its translation and its yaw's error.
fn found_from(truth: Pose, guess: Pose) -> (f64, f64) {
    let reference = Prepared::new(&scene_from(&Pose::IDENTITY));
    let found = register(&Prepared::new(&scene_from(&truth)), &reference, guess, None).expect("registered").pose;
    let dt = (0..3).map(|i| (found.t[i] - truth.t[i]).abs()).fold(0.0, f64::max);
    let yaw = |p: &Pose| p.r[1][0].atan2(p.r[0][0]);
    (dt, crate::track::graph::wrap(yaw(&found) - yaw(&truth)).abs())
}

#[test]
fn a_turn_in_one_frame_is_found_from_the_turned_starts() {
    // the guess drives straight on at 4 m a frame; the car turned left by 90° at that speed,
    // or turned round on the spot
    let straight = Pose { t: [4.0, 0.0, 0.0], ..Pose::IDENTITY };
    let mut left = Pose::from_rpy(0.0, 0.0, std::f64::consts::FRAC_PI_2);
    left.t = [2.8, 2.9, 0.0];
    let mut round = Pose::from_rpy(0.0, 0.0, std::f64::consts::PI);
    round.t = [0.5, 0.3, 0.0];
    for truth in [left, round] {
        let (dt, dyaw) = found_from(truth, straight);
        assert!(dt < 0.1 && dyaw < 0.01, "{dt} m, {dyaw} rad off {truth:?}");
    }
}

#[test]
fn an_empty_scan_does_not_register() {
    let reference = Prepared::new(&scene_from(&Pose::IDENTITY));
    assert!(register(&Prepared::new(&[]), &reference, Pose::IDENTITY, None).is_none());
    let far: Vec<[f32; 4]> = vec![[f32::NAN, 0.0, 0.0, 0.0], [200.0, 0.0, 0.0, 0.0]];
    assert!(register(&Prepared::new(&far), &reference, Pose::IDENTITY, None).is_none());
}

#[test]
fn each_level_is_twice_the_next_and_its_voxels_merge_the_finer_ones() {
    for w in LEVELS_M.windows(2) {
        assert_eq!(w[0], 2.0 * w[1]);
    }
    let pts = scene_from(&Pose::IDENTITY);
    let prepared = Prepared::new(&pts);
    for (level, &v) in LEVELS_M.iter().enumerate() {
        let direct = cells(&pts, v);
        assert_eq!(prepared.planes[level].planes.len(), Target::new(&direct, v).planes.len(), "level {v} m");
        assert_eq!(prepared.samples[level], samples(&direct), "level {v} m");
    }
}

#[test]
fn normals_of_a_plane_and_eigen_pairs() {
    // points on the plane z = 0.3 x: normal along (-0.3, 0, 1)
    let pts: Vec<[f32; 4]> = (0..400)
        .map(|i| [10.0 + (i % 20) as f32 * 0.05, (i / 20) as f32 * 0.05, 0.3 * (10.0 + (i % 20) as f32 * 0.05), 0.0])
        .collect();
    let t = Target::new(&cells(&pts, 4.0), 4.0);
    assert_eq!(t.planes.len(), 1);
    let (_, n) = *t.planes.values().next().unwrap();
    let e = [-0.3, 0.0, 1.0].map(|c: f64| c / 1.09f64.sqrt());
    assert!(dot(n, e).abs() > 1.0 - 1e-6, "{n:?}");
    // a line has no plane
    let line: Vec<[f32; 4]> = (0..40).map(|i| [10.0 + i as f32 * 0.05, 0.0, 0.0, 0.0]).collect();
    assert!(Target::new(&cells(&line, 4.0), 4.0).planes.is_empty());
}

#[test]
fn the_odometer_does_not_trust_a_step_far_beyond_its_typical_one() {
    let mut odometer = Odometer::default();
    // anything goes before a step is known
    assert!(odometer.plausible(30.0));
    // three steps of 3 m along the street make 3 m typical: up to 2 x 3 + 2 m is trusted
    for k in 1..=3 {
        let scan = Prepared::new(&scene_from(&Pose { t: [3.0 * k as f64, 0.0, 0.0], ..Pose::IDENTITY }));
        let prev = Prepared::new(&scene_from(&Pose { t: [3.0 * (k - 1) as f64, 0.0, 0.0], ..Pose::IDENTITY }));
        assert!(odometer.next(&scan, &prev).is_some());
    }
    assert!((odometer.typical_step.unwrap() - 3.0).abs() < 0.05, "{odometer:?}");
    assert!(odometer.plausible(7.9) && !odometer.plausible(8.1));
    // a blind registration (ground only, standing still) does not teach the odometer a step:
    // a later drive at 3 m a frame still passes
    let mut start = Odometer::default();
    let ground = Prepared::new(&field(0.0));
    for _ in 0..5 {
        assert!(start.next(&ground, &ground).is_some_and(|r| r.blind()));
    }
    assert!(start.typical_step.is_none() && start.plausible(3.0), "{start:?}");
}
