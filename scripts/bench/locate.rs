//! In-process timings for `scripts/bench-locate` (`cargo bench --bench locate`): the latency of
//! locating one scan, split into its stages, and what an index costs per tile.
//!
//! - read and pre-processing: the real KITTI 00 frames 0-2 with their SemanticKITTI labels
//!   (`../shared/data`), as `opal-train locate` reads them;
//! - descriptor: one scan at a time through the LiDAR branch, in the reference configuration
//!   (2048-D) and the small one (512-D), random weights (the time does not depend on them);
//! - search: synthetic 2048-D unit descriptors (the search's cost does not depend on where they
//!   came from) in an index of 10 k and one of 1 M tiles, written as `opal-train index` writes
//!   its float32 store and codes (in `target/bench-locate/`, removed afterwards): exact search
//!   over every float32 descriptor (10 k only: 1 M would hold 8 GB in memory) and the compact
//!   codes' candidates re-ranked from the store (`opal::index::search::compact_top_k`, what
//!   `locate` runs).
//!
//! Best and median of `BENCH_RUNS` runs (default 5 for the stages, 20 queries for the search).

use burn::prelude::*;
use opal::index::compact::{Coder, Codes, FIT_SAMPLE};
use opal::index::format::{write_part, IndexTile};
use opal::index::search::compact_top_k;
use opal::index::store::FloatStore;
use opal::net::model::OpalConfig;
use opal::net::retrieval::{scan_descriptors, top_k, Descriptors};
use opal::scan::lidar;
use opal::shards::ScanRecord;
use opal::util::rng::Rng;
use rayon::prelude::*;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[path = "measure.rs"]
mod measure;
use measure::{peak_rss_mib, stats};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const DIM: usize = 2048;
/// Rows generated, coded and written at a time.
const CHUNK: usize = 16384;

fn ms((best, median): (f64, f64)) -> String {
    format!("best {:8.2} ms, median {:8.2} ms", best * 1e3, median * 1e3)
}

