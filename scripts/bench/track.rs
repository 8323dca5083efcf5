//! In-process timings for `scripts/bench-track` (`cargo bench --bench track`): what tracking a
//! drive costs per frame beside the descriptor and the search.
//!
//! - the filter: 2000 particles on the road graph of a synthetic street grid (1 m road tiles, a
//!   street every 100 m both ways) the size of the Vaduz road database (about 5 k tiles) and of
//!   a 1 M-tile city; a 200-frame drive 4 m a frame, turning at junctions, each frame weighing
//!   the particles by 200 scored tiles (the 200 nearest the truth, with noise, and every fifth
//!   frame a wrong peak as high elsewhere). The cost per frame depends on the particles and the
//!   tiles scored, not on the index's size; the graph is built once per drive.
//! - the odometry from the scans: the real KITTI 00 frames 0-5 (`../shared/data`), each
//!   prepared and registered to the one before.
//!
//! Best and median per frame over `BENCH_RUNS` drives (default 3).

use opal::track::filter::{Filter, FilterConfig};
use opal::track::graph::RoadGraph;
use opal::track::icp::{Odometer, Prepared};
use opal::track::motion::{Motion, Planar};
use opal::util::rng::Rng;
use std::path::PathBuf;
use std::time::Instant;

#[path = "measure.rs"]
mod measure;
use measure::{peak_rss_mib, stats};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Road tiles of a grid of `streets` x `streets` streets 100 m apart, 1 m apart along them.
fn grid(streets: usize) -> Vec<[f64; 2]> {
    let len = 100 * (streets - 1);
    let mut xy = Vec::with_capacity(2 * streets * (len + 1));
    for s in 0..streets {
        let c = 100.0 * s as f64;
        xy.extend((0..=len).map(|k| [k as f64, c]));
        xy.extend((0..=len).map(|k| [c, k as f64]));
    }
    xy
}

/// A drive of `frames` 4 m steps over the grid from (0, 0): east, turning left or right at
/// every third junction.
fn drive(frames: usize, span: f64) -> Vec<Planar> {
    let (mut p, mut rng) = (Planar { x: 0.0, y: 0.0, yaw: 0.0 }, Rng::new(3));
    let mut out = vec![p];
    for i in 1..frames {
        let (dx, dy) = (p.yaw.cos().round(), p.yaw.sin().round());
        let (nx, ny) = (p.x + 4.0 * dx, p.y + 4.0 * dy);
        if (!(0.0..=span).contains(&nx) || !(0.0..=span).contains(&ny))
            || (i.is_multiple_of(75) && nx % 100.0 == 0.0 && ny % 100.0 == 0.0)
        {
            p.yaw += if rng.unit() < 0.5 { std::f64::consts::FRAC_PI_2 } else { -std::f64::consts::FRAC_PI_2 };
            let (dx, dy) = (p.yaw.cos().round(), p.yaw.sin().round());
            if !(0.0..=span).contains(&(p.x + 4.0 * dx)) || !(0.0..=span).contains(&(p.y + 4.0 * dy)) {
                p.yaw += std::f64::consts::PI;
            }
        } else {
            (p.x, p.y) = (nx, ny);
        }
        out.push(p);
    }
    out
}

/// The frame's 200 scored tiles: the nearest the truth (found through the graph's grid), and
/// on every fifth frame as many around a wrong place.
fn scores(graph: &RoadGraph, row_of_node: &[usize], truth: Planar, frame: usize, rng: &mut Rng) -> Vec<(usize, f32)> {
    let mut peaks = vec![[truth.x, truth.y]];
    if frame.is_multiple_of(5) {
        peaks.push([truth.x + 300.0, truth.y]);
    }
    let mut top = Vec::with_capacity(200);
    for p in &peaks {
        for dx in -50..50 {
            if let Some((n, d)) = graph.nearest([p[0] + dx as f64, p[1]], 1.5) {
                let s = 1.0 - d / 100.0 - (dx as f64).abs() / 100.0 + 0.02 * rng.normal();
                top.push((row_of_node[n as usize], s as f32));
            }
        }
    }
    top.sort_by(|a, b| b.1.total_cmp(&a.1));
    top.truncate(200);
    top
}

