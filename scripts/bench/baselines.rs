//! In-process timings for `scripts/bench-baselines` (`cargo bench --bench baselines`): the
//! baselines' descriptors per scan and per tile, and a KITTI-00-sized retrieval (4541 queries
//! against 8836 tiles, about KITTI 00's 4541 scans and its road database) for each baseline.
//!
//! Scans: the real KITTI 00 frames 0-2 with their SemanticKITTI labels (`../shared/data`).
//! Tiles and queries: crops of the Karlsruhe sample's class mosaic and its footprints' rays at
//! places with buildings in view (the queries' descriptors turned by a random whole number of
//! bins): real building
//! geometry, so the candidates and the shifts that qualify are those of a real map. The cost
//! does not depend on where the descriptors came from, only on how many see buildings (a
//! descriptor without any is skipped), so all of them do here.

use opal::baseline::{rank, Baseline, BaselineConfig};
use opal::map::mapdata::MapData;
use opal::map::mosaic::{Mosaic, Region};
use opal::map::polar::first_invisible_ring;
use opal::net::retrieval::Descriptors;
use opal::shards::ScanRecord;
use opal::util::progress::Progress;
use opal::util::rng::Rng;
use std::path::PathBuf;
use std::time::Instant;

/// The allocator of `opal-train`.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const TILES: usize = 8836;
const QUERIES: usize = 4541;

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[0], v[v.len() / 2])
}

