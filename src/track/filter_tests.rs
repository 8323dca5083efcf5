//! The filter on drives over small synthetic road graphs: each test fails if the motion model,
//! the likelihood or the graph were wrong.

use super::filter::{Filter, FilterConfig};
use super::graph::tests::{crossroads, samples};
use super::graph::RoadGraph;
use super::motion::{Motion, Planar};
use std::f64::consts::PI;

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Scores peaked at each of `peaks` (position, height): the 60 tiles nearest each, scored
/// `height - d / 50`.
fn scores(tiles: &[[f64; 2]], peaks: &[([f64; 2], f32)]) -> Vec<(usize, f32)> {
    let mut top = Vec::new();
    for &(p, h) in peaks {
        let mut near: Vec<(usize, f64)> = tiles.iter().enumerate().map(|(i, &t)| (i, dist(t, p))).collect();
        near.sort_by(|a, b| a.1.total_cmp(&b.1));
        top.extend(near.iter().take(60).map(|&(i, d)| (i, h - d as f32 / 50.0)));
    }
    top.sort_by(|a, b| b.1.total_cmp(&a.1));
    top
}

/// Poses every `step` metres along straight legs through `points`.
fn drive(points: &[[f64; 2]], step: f64) -> Vec<Planar> {
    let mut out = Vec::new();
    for w in points.windows(2) {
        let yaw = (w[1][1] - w[0][1]).atan2(w[1][0] - w[0][0]);
        let n = (dist(w[0], w[1]) / step).round() as usize;
        for k in 0..n {
            let t = k as f64 / n as f64;
            out.push(Planar { x: w[0][0] + t * (w[1][0] - w[0][0]), y: w[0][1] + t * (w[1][1] - w[0][1]), yaw });
        }
    }
    let (last, yaw) = (points[points.len() - 1], out.last().map_or(0.0, |p| p.yaw));
    out.push(Planar { x: last[0], y: last[1], yaw });
    out
}

/// Run the filter along `truth`, scoring the frames `measured` says (at the truth and at any
/// `decoy` of that frame), and return each frame's estimate error and confidence.
fn run(
    tiles: &[[f64; 2]],
    truth: &[Planar],
    measured: impl Fn(usize) -> bool,
    decoy: impl Fn(usize) -> Option<[f64; 2]>,
) -> Vec<(f64, f64)> {
    let graph = RoadGraph::build(tiles);
    let mut f = Filter::new(&graph, FilterConfig::new(0.05, 7));
    let mut out = Vec::new();
    for (i, p) in truth.iter().enumerate() {
        let motion = if i == 0 { Motion::STILL } else { Motion::between(truth[i - 1], *p) };
        let mut peaks = vec![([p.x, p.y], 1.0)];
        peaks.extend(decoy(i).map(|d| (d, 0.97)));
        let top = scores(tiles, &peaks);
        let e = f.step(motion, measured(i).then_some(top.as_slice()));
        out.push(e.map_or((f64::INFINITY, 0.0), |e| (dist(e.xy, [p.x, p.y]), e.confidence)));
    }
    out
}

#[test]
fn the_belief_turns_with_the_odometry_at_a_junction() {
    // east to the crossroads, then left up the northern arm; scores only for the first 40 m
    let truth = drive(&[[-80.0, 0.0], [0.0, 0.0], [0.0, 80.0]], 4.0);
    let errors = run(&crossroads(), &truth, |i| i < 10, |_| None);
    assert!(errors[9].0 < 3.0, "{:?}", errors[9]);
    // 60 m after the last scores, on the northern arm by odometry alone (straight on would be
    // 80 m off, at (80, 0))
    let last = errors.last().unwrap();
    assert!(last.0 < 5.0, "{errors:?}");
}

#[test]
fn a_u_turn_sends_the_belief_back_the_way_it_came() {
    let tiles = samples([-200.0, 0.0], [200.0, 0.0]);
    let mut truth = drive(&[[-100.0, 0.0], [0.0, 0.0]], 4.0);
    // three frames turning 60° each, 1 m apart, on the spot as a three-point turn is
    for k in 1..=3 {
        let p = *truth.last().unwrap();
        truth.push(Planar { x: p.x + 0.3, y: p.y, yaw: k as f64 * PI / 3.0 });
    }
    let p = *truth.last().unwrap();
    truth.extend(drive(&[[p.x, 0.0], [-60.0, 0.0]], 4.0).into_iter().skip(1).map(|q| Planar { yaw: PI, ..q }));
    let errors = run(&tiles, &truth, |i| i < 20, |_| None);
    // 60 m back west without scores: a filter that kept going east would be 120 m off
    assert!(errors.last().unwrap().0 < 6.0, "{errors:?}");
}

#[test]
fn higher_scores_win_over_a_slightly_lower_decoy() {
    // two parallel roads 200 m apart; every frame scores the true road 1.0 and the other 0.97
    let mut tiles = samples([-200.0, 0.0], [200.0, 0.0]);
    tiles.extend(samples([-200.0, 200.0], [200.0, 200.0]));
    let truth = drive(&[[-150.0, 0.0], [50.0, 0.0]], 4.0);
    let errors = run(&tiles, &truth, |_| true, |i| Some([truth[i].x, 200.0]));
    let (e, confidence) = *errors.last().unwrap();
    assert!(e < 3.0 && confidence > 0.8, "{e} {confidence}");
}