/// The filter along a drive over `streets` x `streets` blocks; with `unmeasured`, the distances
/// of frames 20-89 are stand-ins the odometry could not measure (broad noise: the belief spreads
/// over more nodes, as on a stretch the scan registration is blind to).
fn bench_filter(streets: usize, runs: usize, unmeasured: bool) {
    let tiles = grid(streets);
    let t0 = Instant::now();
    let graph = RoadGraph::build(&tiles);
    let build = t0.elapsed().as_secs_f64();
    let truth = drive(200, 100.0 * (streets - 1) as f64);
    let mut row_of_node = vec![0; graph.len()];
    for (row, &n) in graph.node_of_row.iter().enumerate().rev() {
        row_of_node[n as usize] = row;
    }
    let mut rng = Rng::new(5);
    let frames: Vec<Vec<(usize, f32)>> =
        truth.iter().enumerate().map(|(i, p)| scores(&graph, &row_of_node, *p, i, &mut rng)).collect();
    let mut per_frame = Vec::new();
    for run in 0..runs {
        let mut f = Filter::new(&graph, FilterConfig::new(0.05, run as u64));
        for (i, top) in frames.iter().enumerate() {
            let mut m = if i == 0 { Motion::STILL } else { Motion::between(truth[i - 1], truth[i]) };
            if unmeasured && (20..90).contains(&i) {
                m.unmeasured_sd = Some(0.5 * m.metres.abs());
            }
            let t = Instant::now();
            std::hint::black_box(f.step(m, Some(top)));
            per_frame.push(t.elapsed().as_secs_f64());
        }
    }
    let (best, median) = stats(per_frame);
    println!(
        "filter, {:>9} tiles ({} nodes){}: graph built in {:7.1} ms; per frame best {:6.3} ms, median {:6.3} ms; peak {:.0} MiB",
        tiles.len(),
        graph.len(),
        if unmeasured { ", a third of the steps unmeasured" } else { "" },
        build * 1e3,
        best * 1e3,
        median * 1e3,
        peak_rss_mib()
    );
}

fn main() {
    let runs: usize = std::env::var("BENCH_RUNS").ok().and_then(|v| v.parse().ok()).unwrap_or(3);
    println!("bench-track: {} threads, {runs} runs", rayon::current_num_threads());
    // about the Vaduz road database (5142 tiles: 6012) and a 1 M-tile city (994 k)
    for unmeasured in [false, true] {
        bench_filter(6, runs, unmeasured);
        bench_filter(71, runs, unmeasured);
    }
    let seq00 = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real/kitti_odometry/seq00/velodyne");
    let scans: Vec<Vec<[f32; 4]>> =
        (0..6).map(|f| opal::scan::lidar::read_bin(&seq00.join(format!("{f:06}.bin"))).unwrap()).collect();
    let (mut prep, mut reg) = (Vec::new(), Vec::new());
    for _ in 0..runs {
        let t = Instant::now();
        let mut last = Prepared::new(&scans[0]);
        prep.push(t.elapsed().as_secs_f64());
        let mut odometer = Odometer::default();
        for s in &scans[1..] {
            let t = Instant::now();
            let next = Prepared::new(s);
            prep.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            std::hint::black_box(odometer.next(&next, &last));
            reg.push(t.elapsed().as_secs_f64());
            last = next;
        }
    }
    let ((pb, pm), (rb, rm)) = (stats(prep), stats(reg));
    println!(
        "scan odometry (KITTI 00 frames 0-5): preparing a scan best {:.1} ms, median {:.1} ms; registering best {:.1} ms, median {:.1} ms",
        pb * 1e3,
        pm * 1e3,
        rb * 1e3,
        rm * 1e3
    );
}
