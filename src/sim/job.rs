//! `opal-build simulate`: a labelled drive written in the KITTI odometry layout, with a record
//! of everything that made it (`simulation.json`). Frames already written by an earlier run
//! with the same inputs and parameters are kept, so a rerun after an interruption completes it;
//! the output of the same inputs and seed is the same to the byte.

use super::build::{build_world, WorldStats};
use super::config::WorldConfig;
use super::drive::{drive, poses_at, DriveConfig};
use super::layout::SeqFiles;
use super::output::{calib_txt, imu_poses_txt, imu_to_velo_txt, oxts_txt, poses_txt, trajectory_csv, write_scan};
use super::scan::{simulate, Pose, ScanConfig, SimScan};
use super::sensor::{Sensor, KITTI_HDL64E_CSV};
use crate::error::{Error, Result};
use crate::geo::positions::Position;
use crate::geo::projection::Projection;
use crate::map::mapdata::MapData;
use crate::map::mosaic::{Mosaic, Region};
use crate::map::render::check_coverage;
use crate::shards::Layout;
use crate::util::hash::sha256_file;
use crate::util::job::{claim_with, SIMULATED_SEQUENCE};
use crate::util::output::{write_atomic, write_rgb_png};
use crate::util::progress::Progress;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::Digest;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Where the poses come from.
#[derive(Debug, Clone)]
pub enum Poses {
    /// A seeded drive through the road graph.
    Drive(DriveConfig),
    /// Given positions (from `file`), with headings by frame where the input has them.
    At { file: PathBuf, positions: Vec<Position>, headings: Vec<(i32, f64)>, sensor_height_m: f64 },
}

/// A simulation to run.
#[derive(Debug, Clone)]
pub struct Job {
    pub osm: PathBuf,
    pub origin: (f64, f64),
    pub region: Region,
    /// How multipolygons become areas.
    pub areas: crate::map::multipolygon::Areas,
    /// The dataset root: the sequence goes to `root/sequences/SEQ/` (KITTI's layout) or
    /// `root/data_3d_raw/SEQ/` and its siblings (KITTI-360's, [`SeqFiles`]).
    pub root: PathBuf,
    pub layout: Layout,
    pub seq: String,
    pub poses: Poses,
    /// The LiDAR's calibration CSV; `None`: the built-in KITTI HDL-64E S2 ([`Sensor::kitti`]).
    pub sensor: Option<PathBuf>,
    pub world: WorldConfig,
    pub scan: ScanConfig,
    pub seed: u64,
    /// A preview PNG of every `preview_every`-th frame into this folder.
    pub preview: Option<(PathBuf, usize)>,
    /// Stop ([`Error::Interrupted`]) once the first this many frames are done, as a killed run
    /// would: the tests' fault-injection point.
    pub abort_after: Option<usize>,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct Summary {
    pub dir: PathBuf,
    pub frames: usize,
    /// Frames kept from an earlier run.
    pub kept: usize,
    pub points: u64,
    pub world: WorldStats,
    pub previews: usize,
    pub world_time: Duration,
    pub scan_time: Duration,
}

/// The sensor input's name in `simulation.json` when no calibration file is given.
const BUILT_IN_SENSOR: &str = "built-in: samples/sensors/kitti_hdl64e_s2.csv";

/// Frames simulated at the same time.
const FRAMES_IN_FLIGHT: usize = 4;

/// One frame of the run: its labels, and whether it was kept from an earlier run or previewed.
struct FrameDone {
    labels: Vec<u32>,
    kept: bool,
    previewed: bool,
}

/// An input file and its digest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Input {
    path: String,
    sha256: String,
}

/// `simulation.json`. `complete` is false while frames are being written.
#[derive(Debug, Serialize, Deserialize)]
struct Record {
    tool: String,
    complete: bool,
    /// What the frames depend on: inputs, parameters and seed (serialised as a JSON value).
    setup: serde_json::Value,
    frames: usize,
    points: u64,
    /// Points per SemanticKITTI raw label (after label noise).
    points_per_label: BTreeMap<u16, u64>,
    world: Option<WorldStats>,
}