/// Best and median of `runs` timings of `f`, in seconds.
fn time<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, f64) {
    stats(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                std::hint::black_box(f());
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A real labelled KITTI 00 frame (0-2) as the shards store it, from its `.bin` and `.label`.
fn scan(f: i32) -> ScanRecord {
    let dir = root().join("../shared/data/real/kitti_odometry/seq00");
    let bin = dir.join(format!("velodyne/{f:06}.bin"));
    let lab = dir.join(format!("labels/{f:06}.label"));
    let pts = opal::scan::lidar::read_bin(&bin).unwrap();
    let raw = opal::scan::lidar::read_labels(&lab, pts.len()).unwrap();
    let p = opal::scan::lidar::process(&pts, Some((&raw, &lab)), Default::default()).unwrap();
    ScanRecord { cells: Vec::new(), ..ScanRecord::from_processed("00", f, p, None, None) }
}

fn main() {
    let runs: usize = std::env::var("BENCH_RUNS").ok().and_then(|v| v.parse().ok()).unwrap_or(3);
    let cfg = BaselineConfig::default();
    let threads = rayon::current_num_threads();

    // (1) descriptors per scan (one thread): from the stored points, and from the raw files
    // (read .bin + .label, pre-process as the shard step does, describe)
    let scans: Vec<ScanRecord> = (0..3).map(scan).collect();
    for (method, what) in [(Baseline::Building1, "Building"), (Baseline::ScanContext, "Scan Context")] {
        let (mut stored, mut raw) = (Vec::new(), Vec::new());
        for _ in 0..20 {
            for (f, s) in scans.iter().enumerate() {
                let t0 = Instant::now();
                std::hint::black_box(cfg.scan(method, s));
                stored.push(t0.elapsed().as_secs_f64());
                let t0 = Instant::now();
                std::hint::black_box(cfg.scan(method, &scan(f as i32)));
                raw.push(t0.elapsed().as_secs_f64());
            }
        }
        let ((a, b), (c, d)) = (stats(stored), stats(raw));
        println!(
            "{what} descriptor per scan ({} labelled frames): from the stored points min {:.3} ms, median {:.3} ms; \
             from the raw .bin + .label min {:.1} ms, median {:.1} ms",
            scans.len(),
            a * 1e3,
            b * 1e3,
            c * 1e3,
            d * 1e3
        );
    }

    // (2) tiles: crops of the Karlsruhe mosaic; descriptors per tile (one thread)
    let osm = opal::map::osm::read(&root().join("samples/osm/ira_2011_09_26_drive_0005_sync.osm.pbf")).unwrap();
    let proj = opal::geo::projection::Projection::new(49.0113, 8.4231);
    let region = Region::new(-400.0, -400.0, 400.0, 400.0).unwrap();
    let map = MapData::build(&osm, &proj, region.rect(), Default::default()).unwrap();
    let mosaic = Mosaic::render(&map, &region, &Progress::hidden());
    // tile centres on a 2.5 m grid with a building outline within 50 m: alternately a database
    // tile and a query, evenly spaced over them
    let px = opal::consts::TILE_PX;
    let with_buildings: Vec<[f64; 2]> = (0..277 * 277)
        .map(|k| [-345.0 + 2.5 * (k % 277) as f64, -345.0 + 2.5 * (k / 277) as f64])
        .filter(|&c| {
            let crop = mosaic.crop(c);
            let outline = &crop.raster[px * px..2 * px * px];
            let near = |i: usize| ((i / px) as f64 - 100.0).hypot((i % px) as f64 - 100.0) < 100.0;
            outline.iter().enumerate().any(|(i, &v)| v == opal::map::classes::Class::BUILDING_OUTLINE.index && near(i))
        })
        .collect();
    let half = with_buildings.len() / 2;
    assert!(half >= TILES, "{} places with buildings", with_buildings.len());
    let pick =
        |n: usize, odd: usize| -> Vec<[f64; 2]> { (0..n).map(|i| with_buildings[2 * (i * half / n) + odd]).collect() };
    let footprints = opal::map::footprints::Footprints::of(&map);
    let record = |k: usize, centre: [f64; 2]| {
        let crop = mosaic.crop(centre);
        let first = first_invisible_ring(&crop.raster);
        let building_rays = footprints.rays(centre);
        opal::shards::TileRecord {
            tile_id: k as u64,
            seq: String::new(),
            frame: -1,
            lat: 0.0,
            lon: 0.0,
            east_north: centre,
            raster: crop.raster,
            vis_first_ring: first,
            building_rays,
        }
    };
    let t0 = Instant::now();
    let tiles: Vec<opal::shards::TileRecord> =
        pick(TILES, 0).into_iter().enumerate().map(|(k, c)| record(k, c)).collect();
    let crop_ring = t0.elapsed().as_secs_f64() / tiles.len() as f64;
    for (method, what) in [(Baseline::Building1, "Building"), (Baseline::ScanContext, "Scan Context")] {
        let mut t = Vec::new();
        for tile in tiles.iter().step_by(37) {
            let t0 = Instant::now();
            std::hint::black_box(cfg.tile(method, tile));
            t.push(t0.elapsed().as_secs_f64());
        }
        let (a, b) = stats(t);
        println!(
            "{what} descriptor per tile (from what the shards store): min {:.3} ms, median {:.3} ms",
            a * 1e3,
            b * 1e3
        );
    }
    println!(
        "a tile's crop, first-building ring and building rays (what the database and shard steps store), mean {:.3} ms",
        crop_ring * 1e3
    );
    let (a, b) = time(runs, || tiles.iter().step_by(7).map(|t| footprints.rays(t.east_north)).collect::<Vec<_>>());
    let cast = tiles.iter().step_by(7).count() as f64;
    println!(
        "a tile's building rays cast from the {} footprint edges: min {:.3} ms, median {:.3} ms",
        footprints.len(),
        a * 1e3 / cast,
        b * 1e3 / cast
    );

    // (3) retrieval of 4541 queries against 8836 tiles, on all cores
    let mut rng = Rng::new(13);
    let query_tiles: Vec<opal::shards::TileRecord> =
        pick(QUERIES, 1).into_iter().enumerate().map(|(k, c)| record(k, c)).collect();
    for method in Baseline::ALL {
        let db = cfg.tiles(method, &tiles);
        let mut q = cfg.tiles(method, &query_tiles);
        // turn each query: whole bins (Building) or whole sectors (Scan Context, per ring)
        let sc = matches!(method, Baseline::ScanContext | Baseline::ScanContextBinary);
        let width = if sc { cfg.scan_context(method).sectors } else { q.dim };
        let dim = q.dim;
        for row in q.values.chunks_mut(dim) {
            let k = rng.below(width as u64) as usize;
            row.chunks_mut(width).for_each(|ring| ring.rotate_left(k));
        }
        let empty = |d: &Descriptors| (0..d.len()).filter(|&i| d.row(i).iter().all(|&v| v == 0.0)).count();
        let k = 88; // max(25, top-1 % of 8836)
        let (a, b) = time(if method == Baseline::BuildingRms { runs.min(3) } else { runs }, || {
            rank(method, &cfg, &q, &db, k, &Progress::hidden())
        });
        println!(
            "{}: {} queries x {} tiles ({} and {} without buildings), {} threads: min {:.1} s, median {:.1} s ({:.2} ms per query)",
            method.name(),
            q.len(),
            db.len(),
            empty(&q),
            empty(&db),
            threads,
            a,
            b,
            a * 1e3 / q.len() as f64
        );
    }
}
