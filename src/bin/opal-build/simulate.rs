//! `opal-build simulate`: its arguments and their translation into a `sim::job::Job`.

use anyhow::{bail, Result};
use clap::Args;
use opal::geo::positions;
use opal::sim::config::WorldConfig;
use opal::sim::drive::{DriveConfig, Lateral, KITTI_LATERAL};
use opal::sim::job::{run, Job, Poses};
use opal::sim::scan::ScanConfig;
use opal::util::progress::Progress;
use std::path::PathBuf;
use std::time::Instant;

/// KITTI's sensor height above the ground, m.
const SENSOR_HEIGHT_M: f64 = 1.73;

#[derive(Args)]
pub struct SimulateArgs {
    #[command(flatten)]
    map: super::MapRegion,
    /// Dataset root: the sequence is written to ROOT/sequences/SS/ (KITTI odometry layout), or
    /// ROOT/data_3d_raw/SS/, ROOT/labels/SS/, ROOT/data_poses/SS/ and ROOT/calibration/
    /// (KITTI-360).
    #[arg(long, value_name = "ROOT")]
    out: PathBuf,
    /// The folder layout to write.
    #[arg(long, value_enum, default_value = "kitti")]
    layout: opal::shards::Layout,
    /// Sequence name, e.g. 00.
    #[arg(long, value_name = "SS")]
    seq: String,
    /// Poses: a seeded drive of this many metres through the road graph, on the right lane.
    #[arg(long, value_name = "METRES", group = "source")]
    drive: Option<f64>,
    /// Metres between the poses of --drive.
    #[arg(long, value_name = "M", default_value_t = 1.0, requires = "drive")]
    step: f64,
    /// A fixed offset of the car right of the road's centre line, m (default: the car wanders
    /// across its road as KITTI's does, --lateral-*).
    #[arg(long, value_name = "M", requires = "drive")]
    lane_offset: Option<f64>,
    /// The car's mean offset right of the centre line, m (default: calibrated to KITTI 00's
    /// distances to its road database, scripts/calibrate_lateral.py).
    #[arg(long, value_name = "M", default_value_t = KITTI_LATERAL.mean_m, conflicts_with = "lane_offset")]
    lateral_mean: f64,
    /// The offset's standard deviation, m (default: calibrated to KITTI 00 likewise).
    #[arg(long, value_name = "M", default_value_t = KITTI_LATERAL.sd_m, conflicts_with = "lane_offset")]
    lateral_sd: f64,
    /// The offset's correlation length along the drive, m.
    #[arg(long, value_name = "M", default_value_t = KITTI_LATERAL.correlation_m, conflicts_with = "lane_offset")]
    lateral_correlation: f64,
    /// The drive stays this far inside the region's edges, m (the road database's inset).
    #[arg(long, value_name = "M", default_value_t = 50.0, requires = "drive")]
    inset: f64,
    /// The other sources of poses (one of these or --drive); headings from a trajectory's yaw
    /// where it has one, else from the direction of travel.
    #[command(flatten)]
    positions: super::PositionArgs,
    /// Seed of the drive, the world's random parts and the sensor noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The LiDAR's calibration (one row per laser; default: KITTI's Velodyne HDL-64E S2, built
    /// in).
    #[arg(long, value_name = "CSV")]
    sensor: Option<PathBuf>,
    /// Write a picture of every Nth frame (--preview-every) here: its points over its tile.
    #[arg(long, value_name = "DIR")]
    preview: Option<PathBuf>,
    #[arg(long, value_name = "N", default_value_t = 10, requires = "preview")]
    preview_every: usize,
    /// Head angle between firings, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 0.18)]
    azimuth_step: f64,
    /// Largest range, m.
    #[arg(long, value_name = "M", default_value_t = 120.0)]
    max_range: f64,
    /// Standard deviation of the range noise, m.
    #[arg(long, value_name = "M", default_value_t = 0.02)]
    range_noise: f64,
    /// Share of points relabelled as a semantic segmenter confuses them (0..1).
    #[arg(long, value_name = "SHARE", default_value_t = 0.0)]
    label_noise: f64,
    /// No parked cars, unmapped objects or discrepancy: the world is the map.
    #[arg(long)]
    no_distractors: bool,
    /// Parked cars per 100 m of each side of residential, tertiary and secondary roads.
    #[arg(long, value_name = "N", default_value_t = WorldConfig::default().parked_cars_per_100m)]
    parked_cars: f64,
    /// Unmapped trees per 100 m of each side of urban roads.
    #[arg(long, value_name = "N", default_value_t = WorldConfig::default().unmapped_trees_per_100m)]
    unmapped_trees: f64,
    /// Unmapped poles per 100 m of each side of urban roads.
    #[arg(long, value_name = "N", default_value_t = WorldConfig::default().unmapped_poles_per_100m)]
    unmapped_poles: f64,
    /// Share of mapped buildings left out of the world.
    #[arg(long, value_name = "SHARE", default_value_t = WorldConfig::default().drop_buildings)]
    drop_buildings: f64,
    /// Share of mapped trees left out of the world.
    #[arg(long, value_name = "SHARE", default_value_t = WorldConfig::default().drop_trees)]
    drop_trees: f64,
    /// Relative standard deviation of building heights.
    #[arg(long, value_name = "SD", default_value_t = WorldConfig::default().height_jitter)]
    height_jitter: f64,
    /// Standard deviation per axis of a building's shift from its mapped footprint, m.
    #[arg(long, value_name = "M", default_value_t = WorldConfig::default().footprint_offset_m)]
    footprint_offset: f64,
    /// Standard deviation of each footprint corner's own move (shape error), m.
    #[arg(long, value_name = "M", default_value_t = WorldConfig::default().footprint_shape_m)]
    footprint_shape: f64,
    /// Buildings the map lacks, per 100 m of each side of urban roads.
    #[arg(long, value_name = "N", default_value_t = WorldConfig::default().unmapped_buildings_per_100m)]
    unmapped_buildings: f64,
    /// Share of urban road sides lined by a fence, wall or hedge the map lacks (0..1).
    #[arg(long, value_name = "SHARE", default_value_t = WorldConfig::default().unmapped_barriers)]
    unmapped_barriers: f64,
    /// Root mean square grade of the terrain the map has no heights for (0.01: 1 %).
    #[arg(long, value_name = "SHARE", default_value_t = WorldConfig::default().terrain_grade)]
    terrain_grade: f64,
    /// Wavelength of the terrain's waves, m.
    #[arg(long, value_name = "M", default_value_t = WorldConfig::default().terrain_wavelength_m)]
    terrain_wavelength: f64,
    /// No map-world discrepancy (buildings and trees where and as mapped, none the map lacks,
    /// flat ground);
    /// parked cars and unmapped trees and poles stay.
    #[arg(long)]
    no_discrepancy: bool,
    /// Height of a building without height tags, m.
    #[arg(long, value_name = "M", default_value_t = WorldConfig::default().building_m)]
    building_height: f64,
    /// Height of a storey, m.
    #[arg(long, value_name = "M", default_value_t = WorldConfig::default().storey_m)]
    storey: f64,
    /// Width of a lane, m.
    #[arg(long, value_name = "M", default_value_t = WorldConfig::default().lane_m)]
    lane_width: f64,
}

