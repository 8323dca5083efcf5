//! `opal-build simulate`: its arguments and their translation into a `sim::job::Job`.

use crate::args::{origin_of, read_positions, region_of, SimulateArgs};
use anyhow::{bail, Result};
use opal::geo::positions;
use opal::shards::Layout;
use opal::sim::config::WorldConfig;
use opal::sim::drive::{DriveConfig, Lateral};
use opal::sim::job::{run, Job, Poses};
use opal::sim::scan::ScanConfig;
use opal::util::progress::Progress;
use std::time::Instant;

/// KITTI's sensor height above the ground, m.
const SENSOR_HEIGHT_M: f64 = 1.73;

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

/// The poses of the arguments: a seeded drive, or the positions of a file.
fn poses_of(args: &SimulateArgs) -> Result<Poses> {
    if let Some(length) = args.drive {
        return Ok(Poses::Drive(DriveConfig {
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
        }));
    }
    let Some((file, positions)) = read_positions(&args.positions, Some(&args.seq))? else {
        bail!("give the poses: --drive METRES, --trajectory, --kitti-poses, --oxts or --positions");
    };
    let headings = if !args.positions.trajectory.is_empty() { positions::read_headings(&file)? } else { Vec::new() };
    Ok(Poses::At { file, positions, headings, sensor_height_m: SENSOR_HEIGHT_M })
}

/// The world's configuration of the arguments.
fn world_of(args: &SimulateArgs) -> Result<WorldConfig> {
    let world = WorldConfig {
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
    let world = if args.no_distractors { world.without_distractors() } else { world };
    Ok(if args.no_discrepancy { world.without_discrepancy() } else { world })
}

pub fn simulate(args: SimulateArgs) -> Result<()> {
    let t0 = Instant::now();
    let scan = ScanConfig {
        azimuth_step: positive(args.azimuth_step, "--azimuth-step")?.to_radians(),
        max_range: positive(args.max_range, "--max-range")?,
        range_noise: args.range_noise.max(0.0),
        label_noise: share(args.label_noise, "--label-noise")?,
        seed: args.seed,
    };
    let job = Job {
        origin: origin_of(&args.map.origin)?,
        region: region_of(&args.map.bbox)?,
        poses: poses_of(&args)?,
        world: world_of(&args)?,
        osm: args.map.osm,
        areas: args.map.areas,
        root: args.out,
        layout: args.layout,
        seq: args.seq,
        sensor: args.sensor,
        scan,
        seed: args.seed,
        preview: args.preview.map(|d| (d, args.preview_every.max(1))),
        // the tests' fault-injection point: stop after N frames, as a killed run would
        abort_after: std::env::var("OPAL_ABORT_AFTER_FRAMES").ok().and_then(|v| v.parse().ok()),
    };
    let s = run(&job, |n| Progress::new("scans", n))?;
    let w = &s.world;
    let previews = if s.previews > 0 { format!(", {} previews", s.previews) } else { String::new() };
    let files = match job.layout {
        Layout::Kitti => format!("velodyne/, labels/, poses.txt, calib.txt, kitti_{}.csv", job.seq),
        Layout::Kitti360 => format!(
            "velodyne_points/data/, ../../labels/{0}/, ../../data_poses/{0}/ (oxts/, poses.txt, {0}.csv), \
             ../../calibration/calib_imu_to_velo.txt",
            job.seq
        ),
    };
    println!(
        "wrote {} frames ({} kept from an earlier run) to {}: {} points ({:.0} per scan), {files}, \
         simulation.json{previews}; world of {} objects ({} buildings, {} trees + {} unmapped, {} poles + {} \
         unmapped, {} signs, {} parked cars, {} barrier segments, {} canopies) built in {:.2} s; scans in {:.2} s \
         ({:.1} scans/s); total {:.2} s",
        s.frames,
        s.kept,
        s.dir.display(),
        s.points,
        s.points as f64 / s.frames.max(1) as f64,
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
