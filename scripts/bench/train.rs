//! In-process timings for `scripts/bench-train` and `scripts/gpu-check` (`cargo bench --bench
//! train -- MODE`): one training step (both branches forward + circle loss + backward + AdamW)
//! and the descriptor time per scan and per tile, on the real KITTI 00 scans of `../shared/data`
//! (4 of them, repeated for larger batches).
//!
//! MODE: `step-CONFIG-B` (a training step of batch B), `desc-CONFIG` or `desc-CONFIG-B`
//! (descriptors in batches of B, 1 by default), CONFIG `ref` (the reference configuration) or
//! `small`. `OPAL_DEVICE=wgpu` or `cuda` (a build with that feature) runs them on that
//! device. Each mode ends with the process's peak resident memory and, where the backend
//! reports it, the memory its allocator holds on the device; run one mode per process.

use burn::optim::{AdamWConfig, GradientsParams};
use burn::prelude::*;
use opal::net::augment::Pair;
use opal::net::batch::scan_inputs;
use opal::net::batch::PolarResampler;
use opal::net::model::OpalConfig;
use opal::shards::{self, Labels, ShardSet};
use std::time::Instant;

#[path = "../../src/bin/common/alloc.rs"]
mod alloc;

#[path = "kitti00.rs"]
mod kitti00;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const FRAMES: [&str; 4] = ["000000", "000001", "000002", "000003"];

fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let kb = status.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| l.split_whitespace().nth(1)?.parse().ok());
    kb.unwrap_or(0.0) / 1024.0
}

/// A shard set of 4 real scans (no labels) and their training tiles, in a temporary folder.
fn pairs() -> Vec<Pair> {
    let tmp = std::env::temp_dir().join(format!("opal-bench-train-{}", std::process::id()));
    kitti00::link_scans(&tmp, &FRAMES);
    let (db, src) = (kitti00::train_db(&tmp), kitti00::scan_source(&tmp));
    let out = tmp.join("shards");
    shards::build(&shards::Job {
        out: out.clone(),
        tile_dbs: vec![db],
        inputs: Vec::new(),
        scans: vec![src],
        layout: Some(shards::Layout::Kitti),
        labels: Labels::None,
        options: Default::default(),
        frames_per_shard: shards::FRAMES_PER_SHARD,
        abort_after: None,
        tiles_per_shard: shards::TILES_PER_SHARD,
    })
    .unwrap();
    let set = ShardSet::open(&out).unwrap();
    let pairs = (0..FRAMES.len() as i32)
        .map(|f| {
            let scan = set.scan("00", f).unwrap();
            let (raster, rings) = set.train_tile("kitti00_train", "00", f).unwrap();
            Pair { scan, raster, first_ring: rings }
        })
        .collect();
    let _ = std::fs::remove_dir_all(&tmp);
    pairs
}

/// What the device's allocator holds after the work (None where the backend does not say).
fn device_mib(device: &Device) -> Option<f64> {
    device.memory_pool_usage().map(|u| u.bytes_reserved as f64 / (1u64 << 20) as f64)
}

/// `n` pairs, the 4 real ones over and over.
fn cycled(pairs: &[Pair], n: usize) -> Vec<Pair> {
    pairs.iter().cycle().take(n).cloned().collect()
}

fn step(cfg: &OpalConfig, pairs: &[Pair], batch: usize, steps: usize, plain: &Device) -> Vec<f64> {
    let device = plain.clone().autodiff();
    device.seed(1);
    let mut model = cfg.init(&device).unwrap();
    let mut opt = AdamWConfig::new().with_epsilon(1e-8).with_weight_decay(0.01).init();
    let sampler = PolarResampler::new(model.grid(), &device);
    let loss_cfg = opal::net::loss::CircleLossConfig::new();
    let batch = &cycled(pairs, batch);
    let scans: Vec<_> = batch.iter().map(|p| p.scan.clone()).collect();
    let rasters: Vec<Vec<u8>> = batch.iter().map(|p| p.raster.clone()).collect();
    let rings: Vec<[u16; 360]> = batch.iter().map(|p| p.first_ring).collect();
    let mut times = Vec::new();
    for s in 0..steps {
        let t = Instant::now();
        let osm = model.map_descriptors(&sampler, &rasters, &rings);
        let pc = model.lidar_descriptors(&scan_inputs(&scans), s as u64, &device);
        let loss = loss_cfg.forward(osm, pc);
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = opt.step(1e-3, model, grads);
        device.sync().expect("the device ran the step");
        times.push(t.elapsed().as_secs_f64());
    }
    times
}

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[0], v[v.len() / 2])
}

fn main() {
    alloc::purge(alloc::Purge::Never);
    let mode = std::env::args().skip(1).find(|a| !a.starts_with('-')).unwrap_or_else(|| "step-small-2".into());
    let pairs = pairs();
    let (device, on) = opal::net::device::device_from_env().unwrap();
    let (cfg, name) =
        if mode.contains("ref") { (OpalConfig::new(), "reference") } else { (OpalConfig::small(), "small") };
    let batch = mode.rsplit('-').next().and_then(|b| b.parse::<usize>().ok());
    let memory = |device: &Device| {
        let dev = device_mib(device).map_or(String::new(), |m| format!(", {m:.0} MiB held on the device"));
        format!("peak RSS {:.0} MiB{dev}", peak_rss_mib())
    };
    if mode.starts_with("step-") {
        let b = batch.expect("step-CONFIG-B");
        let steps = if name == "small" { 6 } else { 3 };
        let t = step(&cfg, &pairs, b, steps, &device);
        // the first step also allocates the optimiser state
        let (min, med) = stats(t[1..].to_vec());
        println!(
            "training step, {name} configuration, batch {b}, {on}: min {min:.3} s, median {med:.3} s (first {:.2} s); {}",
            t[0],
            memory(&device)
        );
    } else {
        let b = batch.unwrap_or(1);
        let model = cfg.init(&device).unwrap().valid();
        let sampler = PolarResampler::new(model.grid(), &device);
        let batch = cycled(&pairs, b);
        let scans: Vec<_> = batch.iter().map(|p| p.scan.clone()).collect();
        let rasters: Vec<Vec<u8>> = batch.iter().map(|p| p.raster.clone()).collect();
        let rings: Vec<[u16; 360]> = batch.iter().map(|p| p.first_ring).collect();
        let (mut scan_t, mut tile_t) = (Vec::new(), Vec::new());
        // the first round warms up (kernel compilation on a GPU); each time is per item
        for round in 0..4 {
            let t = Instant::now();
            let d = model.lidar_descriptors(&scan_inputs(&scans), 0, &device);
            let _: Vec<f32> = d.into_data().try_into_vec().unwrap();
            let scan = t.elapsed().as_secs_f64() / b as f64;
            let t = Instant::now();
            let d = model.map_descriptors(&sampler, &rasters, &rings);
            let _: Vec<f32> = d.into_data().try_into_vec().unwrap();
            let tile = t.elapsed().as_secs_f64() / b as f64;
            if round > 0 {
                scan_t.push(scan);
                tile_t.push(tile);
            }
        }
        let (s, sm) = stats(scan_t);
        let (t, tm) = stats(tile_t);
        println!(
            "descriptors, {name} configuration, batch {b}, {on}: per scan min {:.2} ms / median {:.2} ms, per tile min \
             {:.2} ms / median {:.2} ms; {}",
            s * 1e3,
            sm * 1e3,
            t * 1e3,
            tm * 1e3,
            memory(&device)
        );
    }
}