fn share(v: f64, what: &str) -> Result<f64> {
    if !(0.0..=1.0).contains(&v) {
        bail!("{what} {v}: expected a share between 0 and 1");
    }
    Ok(v)
}

fn positive(v: f64, what: &str) -> Result<f64> {
    if !(v.is_finite() && v > 0.0) {
        bail!("{what} {v}: expected a positive number of metres");
    }
    Ok(v)
}

/// A finite number of metres no less than `lo`.
fn at_least(v: f64, lo: f64, what: &str) -> Result<f64> {
    if !(v.is_finite() && v >= lo) {
        bail!("{what} {v}: expected a number of metres, at least {lo}");
    }
    Ok(v)
}

pub fn simulate(args: SimulateArgs) -> Result<()> {
    let t0 = Instant::now();
    let origin = super::origin_of(&args.map.origin)?;
    let region = super::region_of(&args.map.bbox)?;
    let poses = if let Some(length) = args.drive {
        Poses::Drive(DriveConfig {
            length_m: positive(length, "--drive")?,
            step_m: positive(args.step, "--step")?,
            lane_offset_m: args.lane_offset,
            lateral: Lateral {
                mean_m: at_least(args.lateral_mean, f64::MIN, "--lateral-mean")?,
                sd_m: at_least(args.lateral_sd, 0.0, "--lateral-sd")?,
                correlation_m: positive(args.lateral_correlation, "--lateral-correlation")?,
            },
            inset_m: args.inset,
            sensor_height_m: SENSOR_HEIGHT_M,
        })
    } else {
        let Some((file, positions)) = super::read_positions(&args.positions, Some(&args.seq))? else {
            bail!("give the poses: --drive METRES, --trajectory, --kitti-poses, --oxts or --positions");
        };
        let headings =
            if !args.positions.trajectory.is_empty() { positions::read_headings(&file)? } else { Vec::new() };
        Poses::At { file, positions, headings, sensor_height_m: SENSOR_HEIGHT_M }
    };
    let mut world = WorldConfig {
        parked_cars_per_100m: args.parked_cars,
        unmapped_trees_per_100m: args.unmapped_trees,
        unmapped_poles_per_100m: args.unmapped_poles,
        drop_buildings: share(args.drop_buildings, "--drop-buildings")?,
        drop_trees: share(args.drop_trees, "--drop-trees")?,
        height_jitter: args.height_jitter.max(0.0),
        footprint_offset_m: at_least(args.footprint_offset, 0.0, "--footprint-offset")?,
        footprint_shape_m: at_least(args.footprint_shape, 0.0, "--footprint-shape")?,
        unmapped_buildings_per_100m: at_least(args.unmapped_buildings, 0.0, "--unmapped-buildings")?,
        unmapped_barriers: share(args.unmapped_barriers, "--unmapped-barriers")?,
        terrain_grade: share(args.terrain_grade, "--terrain-grade")?,
        terrain_wavelength_m: positive(args.terrain_wavelength, "--terrain-wavelength")?,
        building_m: positive(args.building_height, "--building-height")?,
        storey_m: positive(args.storey, "--storey")?,
        lane_m: positive(args.lane_width, "--lane-width")?,
        ..WorldConfig::default()
    };
    if args.no_distractors {
        world = world.without_distractors();
    }
    if args.no_discrepancy {
        world = world.without_discrepancy();
    }
    let scan = ScanConfig {
        azimuth_step: positive(args.azimuth_step, "--azimuth-step")?.to_radians(),
        max_range: positive(args.max_range, "--max-range")?,
        range_noise: args.range_noise.max(0.0),
        label_noise: share(args.label_noise, "--label-noise")?,
        seed: args.seed,
    };
    let job = Job {
        osm: args.map.osm,
        origin,
        region,
        areas: args.map.areas,
        root: args.out,
        layout: args.layout,
        seq: args.seq,
        poses,
        sensor: args.sensor,
        world,
        scan,
        seed: args.seed,
        preview: args.preview.map(|d| (d, args.preview_every.max(1))),
        // the tests' fault-injection point: stop after N frames, as a killed run would
        abort_after: std::env::var("OPAL_ABORT_AFTER_FRAMES").ok().and_then(|v| v.parse().ok()),
    };
    let s = run(&job, |n| Progress::new("scans", n))?;
    let w = &s.world;
    let previews = if s.previews > 0 { format!(", {} previews", s.previews) } else { String::new() };
    println!(
        "wrote {} frames ({} kept from an earlier run) to {}: {} points ({:.0} per scan), velodyne/, labels/, \
         poses.txt, calib.txt, kitti_{}.csv, simulation.json{previews}; world of {} objects ({} buildings, {} trees \
         + {} unmapped, {} poles + {} unmapped, {} signs, {} parked cars, {} barrier segments, {} canopies) built in \
         {:.2} s; scans in {:.2} s ({:.1} scans/s); total {:.2} s",
        s.frames,
        s.kept,
        s.dir.display(),
        s.points,
        s.points as f64 / s.frames.max(1) as f64,
        job.seq,
        w.objects,
        w.buildings,
        w.trees,
        w.unmapped_trees,
        w.poles,
        w.unmapped_poles,
        w.signs,
        w.parked_cars,
        w.barrier_segments,
        w.canopies,
        s.world_time.as_secs_f64(),
        s.scan_time.as_secs_f64(),
        (s.frames - s.kept) as f64 / s.scan_time.as_secs_f64().max(1e-9),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
