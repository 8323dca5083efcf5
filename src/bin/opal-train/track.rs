//! The command `track`: a whole drive followed along an index's road graph.

use crate::args::{MethodName, TrackArgs};
use crate::locate::frame_range;
use crate::methods::load_network;
use anyhow::{Context, Result};
use opal::baseline::{Baseline, BaselineConfig};
use opal::geo::positions::{self, read_headings, read_kitti_velo_poses, read_oxts, read_oxts_yaws};
use opal::geo::projection::Projection;
use opal::index::locate::index_projection;
use opal::index::{Index, Search};
use opal::net::retrieval::Descriptors;
use opal::shards::{find_scans, Labels, ScanSource};
use opal::track::motion::{Drift, Planar};
use opal::track::picture::{self, Background};
use opal::track::{output, track, Odometry, Scorer, Temperature, TrackJob};
use opal::util::plot::Canvas;
use serde_json::json;
use std::path::Path;
use std::time::Instant;

/// The drive's scans, with their true positions and headings where a trajectory gives them.
fn source(a: &TrackArgs) -> Result<ScanSource> {
    anyhow::ensure!(!a.sequences.contains(','), "--sequences {}: track one sequence at a time", a.sequences);
    let labels = match a.labels.as_deref().unwrap_or("labels") {
        "none" => Labels::None,
        l => Labels::Folder(l.into()),
    };
    let mut src = find_scans(&a.scans, a.layout, &a.sequences, &labels)?;
    if let Some(r) = a.frames.as_deref().map(frame_range).transpose()? {
        src.retain_frames(|f| r.contains(&f));
        anyhow::ensure!(src.frames.len() >= 2, "sequence {}: fewer than two scans in --frames", a.sequences);
    }
    if let Some(t) = &a.trajectory {
        src.positions = positions::read_csv(t, &src.seq, false)?;
        let header = std::fs::read_to_string(t).with_context(|| t.display().to_string())?;
        if header.lines().next().is_some_and(|h| h.contains("yaw_velo_rad")) {
            src.headings = read_headings(t)?;
        }
    }
    Ok(src)
}

/// The planar pose of a transform: its position and yaw.
fn planar(p: &positions::Pose) -> Planar {
    Planar { x: p.t[0], y: p.t[1], yaw: p.r[1][0].atan2(p.r[0][0]) }
}

/// The odometry of the arguments, one pose per frame of `src`.
fn odometry(a: &TrackArgs, src: &ScanSource, proj: &Projection) -> Result<Odometry> {
    let frame_of = |f: i32, n: usize, file: &Path| {
        usize::try_from(f).ok().filter(|&i| i < n).with_context(|| format!("{}: no pose for frame {f}", file.display()))
    };
    if let (Some(poses), Some(calib)) = (&a.poses, &a.calib) {
        let v = read_kitti_velo_poses(poses, calib)?;
        let p =
            src.frames.iter().map(|f| frame_of(f.0, v.len(), poses).map(|i| planar(&v[i]))).collect::<Result<_>>()?;
        return Ok(Odometry::Poses(p));
    }
    if let (Some(dir), Some(imu)) = (&a.oxts, &a.imu_to_velo) {
        let pos = read_oxts(dir, imu, &src.seq)?;
        let yaws = read_oxts_yaws(dir)?;
        let p = src
            .frames
            .iter()
            .map(|f| {
                let i = pos
                    .iter()
                    .position(|p| p.frame == f.0)
                    .with_context(|| format!("{}: no record for frame {}", dir.display(), f.0))?;
                let [x, y] = proj.project_unchecked(pos[i].lat, pos[i].lon);
                Ok(Planar { x, y, yaw: yaws[i].1 })
            })
            .collect::<Result<_>>()?;
        return Ok(Odometry::Poses(p));
    }
    Ok(Odometry::Scans)
}

/// The tiles' descriptors of a baseline, in index order.
fn baseline_db(index: &Index, method: Baseline, cfg: &BaselineConfig) -> Result<Descriptors> {
    if matches!(method, Baseline::Building1 | Baseline::Building2 | Baseline::BuildingRms) {
        let rows: Vec<usize> = (0..index.len()).collect();
        return Ok(Descriptors { dim: opal::consts::BUILDING_RAYS, values: index.building_rays(&rows)? });
    }
    let sc = cfg.scan_context(method);
    let mut by_id = std::collections::HashMap::new();
    for d in &index.manifest.databases {
        let db = opal::tiledb::TileDb::open(Path::new(&d.dir))?;
        for tile in db.iter() {
            let tile = tile?;
            by_id.insert(tile.meta.tile_id, sc.osm(&tile.raster));
        }
    }
    let mut values = Vec::with_capacity(index.len() * sc.cells());
    for t in &index.tiles {
        values.extend(
            by_id.get(&t.tile_id).with_context(|| format!("tile {} is in no database of the index", t.tile_id))?,
        );
    }
    Ok(Descriptors { dim: sc.cells(), values })
}