fn invalid(path: &Path, msg: impl Into<String>) -> Error {
    Error::Invalid { path: path.into(), msg: msg.into() }
}

/// The poses of the job, in the region's frame; an error names the input and frame of a pose
/// outside the region, or says why there is no drive.
fn job_poses(job: &Job, osm: &crate::map::osm::OsmData, map: &MapData, proj: &Projection) -> Result<Vec<Pose>> {
    let r = &job.region;
    let extent = [r.xmin, r.ymin, r.xmax, r.ymax];
    match &job.poses {
        Poses::Drive(cfg) => drive(osm, map, &job.world, extent, cfg, job.seed).map_err(|_| {
            invalid(&job.osm, format!("no road to drive on in the region {r} shrunk by its {} m inset", cfg.inset_m))
        }),
        Poses::At { file, positions, headings, sensor_height_m } => {
            let mut xy = Vec::with_capacity(positions.len());
            for p in positions {
                let q = p.east_north.unwrap_or_else(|| proj.project_unchecked(p.lat, p.lon));
                if q[0] < r.xmin || q[0] > r.xmax || q[1] < r.ymin || q[1] > r.ymax {
                    return Err(invalid(
                        file,
                        format!("frame {} at ({:.1}, {:.1}) m lies outside the region {r}", p.frame, q[0], q[1]),
                    ));
                }
                xy.push(q);
            }
            let by_frame: BTreeMap<i32, f64> = headings.iter().copied().collect();
            let given: Option<Vec<f64>> = positions.iter().map(|p| by_frame.get(&p.frame).copied()).collect();
            Ok(poses_at(&xy, given.as_deref(), *sensor_height_m))
        }
    }
}

/// The part of the record that the frames depend on.
fn setup(job: &Job, inputs: &[Input]) -> serde_json::Value {
    let poses = match &job.poses {
        Poses::Drive(d) => serde_json::json!({
            "drive_m": d.length_m, "step_m": d.step_m, "lane_offset_m": d.lane_offset_m, "lateral": d.lateral,
            "inset_m": d.inset_m, "sensor_height_m": d.sensor_height_m,
        }),
        Poses::At { sensor_height_m, .. } => serde_json::json!({ "sensor_height_m": sensor_height_m }),
    };
    let s = &job.scan;
    let mut v = serde_json::json!({
        "inputs": inputs,
        "origin": [job.origin.0, job.origin.1],
        "region": [job.region.xmin, job.region.ymin, job.region.xmax, job.region.ymax],
        "sequence": job.seq,
        "seed": job.seed,
        "poses": poses,
        "sensor": {
            "azimuth_step_deg": s.azimuth_step.to_degrees(), "max_range_m": s.max_range,
            "range_noise_m": s.range_noise, "label_noise": s.label_noise,
        },
        "world": job.world,
    });
    // the reference's areas and KITTI's layout are the defaults, not recorded: earlier records
    // stay valid
    if job.areas == crate::map::multipolygon::Areas::Osmium {
        v["areas"] = "osmium".into();
    }
    if job.layout == Layout::Kitti360 {
        v["layout"] = "kitti360".into();
    }
    v
}

/// The file the poses were read from, if any.
fn poses_file(job: &Job) -> Option<&Path> {
    match &job.poses {
        Poses::At { file, .. } => Some(file),
        Poses::Drive(_) => None,
    }
}