#[test]
fn after_a_kidnap_the_belief_spreads_and_recovers() {
    // east along the W-E road, then (unseen) moved to the northern arm and driving north
    let tiles = crossroads();
    let mut truth = drive(&[[-90.0, 0.0], [-10.0, 0.0]], 4.0);
    let before = truth.len();
    truth.extend(drive(&[[0.0, 30.0], [0.0, 95.0]], 4.0));
    let errors = run(&tiles, &truth, |_| true, |_| None);
    assert!(errors[before - 1].0 < 3.0, "{:?}", &errors[..before]);
    // fixed again within 10 frames (40 m) and held to the end
    let back = (before..truth.len()).find(|&i| errors[i..].iter().all(|e| e.0 < 5.0));
    assert!(back.is_some_and(|i| i - before <= 10), "{:?}", &errors[before..]);
}

#[test]
fn frames_without_scores_only_move_the_belief() {
    let tiles = samples([-200.0, 0.0], [200.0, 0.0]);
    let graph = RoadGraph::build(&tiles);
    let mut f = Filter::new(&graph, FilterConfig::new(0.05, 1));
    // no estimate before any scores, and none from a frame with no finite score
    assert!(f.step(Motion::STILL, None).is_none());
    let empty = [(0usize, f32::NEG_INFINITY)];
    assert!(f.step(Motion::STILL, Some(&empty)).is_none());
    let top = scores(&tiles, &[([0.0, 0.0], 1.0)]);
    let e = f.step(Motion::STILL, Some(&top)).unwrap();
    assert!(dist(e.xy, [0.0, 0.0]) < 2.0 && e.injected == 2000);
    // 40 m on without scores: the belief moved with the odometry (half of it each way, as
    // nothing told the filter which way the car faces), and nothing was drawn anew
    let mut e = e;
    for _ in 0..10 {
        e = f.step(Motion { metres: 4.0, ..Motion::STILL }, None).unwrap();
        assert_eq!(e.injected, 0);
    }
    assert!((dist(e.xy, [0.0, 0.0]) - 40.0).abs() < 4.0, "{e:?}");
}

#[test]
fn a_distance_the_odometry_could_not_measure_spreads_the_belief_along_the_road() {
    let tiles = samples([-200.0, 0.0], [200.0, 0.0]);
    let graph = RoadGraph::build(&tiles);
    let confidence_after = |motion: Motion| {
        let mut f = Filter::new(&graph, FilterConfig::new(0.05, 3));
        f.step(Motion::STILL, Some(&scores(&tiles, &[([-100.0, 0.0], 1.0)])));
        (0..20).map(|_| f.step(motion, None).unwrap()).last().unwrap()
    };
    let measured = confidence_after(Motion { metres: 4.0, ..Motion::STILL });
    let unmeasured = confidence_after(Motion { metres: 4.0, unmeasured_sd: Some(2.0), ..Motion::STILL });
    // 20 steps of 0.4 m noise stay within the 10 m cluster; of 2 m (9 m in all) they do not
    assert!(unmeasured.confidence < 0.8 * measured.confidence, "{unmeasured:?} against {measured:?}");
    // both moved 80 m (half of the particles each way: nothing told which way the car faces)
    for e in [measured, unmeasured] {
        assert!((dist(e.xy, [-100.0, 0.0]) - 80.0).abs() < 5.0, "{e:?}");
    }
}

#[test]
fn particles_do_not_pile_up_where_a_road_ends() {
    // the first scan scores a place on a long road and one 10 m before the end of a short road
    // 200 m north alike; then the car drives 48 m east with no scores. The particles of the
    // short road stop at its end, all on one node, while the true ones spread over a few metres
    let mut tiles = samples([-300.0, 0.0], [300.0, 0.0]);
    tiles.extend(samples([-300.0, 200.0], [-100.0, 200.0]));
    let graph = RoadGraph::build(&tiles);
    let mut f = Filter::new(&graph, FilterConfig::new(0.05, 2));
    let both = scores(&tiles, &[([-150.0, 0.0], 1.0), ([-110.0, 200.0], 1.0)]);
    f.step(Motion::STILL, Some(&both));
    // the first step tells the filter which way the car faces on each road: it scores the
    // places 4 m east alike
    let step = Motion { metres: 4.0, ..Motion::STILL };
    f.step(step, Some(&scores(&tiles, &[([-146.0, 0.0], 1.0), ([-106.0, 200.0], 1.0)])));
    for _ in 0..12 {
        f.step(step, None);
    }
    // a scan that scores neither (a place far from both): the piled-up walks weigh as the
    // distance they missed says
    let e = f.step(step, Some(&scores(&tiles, &[([250.0, 0.0], 1.0)]))).unwrap();
    assert!(dist(e.xy, [-94.0, 0.0]) < 6.0, "{e:?}");
}

#[test]
fn the_estimate_leaves_its_cluster_only_for_a_clearly_larger_one() {
    // two parallel roads 200 m apart; a car standing still, its first scan scored at the truth,
    // then scans that score a place on the other road better (a flat likelihood, T = 2): the
    // belief moves there frame by frame, and the estimate follows once that cluster outweighs
    // the one it follows by the switch ratio
    let mut tiles = samples([-300.0, 0.0], [300.0, 0.0]);
    tiles.extend(samples([-300.0, 200.0], [300.0, 200.0]));
    let graph = RoadGraph::build(&tiles);
    let switched_at = |switch_ratio: f64| {
        let mut f = Filter::new(&graph, FilterConfig { switch_ratio, ..FilterConfig::new(2.0, 4) });
        f.step(Motion::STILL, Some(&scores(&tiles, &[([0.0, 0.0], 1.0)])));
        let decoy = scores(&tiles, &[([0.0, 200.0], 1.0)]);
        (1..60).find(|_| f.step(Motion::STILL, Some(&decoy)).unwrap().xy[1] > 100.0)
    };
    let (densest, held) = (switched_at(1.0), switched_at(3.0));
    assert!(densest.is_some() && held.is_some(), "{densest:?} {held:?}");
    assert!(held.unwrap() > densest.unwrap(), "{densest:?} {held:?}");
}