/// The road database's preview as the picture's map, when it is there.
fn background(index: &Index) -> Option<Background> {
    let dir = Path::new(&index.manifest.databases.first()?.dir);
    let region = opal::tiledb::format::region_of(&opal::tiledb::format::read_manifest(dir).ok()?).ok()?;
    let (width, height, rgb) = opal::util::output::read_rgb_png(&dir.join("preview.png")).ok()?;
    Some(Background { canvas: Canvas { width, height, rgb }, region })
}

fn kidnap(s: &str) -> Result<(i32, usize)> {
    let (f, o) = s.split_once(':').with_context(|| format!("--kidnap {s}: expected FRAME:OFFSET"))?;
    Ok((f.trim().parse().context("--kidnap: FRAME")?, o.trim().parse().context("--kidnap: OFFSET")?))
}

pub(crate) fn run_track(a: TrackArgs) -> Result<()> {
    let (device, on) = opal::net::device::device_from_env()?;
    anyhow::ensure!(a.particles > 0, "--particles must be at least 1");
    anyhow::ensure!(a.switch_ratio >= 1.0, "--switch-ratio must be at least 1, not {}", a.switch_ratio);
    if let Some(t) = a.temperature {
        anyhow::ensure!(t.is_finite() && t > 0.0, "--temperature must be positive, not {t}");
    }
    let drift = a.odometry_noise.as_deref().map(Drift::parse).transpose()?;
    let kidnap = a.kidnap.as_deref().map(kidnap).transpose()?;
    let mut inputs: Vec<&Path> = vec![&a.index, &a.scans];
    inputs.extend(a.network.model.as_deref().into_iter().chain(a.network.reference_weights.as_deref()));
    let _claim = opal::util::job::claim(&opal::util::job::TRACK, &a.out, &inputs)?;
    let t0 = Instant::now();
    let src = source(&a)?;
    let index = Index::open(&a.index)?;
    let proj = index_projection(&index);
    let (odometry, drift_against) = match odometry(&a, &src, &proj)? {
        Odometry::Poses(p) if a.scan_odometry => (Odometry::Scans, Some(p)),
        o => (o, None),
    };
    let odometry_name = match (&odometry, &a.poses) {
        (Odometry::Scans, _) => "scans",
        (_, Some(_)) => "poses",
        _ => "oxts",
    };
    let network = match a.method {
        MethodName::Opal => Some(load_network(&a.network, &device, !a.quiet)?.0),
        _ => None,
    };
    let cfg = BaselineConfig::default();
    let scorer = match (&network, a.method.baseline()) {
        (Some(model), _) => {
            let search = if a.exact { Search::Exact } else { Search::Compact { candidates: a.candidates.max(200) } };
            Scorer::Opal { model, search, device: &device }
        }
        (None, Some(method)) => Scorer::Baseline { method, cfg, db: baseline_db(&index, method, &cfg)? },
        (None, None) => unreachable!("opal loads its network"),
    };
    let temperature = match (a.temperature, a.fit_temperature) {
        (Some(t), _) => Temperature::Given(t),
        (None, true) => Temperature::Fit,
        (None, false) => Temperature::Default,
    };
    let job = TrackJob {
        index: &index,
        scorer,
        source: &src,
        odometry,
        drift_against,
        drift,
        kidnap,
        temperature,
        particles: a.particles,
        switch_ratio: a.switch_ratio,
        options: opal::scan::lidar::Options { drop_moving: a.drop_moving },
        seed: a.seed,
        verbose: !a.quiet,
    };
    let tracked = track(&job)?;
    let roads: Vec<[f64; 2]> = index.tiles.iter().map(|t| proj.project_unchecked(t.lat, t.lon)).collect();
    let cv = picture::draw(&tracked.rows, background(&index), &roads);
    let png = opal::util::output::encode_rgb_png(cv.width, cv.height, &cv.rgb)
        .with_context(|| format!("{}: encoding the picture", a.out.display()))?;
    let setup = json!({
        "index": a.index, "method": clap::ValueEnum::to_possible_value(&a.method).map(|v| v.get_name().to_string()), "scans": a.scans, "sequence": src.seq,
        "odometry": odometry_name, "odometry_noise": a.odometry_noise, "kidnap": a.kidnap,
        "trajectory": a.trajectory, "particles": a.particles, "switch_ratio": a.switch_ratio, "seed": a.seed,
        "search": if a.exact { "exact".to_string() } else { format!("compact, {} candidates", a.candidates.max(200)) },
    });
    output::write_track(&a.out, &tracked, setup, &png)?;
    if let Some(m) = &tracked.metrics {
        print!("{}", m.table());
    }
    if !a.quiet {
        let per = &tracked.timings.filter_per_frame;
        let mean = per.iter().sum::<f64>() / per.len().max(1) as f64;
        eprintln!(
            "tracked {} frames of sequence {} ({} odometry, temperature {:.4}) over {} road nodes in {:.1} s on {on} \
             (filter {:.2} ms per frame); wrote track.csv, track.geojson, metrics.json and track.png to {}",
            tracked.rows.len(),
            src.seq,
            odometry_name,
            tracked.temperature,
            tracked.graph_nodes,
            t0.elapsed().as_secs_f64(),
            mean * 1e3,
            a.out.display()
        );
    }
    Ok(())
}