/// Best and median of `runs` timings of `f`, in seconds.
fn time<T>(runs: usize, mut f: impl FnMut(usize) -> T) -> (f64, f64) {
    stats(
        (0..runs)
            .map(|r| {
                let t = Instant::now();
                std::hint::black_box(f(r));
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

/// Rows `start..start + n` of the synthetic database: seeded Gaussian vectors, normalised.
fn synthetic(start: usize, n: usize) -> Vec<f32> {
    (start..start + n)
        .into_par_iter()
        .flat_map_iter(|row| {
            let mut rng = Rng::derive(17, row as u64);
            let v: Vec<f32> = (0..DIM).map(|_| rng.normal() as f32).collect();
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.into_iter().map(move |x| x / norm)
        })
        .collect()
}

/// A synthetic index of `n` tiles in `dir`: its float32 store and its codes (`dims` axes).
fn build(dir: &Path, n: usize, dims: usize, device: &Device) -> (Coder, Codes, FloatStore, f64) {
    let t0 = Instant::now();
    let coder = Coder::fit(&synthetic(0, FIT_SAMPLE.min(n)), DIM, dims, 0, device);
    let mut codes = Codes { dims: coder.dims, codes: Vec::with_capacity(n * coder.dims) };
    let path = dir.join("descriptors.f32");
    let mut w = std::io::BufWriter::with_capacity(1 << 22, std::fs::File::create(&path).unwrap());
    for start in (0..n).step_by(CHUNK) {
        let d = synthetic(start, CHUNK.min(n - start));
        codes.codes.extend(coder.encode_tiles(&d, device));
        w.write_all(bytemuck::cast_slice(&d)).unwrap();
    }
    w.into_inner().unwrap().sync_all().unwrap();
    let store = FloatStore::open(&path, DIM, n).unwrap();
    (coder, codes, store, t0.elapsed().as_secs_f64())
}

fn main() {
    let runs: usize = std::env::var("BENCH_RUNS").ok().and_then(|v| v.parse().ok()).unwrap_or(5);
    let device = Device::flex();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let seq00 = root.join("../shared/data/real/kitti_odometry/seq00");
    println!("bench-locate: {} threads, {runs} runs", rayon::current_num_threads());

    // read and pre-processing of one scan
    let frame =
        |k: usize| (seq00.join(format!("velodyne/{:06}.bin", k % 3)), seq00.join(format!("labels/{:06}.label", k % 3)));
    let read = |k: usize| {
        let (bin, lab) = frame(k);
        let points = lidar::read_bin(&bin).unwrap();
        let labels = lidar::read_labels(&lab, points.len()).unwrap();
        (points, labels, lab)
    };
    let t_read = time(runs, read);
    let raw: Vec<_> = (0..3).map(read).collect();
    let pre = |k: usize| {
        let (points, labels, lab) = &raw[k % 3];
        let mut p = lidar::process(points, Some((labels, lab)), Default::default()).unwrap();
        p.sort_by_cell();
        ScanRecord::from_processed("00", k as i32, p, None, None)
    };
    let t_pre = time(runs, pre);
    let scans: Vec<ScanRecord> = (0..3).map(pre).collect();
    println!("scan: read (.bin + .label)        {}", ms(t_read));
    println!("scan: pre-processing              {}", ms(t_pre));
    for (name, cfg) in [("reference, 2048-D", OpalConfig::new()), ("small, 512-D", OpalConfig::small())] {
        let model = cfg.init(&device).unwrap().valid();
        scan_descriptors(&model, &scans[..1], 0, &device); // warm-up
        let t = time(runs, |k| scan_descriptors(&model, &scans[k % 3..k % 3 + 1], 0, &device));
        println!("scan: descriptor ({name:17}) {}", ms(t));
    }
    println!("peak RSS {:.0} MiB", peak_rss_mib());

    // search
    let dir = root.join("target/bench-locate");
    let queries = synthetic(usize::MAX / 2, 20);
    let queries = Descriptors { dim: DIM, values: queries };
    let q_runs = queries.len();
    for n in [10_000, 1_000_000] {
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let (coder, codes, store, built) = build(&dir, n, opal::index::COMPACT_DIMS, &device);
        println!("index of {n} tiles ({DIM}-D, {} axes): built in {built:.1} s", coder.dims);
        if n <= 10_000 {
            let all = Descriptors { dim: DIM, values: store.all().unwrap() };
            let t =
                time(q_runs, |q| top_k(&Descriptors { dim: DIM, values: queries.row(q).to_vec() }, &all, 5, &device));
            println!("  search: exact, one query         {}", ms(t));
        }
        for cand in [100, 25] {
            let t = time(q_runs, |q| compact_top_k(&coder, &codes, &store, queries.row(q), 5, cand).unwrap());
            println!("  search: compact, {cand:3} candidates {}", ms(t));
        }
        let t = time(q_runs, |q| codes.candidates(&coder.encode_query(queries.row(q)), 100));
        println!("    of which the codes' scan       {}", ms(t));
        println!(
            "  bytes per tile: codes {} (in memory), float32 store {}, peak RSS {:.0} MiB",
            coder.dims,
            DIM * 4,
            peak_rss_mib()
        );
    }
    // bytes per tile on disk: a real part of 4096 synthetic tiles, the store, the codes
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let n = opal::index::format::PART_TILES;
    let tiles: Vec<IndexTile> = (0..n)
        .map(|k| IndexTile {
            tile_id: k as u64 * 7919,
            db: 0,
            seq: "00".into(),
            frame: -1,
            lat: 49.0 + k as f64 * 1e-5,
            lon: 8.4,
            east: k as f64,
            north: 0.0,
        })
        .collect();
    let part = dir.join("descriptors-00000.parquet");
    let e = write_part(&part, &tiles, &["db".to_string()], synthetic(0, n), DIM, "bench").unwrap();
    let part_b = e.bytes as f64 / n as f64;
    let store_b = (DIM * 4) as f64;
    let codes_b = opal::index::COMPACT_DIMS as f64;
    // in memory while locating: the codes and the positions (an IndexTile and its seq)
    let memory_b = codes_b + (std::mem::size_of::<IndexTile>() + 2) as f64;
    let disk_b = part_b + store_b + codes_b;
    println!(
        "bytes per tile ({DIM}-D): descriptor part {part_b:.0}, float32 store {store_b:.0}, codes {codes_b:.0}; \
         on disk {disk_b:.0}, in memory while locating {memory_b:.0}"
    );
    for (what, tiles) in [("a city (1 M tiles)", 1e6), ("a region (10 M tiles)", 1e7), ("a country (100 M tiles)", 1e8)]
    {
        println!("  {what:24} disk {:8.1} GB, memory {:7.2} GB", disk_b * tiles / 1e9, memory_b * tiles / 1e9);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