/// A frame of an earlier run, if both its files are whole (and its OXTS record, in KITTI-360's
/// layout): its labels.
fn existing_frame(files: &SeqFiles, frame: usize) -> Option<Vec<u32>> {
    let bin = std::fs::metadata(files.scan(frame)).ok()?;
    let labels = std::fs::read(files.label(frame)).ok()?;
    if files.layout == Layout::Kitti360 && !files.oxts(frame).is_file() {
        return None;
    }
    (bin.len() == 4 * labels.len() as u64)
        .then(|| labels.chunks_exact(4).map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes"))).collect())
}

/// The sensor of the job and its input record: the calibration file's, or the built-in one's.
fn sensor_of(job: &Job) -> Result<(Sensor, Input)> {
    Ok(match &job.sensor {
        Some(path) => (Sensor::read_csv(path)?, Input { path: path.display().to_string(), sha256: sha256_file(path)? }),
        None => {
            let sha256 = format!("{:x}", sha2::Sha256::digest(KITTI_HDL64E_CSV));
            (Sensor::kitti(), Input { path: BUILT_IN_SENSOR.into(), sha256 })
        }
    })
}

/// What the frames are cast in: the region's map and world, and the poses on its terrain.
struct Scene {
    proj: Projection,
    map: MapData,
    world: super::world::World,
    stats: WorldStats,
    poses: Vec<Pose>,
}

/// Read the region of the map, build its world and place the poses on it.
fn scene(job: &Job) -> Result<Scene> {
    let proj = Projection::new(job.origin.0, job.origin.1);
    let osm = crate::map::osm::read_regions(&job.osm, &crate::map::render::read_regions_of(&proj, &job.region))?;
    check_coverage(&osm, &proj, &job.region)?;
    let map = MapData::build(&osm, &proj, job.region.rect(), job.areas)?;
    let poses = job_poses(job, &osm, &map, &proj)?;
    let r = &job.region;
    let (world, stats) = build_world(&osm, &map, &proj, [r.xmin, r.ymin, r.xmax, r.ymax], &job.world, job.seed);
    let poses: Vec<Pose> = poses.into_iter().map(|p| p.on(world.terrain())).collect();
    Ok(Scene { proj, map, world, stats, poses })
}

/// The record of this run, written with `complete: false` before any frame, and whether the
/// frames of an earlier run with the same set-up can be kept (otherwise they are removed).
fn start_record(files: &SeqFiles, setup: serde_json::Value, scene: &Scene) -> Result<(Record, bool)> {
    let earlier: Option<Record> =
        std::fs::read_to_string(files.record()).ok().and_then(|t| serde_json::from_str(&t).ok());
    let reuse = earlier.is_some_and(|e| e.setup == setup);
    if !reuse {
        for d in files.frame_dirs().iter().filter(|d| d.exists()) {
            std::fs::remove_dir_all(d).map_err(|e| Error::io(d, e))?;
        }
    }
    std::fs::create_dir_all(&files.home).map_err(|e| Error::io(&files.home, e))?;
    let record = Record {
        tool: format!("opal-build {}", env!("CARGO_PKG_VERSION")),
        complete: false,
        setup,
        frames: scene.poses.len(),
        points: 0,
        points_per_label: BTreeMap::new(),
        world: Some(scene.stats),
    };
    write_json(&files.record(), &record)?;
    Ok((record, reuse))
}

/// The files of the whole drive, once its frames are written: the poses in the layout's form,
/// its calibration and the trajectory CSV.
fn write_drive(job: &Job, files: &SeqFiles, scene: &Scene) -> Result<()> {
    let poses = &scene.poses;
    match job.layout {
        Layout::Kitti => {
            write_text(&files.poses.join("poses.txt"), &poses_txt(poses))?;
            write_text(&files.calibration.join("calib.txt"), &calib_txt())?;
        }
        Layout::Kitti360 => {
            write_text(&files.poses.join("poses.txt"), &imu_poses_txt(poses))?;
            write_text(&files.calibration.join("calib_imu_to_velo.txt"), &imu_to_velo_txt())?;
        }
    }
    write_text(&files.trajectory(), &trajectory_csv(poses, &scene.proj))
}

/// Run the simulation.
pub fn run(job: &Job, progress: impl Fn(u64) -> Progress) -> Result<Summary> {
    let t0 = Instant::now();
    let files = SeqFiles::new(&job.root, job.layout, &job.seq);
    let inputs: Vec<&Path> =
        [Some(job.osm.as_path()), job.sensor.as_deref(), poses_file(job)].into_iter().flatten().collect();
    let beside = files.others();
    let beside: Vec<&Path> = beside.iter().map(|p| p.as_path()).collect();
    let _claim = claim_with(&SIMULATED_SEQUENCE, &files.home, &beside, &inputs)?;
    let (sensor, sensor_input) = sensor_of(job)?;
    let scene = scene(job)?;
    let world_time = t0.elapsed();

    let mut inputs = vec![Input { path: job.osm.display().to_string(), sha256: sha256_file(&job.osm)? }, sensor_input];
    if let Some(file) = poses_file(job) {
        inputs.push(Input { path: file.display().to_string(), sha256: sha256_file(file)? });
    }
    let (mut record, reuse) = start_record(&files, setup(job, &inputs), &scene)?;
    let mosaic = match &job.preview {
        Some((pdir, _)) => {
            std::fs::create_dir_all(pdir).map_err(|e| Error::io(pdir, e))?;
            Some(Mosaic::render(&scene.map, &job.region, &Progress::hidden()))
        }
        None => None,
    };
    let t_scan = Instant::now();
    let n = scene.poses.len();
    let bar = progress(n as u64);
    let (mut kept, mut previews, mut start) = (0, 0, 0);
    while start < n {
        // a few frames at once: a scan is parallel over its firings, but writing it is not
        let mut end = (start + FRAMES_IN_FLIGHT).min(n);
        if let Some(a) = job.abort_after.filter(|&a| a > start) {
            end = end.min(a);
        }
        let done: Vec<Result<FrameDone>> = (start..end)
            .into_par_iter()
            .map(|frame| {
                let pose = &scene.poses[frame];
                let preview = job.preview.as_ref().filter(|(_, every)| frame % (*every).max(1) == 0);
                // an earlier run's frame is read back only when it can be kept
                let old = if reuse && preview.is_none() { existing_frame(&files, frame) } else { None };
                if let Some(labels) = old {
                    return Ok(FrameDone { labels, kept: true, previewed: false });
                }
                let cfg = ScanConfig { seed: job.seed.wrapping_add(frame as u64), ..job.scan };
                let scan = simulate(&scene.world, &sensor, *pose, &cfg);
                write_scan(&files, frame, &scan)?;
                if job.layout == Layout::Kitti360 {
                    write_text(&files.oxts(frame), &oxts_txt(pose, &scene.proj))?;
                }
                if let (Some((pdir, _)), Some(m)) = (preview, &mosaic) {
                    write_preview(pdir, &job.seq, frame, m, pose, &scan)?;
                }
                Ok(FrameDone { labels: scan.labels, kept: false, previewed: preview.is_some() })
            })
            .collect();
        for d in done {
            let d = d?;
            for l in &d.labels {
                *record.points_per_label.entry((l & 0xFFFF) as u16).or_default() += 1;
            }
            record.points += d.labels.len() as u64;
            kept += d.kept as usize;
            previews += d.previewed as usize;
            bar.inc(1);
        }
        crate::util::job::abort_point(job.abort_after, end, "frames")?;
        start = end;
    }
    bar.finish();
    write_drive(job, &files, &scene)?;
    record.complete = true;
    write_json(&files.record(), &record)?;
    Ok(Summary {
        dir: files.home.clone(),
        frames: n,
        kept,
        points: record.points,
        world: scene.stats,
        previews,
        world_time,
        scan_time: t_scan.elapsed(),
    })
}

/// Write `text` to `path` atomically, its folder created if missing.
fn write_text(path: &Path, text: &str) -> Result<()> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
    }
    write_atomic(path, |w| w.write_all(text.as_bytes()))
}

fn write_json(path: &Path, record: &Record) -> Result<()> {
    let text = serde_json::to_string_pretty(record).expect("a record serialises");
    write_atomic(path, |w| w.write_all(text.as_bytes()).and_then(|_| w.write_all(b"\n")))
}

fn write_preview(dir: &Path, seq: &str, frame: usize, mosaic: &Mosaic, pose: &Pose, scan: &SimScan) -> Result<()> {
    let (w, h, rgb) = super::preview::render(mosaic, pose, scan);
    write_rgb_png(&dir.join(format!("{seq}_{frame:06}.png")), w, h, &rgb)
}
