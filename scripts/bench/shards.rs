//! In-process timings for `scripts/bench-shards` (`cargo bench --bench shards`): LiDAR
//! pre-processing, the full shard build, building visibility masks, sizes on disk, read-back of
//! training pairs, and the scan layout comparison (8 stored features vs x, y, z + label).
//!
//! Needs `../shared/data` beside the checkout (the 7 real KITTI seq 00 scans).

use arrow_array::builder::{Float32Builder, ListBuilder, UInt8Builder};
use arrow_array::{ArrayRef, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use opal::shards::ShardKind;
use opal::shards::{self, Labels, ShardSet};
use opal::tiledb::build::{build, Job, Tiles};
use opal::tiledb::Kind;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

#[path = "kitti00.rs"]
mod kitti00;

/// The allocator of `opal-build` and `opal-train`.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[0], v[v.len() / 2])
}

const FRAMES: [&str; 7] = ["000000", "000001", "000002", "000003", "000004", "000005", "000015"];

fn main() {
    let root = kitti00::root();
    let tmp = std::env::temp_dir().join(format!("opal-bench-shards-{}", std::process::id()));
    let seq = kitti00::link_scans(&tmp, &FRAMES);
    // (1) pre-processing alone, the work the reference loader's timing covers: read .bin and
    // .label, filter, polar coordinates, grid indices, features, learning-map labels, mask
    // (frames 0-2, the ones with labels)
    let labels = root.join("../shared/data/real/kitti_odometry/seq00/labels");
    let labelled = &FRAMES[..3];
    let pre_process = |f: &str| {
        let pts = opal::scan::lidar::read_bin(&seq.join(format!("{f}.bin"))).unwrap();
        let lab = labels.join(format!("{f}.label"));
        let raw = opal::scan::lidar::read_labels(&lab, pts.len()).unwrap();
        let p = opal::scan::lidar::process(&pts, Some((&raw, &lab)), Default::default()).unwrap();
        assert!(p.kept.len() > 100_000);
        p
    };
    let mut pre = Vec::new();
    for _ in 0..40 {
        for f in labelled {
            let t = Instant::now();
            std::hint::black_box(pre_process(f));
            pre.push(t.elapsed().as_secs_f64());
        }
    }
    let (a, b) = stats(pre);
    println!(
        "pre-processing per scan (read .bin + .label, filter, polar, grid, features, labels, mask), one thread: min {:.2} ms, median {:.2} ms ({:.0}x the reference numpy loader's 24 ms median)",
        a * 1e3,
        b * 1e3,
        24e-3 / b
    );
    // the same with both cores, as the shard build runs it: 12 batches of 60 scans (the machine
    // is shared and noisy; the best batch shows what it can do)
    let mut batches = Vec::new();
    for _ in 0..12 {
        let t = Instant::now();
        (0..60).into_par_iter().for_each(|i| {
            std::hint::black_box(pre_process(labelled[i % 3]));
        });
        batches.push(t.elapsed().as_secs_f64() / 60.0);
    }
    let (a, b) = stats(batches);
    println!(
        "the same on {} threads (rayon, as the shard build): min {:.2} ms, median {:.2} ms per scan ({:.0} scans/s; {:.0}x / {:.0}x the reference)",
        rayon::current_num_threads(),
        a * 1e3,
        b * 1e3,
        1.0 / b,
        24e-3 / a,
        24e-3 / b
    );
    // a training database along KITTI 00 for the tile shards and the pairs
    let db = kitti00::train_db(&tmp);
    // (2) the full build: 7 scans (read + compute + sort + write) and 4541 tiles (masks + write)
    let src = kitti00::scan_source(&tmp);
    let job = |out: &Path, dbs: Vec<PathBuf>, scans: Vec<shards::ScanSource>| shards::Job {
        out: out.into(),
        tile_dbs: dbs,
        inputs: Vec::new(),
        scans,
        layout: Some(shards::Layout::Kitti),
        labels: Labels::None,
        options: Default::default(),
        frames_per_shard: shards::FRAMES_PER_SHARD,
        abort_after: None,
        tiles_per_shard: shards::TILES_PER_SHARD,
    };
    let tiny_db = tmp.join("tiny");
    std::fs::write(tmp.join("one.csv"), "lat,lon\n48.98255010289003,8.390375842073404\n").unwrap();
    build(&Job {
        osm: root.join("samples/osm/ira_kitti_00.osm"),
        kind: Kind::Db,
        tiles: Tiles::At(opal::geo::positions::read_csv(&tmp.join("one.csv"), "00", false).unwrap()),
        origin: None,
        region: None,
        areas: Default::default(),
        out: tiny_db.clone(),
        inputs: Vec::new(),
        command_line: "bench".into(),
        abort_after_parts: None,
    })
    .unwrap();
    // 112 frames (the 7 scans, each under 16 frame numbers): the per-scan cost of the scan shards
    let many = tmp.join("many");
    let velodyne = many.join("kitti/sequences/00/velodyne");
    std::fs::create_dir_all(&velodyne).unwrap();
    let frames = 16 * FRAMES.len();
    for i in 0..frames {
        std::os::unix::fs::symlink(
            seq.join(format!("{}.bin", FRAMES[i % FRAMES.len()])),
            velodyne.join(format!("{i:06}.bin")),
        )
        .unwrap();
    }
    let many_src = kitti00::scan_source(&many);
    let mut scan_runs = Vec::new();
    for r in 0..3 {
        let out = tmp.join(format!("scans{r}"));
        let t = Instant::now();
        shards::build(&job(&out, vec![tiny_db.clone()], vec![many_src.clone()])).unwrap();
        scan_runs.push(t.elapsed().as_secs_f64() / frames as f64);
    }
    let (a, b) = stats(scan_runs);
    println!(
        "scan shards of {frames} frames (read + compute + sort by cell + write, {} threads, incl. the sampling table): min {:.2} ms, median {:.2} ms per scan ({:.0} scans/s)",
        rayon::current_num_threads(),
        a * 1e3,
        b * 1e3,
        1.0 / a
    );
    let out = tmp.join("full");
    let t = Instant::now();
    shards::build(&job(&out, vec![db.clone()], vec![src.clone()])).unwrap();
    let full = t.elapsed().as_secs_f64();
    let m = shards::read_manifest(&out).unwrap();
    let scan_bytes: u64 = m.shards.iter().filter(|s| s.kind == ShardKind::Scan).map(|s| s.bytes).sum();
    let tile_bytes: u64 = m.shards.iter().filter(|s| s.kind == ShardKind::Tile).map(|s| s.bytes).sum();
    let table = m.shards.iter().find(|s| s.kind == ShardKind::Table).unwrap().bytes;
    println!(
        "full set: 7 scans + 4541 tiles in {full:.2} s; {:.2} MB per scan, {:.0} B per tile, sampling table {:.1} MB",
        scan_bytes as f64 / 7e6,
        tile_bytes as f64 / 4541.0,
        table as f64 / 1e6
    );
    // (3) building masks alone
    let tdb = opal::tiledb::TileDb::open(&db).unwrap();
    let tiles = tdb.read_range(0..1000).unwrap();
    let t = Instant::now();
    let n: usize = tiles.iter().map(|t| opal::map::polar::first_invisible_ring(&t.raster)[0] as usize).sum();
    let dt = t.elapsed().as_secs_f64();
    println!("building visibility, one thread: {:.0} tiles/s (KITTI 00 roads-only tiles; checksum {n})", 1000.0 / dt);
    let vaduz = opal::util::output::read_rgb_png(
        &root.join("../shared/data/opal-reference/fixtures/kitti00_testdb_4000_tile.png"),
    )
    .unwrap()
    .2;
    let plane = 200 * 200;
    let chw: Vec<u8> = (0..3).flat_map(|c| vaduz.iter().skip(c).step_by(3).copied().collect::<Vec<_>>()).collect();
    assert_eq!(chw.len(), 3 * plane);
    let t = Instant::now();
    for _ in 0..200 {
        std::hint::black_box(opal::map::polar::first_invisible_ring(&chw));
    }
    println!("building visibility of a tile with buildings (fixture kitti00_testdb_4000, 844 outline pixels): {:.2} ms per tile", t.elapsed().as_secs_f64() / 200.0 * 1e3);
    // (5) read-back of training pairs
    let set = ShardSet::open(&out).unwrap();
    let (mut reads, mut scans, mut tiles) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..5 {
        for f in [0, 1, 2, 3, 4, 5, 15] {
            let t = Instant::now();
            let s = set.scan("00", f).unwrap();
            let ts = t.elapsed().as_secs_f64();
            let (r, _) = set.train_tile("kitti00_train", "00", f).unwrap();
            reads.push(t.elapsed().as_secs_f64());
            scans.push(ts);
            tiles.push(t.elapsed().as_secs_f64() - ts);
            assert!(!s.cells.is_empty() && r.len() == 120_000);
        }
    }
    let ((a, b), (c, d), (e, f)) = (stats(reads), stats(scans), stats(tiles));
    println!(
        "read one training pair: min {:.2} ms, median {:.2} ms ({:.0} pairs/s); scan {:.2} / {:.2} ms, tile {:.2} / {:.2} ms",
        a * 1e3, b * 1e3, 1.0 / b, c * 1e3, d * 1e3, e * 1e3, f * 1e3
    );
    // (6) the alternative layout: x, y, z and label per kept point, features recomputed at read
    let item = |t: DataType| Arc::new(Field::new("item", t, false));
    let schema = Arc::new(Schema::new(vec![
        Field::new("xyz", DataType::List(item(DataType::Float32)), false),
        Field::new("labels", DataType::List(item(DataType::UInt8)), false),
    ]));
    let alt = tmp.join("xyz.parquet");
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(parquet::basic::Compression::ZSTD(parquet::basic::ZstdLevel::try_new(1).unwrap()))
        .set_dictionary_enabled(false)
        .set_statistics_enabled(parquet::file::properties::EnabledStatistics::None)
        .set_max_row_group_row_count(Some(1))
        .build();
    let mut w = parquet::arrow::ArrowWriter::try_new(std::fs::File::create(&alt).unwrap(), schema.clone(), Some(props))
        .unwrap();
    for f in FRAMES {
        let pts = opal::scan::lidar::read_bin(&seq.join(format!("{f}.bin"))).unwrap();
        let p = opal::scan::lidar::process(&pts, None, Default::default()).unwrap();
        let mut xyz = ListBuilder::new(Float32Builder::new()).with_field(Field::new("item", DataType::Float32, false));
        let mut lab = ListBuilder::new(UInt8Builder::new()).with_field(Field::new("item", DataType::UInt8, false));
        for &k in &p.kept {
            xyz.values().append_slice(&pts[k as usize][..3]);
        }
        xyz.append(true);
        lab.values().append_slice(&p.labels);
        lab.append(true);
        let cols: Vec<ArrayRef> = vec![Arc::new(xyz.finish()), Arc::new(lab.finish())];
        w.write(&RecordBatch::try_new(schema.clone(), cols).unwrap()).unwrap();
    }
    w.close().unwrap();
    let alt_bytes = std::fs::metadata(&alt).unwrap().len();
    let mut alt_reads = Vec::new();
    for _ in 0..3 {
        for g in 0..FRAMES.len() {
            let t = Instant::now();
            let b = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
                std::fs::File::open(&alt).unwrap(),
            )
            .unwrap()
            .with_row_groups(vec![g])
            .build()
            .unwrap()
            .next()
            .unwrap()
            .unwrap();
            let xyz = b.column(0).as_any().downcast_ref::<arrow_array::ListArray>().unwrap().value(0);
            let v = xyz.as_any().downcast_ref::<arrow_array::Float32Array>().unwrap().values();
            let pts: Vec<[f32; 4]> = v.chunks_exact(3).map(|c| [c[0], c[1], c[2], 0.0]).collect();
            let p = opal::scan::lidar::process(&pts, None, Default::default()).unwrap();
            alt_reads.push(t.elapsed().as_secs_f64());
            std::hint::black_box(p);
        }
    }
    let (a, b) = stats(alt_reads);
    println!(
        "layout x,y,z + label: {:.2} MB per scan ({:.1}x smaller than 8 features + cell + label), read + recompute {:.2} ms min / {:.2} ms median per scan",
        alt_bytes as f64 / 7e6,
        scan_bytes as f64 / alt_bytes as f64,
        a * 1e3,
        b * 1e3
    );
    let _ = std::fs::remove_dir_all(&tmp);
}
