//! Tracking one drive: every frame's scan scored against the index (OPAL's cosine similarity or
//! a baseline's distance, the frame's top-K tiles), the motion between frames from poses or from
//! the scans ([`super::icp`]), then the filter over the index's road graph, frame by frame.

use super::calibrate::{best_of, median_spread, temperature_grid, Fit};
use super::filter::{Estimate, Filter, FilterConfig};
use super::graph::RoadGraph;
use super::icp;
use super::metrics::TrackMetrics;
use super::motion::{drift, Drift, DriftStats, Motion, Planar};
use crate::baseline::{self, Baseline, BaselineConfig};
use crate::error::{Error, Result};
use crate::geo::projection::Projection;
use crate::index::locate::{check_model, index_projection, SPARSE_POINTS};
use crate::index::{Index, Search};
use crate::net::model::Opal;
use crate::net::retrieval::{scan_descriptors, Descriptors};
use crate::scan::lidar::Options;
use crate::shards::{ScanRecord, ScanSource};
use crate::util::progress::Progress;
use burn::prelude::*;
use rayon::prelude::*;
use std::time::Instant;

/// Tiles per frame the filter weighs by their scores.
pub const TOP_K: usize = 200;
/// Frames read and described at a time.
const FRAMES_PER_BATCH: usize = 8;
/// The temperature when none is given: this share of the drive's median spread of scores (the
/// best minus the K-th). The temperatures fitted on the validation drives of
/// `docs/results/track.md` lie between 0.75 and 4.2 times it for every method that localises
/// there; fitting it on a validation drive of one's own (`--fit-temperature`) does better.
pub const DEFAULT_TEMPERATURE_SHARE: f64 = 1.0;

/// How each frame's scan is scored against the index's tiles.
pub enum Scorer<'a> {
    /// OPAL's descriptors, ranked through the index.
    Opal { model: &'a Opal, search: Search, device: &'a Device },
    /// A hand-crafted method against the tiles' descriptors (`db`, in index order).
    Baseline { method: Baseline, cfg: BaselineConfig, db: Descriptors },
}

/// Where the motion between frames comes from.
pub enum Odometry {
    /// Poses, one per frame of the source.
    Poses(Vec<Planar>),
    /// Scan-to-scan registration.
    Scans,
}

/// Where the temperature comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Temperature {
    Given(f64),
    /// Fitted on this drive's true positions (for validation drives):
    /// [`super::calibrate`].
    Fit,
    /// [`DEFAULT_TEMPERATURE_SHARE`] of the drive's median spread.
    Default,
}

/// A drive to track.
pub struct TrackJob<'a> {
    pub index: &'a Index,
    pub scorer: Scorer<'a>,
    /// The drive's scans (with their true positions and headings, when known).
    pub source: &'a ScanSource,
    pub odometry: Odometry,
    /// The true poses (one per frame of the source) to measure the odometry's drift against;
    /// without them, the trajectory's positions and headings when it has them.
    pub drift_against: Option<Vec<Planar>>,
    pub drift: Option<Drift>,
    /// From this frame on, the scans of `offset` frames later (the filter is not told).
    pub kidnap: Option<(i32, usize)>,
    pub temperature: Temperature,
    pub particles: usize,
    /// [`FilterConfig::switch_ratio`].
    pub switch_ratio: f64,
    pub options: Options,
    pub seed: u64,
    pub verbose: bool,
}

/// One tracked frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackRow {
    /// The drive's frame, and the frame whose scan was used (they differ after a kidnap).
    pub frame: i32,
    pub scan_frame: i32,
    pub points: usize,
    /// The estimate (`None` before any frame had scores), metres in the index's frame.
    pub xy: Option<[f64; 2]>,
    pub lat_lon: Option<[f64; 2]>,
    pub heading: Option<f64>,
    pub confidence: f64,
    /// The single-scan top-1 tile's position.
    pub single_xy: Option<[f64; 2]>,
    /// The true position, when known.
    pub truth_xy: Option<[f64; 2]>,
    pub error_m: Option<f64>,
    pub single_error_m: Option<f64>,
    /// Whether the scan registration failed and the last motion was used again.
    pub odometry_fallback: bool,
    /// Whether the scan registration could not tell the horizontal motion (ground only, or
    /// walls along the street only; [`icp::Registered::blind`]).
    pub odometry_blind: bool,
    /// The step the filter moved by from the frame before (the odometry's, or its stand-in).
    pub odometry: Motion,
}

/// Seconds per stage over the drive; the filter's per frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrackTimings {
    pub read: f64,
    pub preprocess: f64,
    pub describe: f64,
    pub search: f64,
    pub odometry: f64,
    pub graph: f64,
    pub filter_per_frame: Vec<f64>,
}

/// What tracking found.
#[derive(Debug, Clone)]
pub struct Tracked {
    pub rows: Vec<TrackRow>,
    pub metrics: Option<TrackMetrics>,
    pub temperature: f64,
    pub fit: Option<Fit>,
    /// The odometry's drift against the true poses (when the trajectory has headings).
    pub drift: Option<DriftStats>,
    pub graph_nodes: usize,
    pub timings: TrackTimings,
}

/// One frame scored: its points, its top-K and the motion to it.
struct Frame {
    points: usize,
    top: Vec<(usize, f32)>,
    motion: Motion,
    fallback: bool,
    blind: bool,
    /// The registration could not tell the turn ([`icp::Registered::turn_blind`]).
    turn_blind: bool,
}

/// The source frame used at each step of the drive, and the frame whose pose gives the step's
/// motion and length (the kidnap's jump moves as the drive did, unseen by the filter).
fn plan(source: &ScanSource, kidnap: Option<(i32, usize)>) -> Result<(Vec<usize>, Option<usize>)> {
    let n = source.frames.len();
    let Some((frame, offset)) = kidnap else {
        return Ok(((0..n).collect(), None));
    };
    let k =
        source.frames.iter().position(|f| f.0 == frame).ok_or_else(|| {
            Error::Usage(format!("kidnap at frame {frame}: sequence {} has no such frame", source.seq))
        })?;
    if k == 0 || k + offset >= n || offset == 0 {
        return Err(Error::Usage(format!(
            "kidnap at frame {frame} by {offset} frames: needs a frame before it and a scan {offset} frames after it"
        )));
    }
    Ok(((0..k).chain(k + offset..n).collect(), Some(k)))
}

/// Track the drive of `job`.
pub fn track(job: &TrackJob) -> Result<Tracked> {
    if let Scorer::Opal { model, .. } = &job.scorer {
        check_model(job.index, model)?;
    }
    let (used, jump) = plan(job.source, job.kidnap)?;
    let proj = index_projection(job.index);
    let mut t = TrackTimings::default();
    let t0 = Instant::now();
    let db_xy: Vec<[f64; 2]> = job.index.tiles.iter().map(|tile| proj.project_unchecked(tile.lat, tile.lon)).collect();
    let graph = RoadGraph::build(&db_xy);
    t.graph = t0.elapsed().as_secs_f64();
    let truth = truths(job.source, &proj);
    let frames = score_and_move(job, &used, jump, &mut t)?;
    let unit = median_spread(frames.iter().map(|f| f.top.as_slice())).unwrap_or(1.0);
    let follow = |temperature: f64, t: &mut TrackTimings| {
        let cfg = FilterConfig {
            particles: job.particles,
            switch_ratio: job.switch_ratio,
            ..FilterConfig::new(temperature, job.seed)
        };
        follow(&graph, &frames, cfg, t)
    };
    let fit = match job.temperature {
        Temperature::Fit => {
            let truth_at: Vec<[f64; 2]> =
                used.iter().map(|&k| truth.xy[k]).collect::<Option<_>>().ok_or_else(|| {
                    Error::Usage("fitting the temperature needs every frame's true position (a trajectory)".into())
                })?;
            fit_by_filter(unit, &truth_at, |temp| follow(temp, &mut TrackTimings::default()))
        }
        _ => None,
    };
    let temperature = match (job.temperature, &fit) {
        (Temperature::Given(v), _) => v,
        (_, Some(f)) => f.temperature,
        _ => unit * DEFAULT_TEMPERATURE_SHARE,
    };
    let estimates = follow(temperature, &mut t);
    let rows = rows_of(job.source, &frames, estimates, &used, &truth, &db_xy, &proj);
    let metrics = metrics_of(&rows, &used, jump, &truth, job.kidnap);
    let motions: Vec<Motion> = frames.iter().skip(1).map(|f| f.motion).collect();
    let drift = match (job.drift_against.as_ref().or(truth.planar.as_ref()), jump) {
        (Some(p), None) => drift(&motions, p),
        _ => None,
    };
    Ok(Tracked { rows, metrics, temperature, fit, drift, graph_nodes: graph.len(), timings: t })
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The temperature of the grid around `unit` under which `run` (the filter over the drive)
/// keeps the most frames within 5 m of `truth`.
fn fit_by_filter(unit: f64, truth: &[[f64; 2]], run: impl Fn(f64) -> Vec<Option<Estimate>>) -> Option<Fit> {
    let tried = temperature_grid(unit)
        .into_iter()
        .map(|temp| {
            let est = run(temp);
            let near = est.iter().zip(truth).filter(|(e, p)| e.is_some_and(|e| dist(e.xy, **p) <= 5.0)).count();
            [temp, near as f64 / est.len() as f64]
        })
        .collect();
    best_of(tried)
}

/// A row per step of the drive: its estimate, the single-scan top-1 and, with the truth, both
/// errors (infinite where there is no estimate).
fn rows_of(
    source: &ScanSource,
    frames: &[Frame],
    estimates: Vec<Option<Estimate>>,
    used: &[usize],
    truth: &Truths,
    db_xy: &[[f64; 2]],
    proj: &Projection,
) -> Vec<TrackRow> {
    let mut rows = Vec::with_capacity(frames.len());
    for (i, (f, est)) in frames.iter().zip(estimates).enumerate() {
        let k = used[i];
        let single_xy = f.top.first().filter(|s| s.1.is_finite()).map(|s| db_xy[s.0]);
        let truth_xy = truth.xy[k];
        let err = |p: Option<[f64; 2]>| truth_xy.zip(p).map(|(a, b)| dist(a, b));
        let xy = est.map(|e| e.xy);
        rows.push(TrackRow {
            frame: source.frames[i].0,
            scan_frame: source.frames[k].0,
            points: f.points,
            xy,
            lat_lon: xy.map(|p| proj.unproject(p[0], p[1])).map(|(a, b)| [a, b]),
            heading: est.map(|e| e.heading),
            confidence: est.map_or(0.0, |e| e.confidence),
            single_xy,
            truth_xy,
            error_m: truth_xy.map(|_| err(xy).unwrap_or(f64::INFINITY)),
            single_error_m: truth_xy.map(|_| err(single_xy).unwrap_or(f64::INFINITY)),
            odometry_fallback: f.fallback,
            odometry_blind: f.blind,
            odometry: f.motion,
        });
    }
    rows
}

/// The drive's figures, when every row has its true position. The metres driven count the
/// kidnap's jump as the step the drive made there.
fn metrics_of(
    rows: &[TrackRow],
    used: &[usize],
    jump: Option<usize>,
    truth: &Truths,
    kidnap: Option<(i32, usize)>,
) -> Option<TrackMetrics> {
    rows.iter().all(|r| r.truth_xy.is_some()).then(|| {
        let mut driven = vec![0.0];
        for i in 1..rows.len() {
            let (a, b) = if Some(i) == jump { (i - 1, i) } else { (used[i - 1], used[i]) };
            let (p, q) = (truth.xy[a].unwrap(), truth.xy[b].unwrap());
            driven.push(driven[i - 1] + dist(p, q));
        }
        let frames: Vec<i32> = rows.iter().map(|r| r.frame).collect();
        let e: Vec<f64> = rows.iter().map(|r| r.error_m.unwrap()).collect();
        let s: Vec<f64> = rows.iter().map(|r| r.single_error_m.unwrap()).collect();
        TrackMetrics::of(&frames, &e, &s, &driven, jump.zip(kidnap.map(|k| k.1)))
    })
}

/// The filter run over `frames`: each frame's estimate; the time per frame added to `t`. A scan
/// with fewer than [`SPARSE_POINTS`] points only moves the belief.
fn follow(graph: &RoadGraph, frames: &[Frame], cfg: FilterConfig, t: &mut TrackTimings) -> Vec<Option<Estimate>> {
    let mut filter = Filter::new(graph, cfg);
    frames
        .iter()
        .map(|f| {
            let t0 = Instant::now();
            let measured = (f.points >= SPARSE_POINTS).then_some(f.top.as_slice());
            let e = filter.step(f.motion, measured);
            t.filter_per_frame.push(t0.elapsed().as_secs_f64());
            e
        })
        .collect()
}

/// The true positions (index frame) and, with headings, planar poses of the source's frames.
struct Truths {
    xy: Vec<Option<[f64; 2]>>,
    planar: Option<Vec<Planar>>,
}

fn truths(source: &ScanSource, proj: &Projection) -> Truths {
    let xy: Vec<Option<[f64; 2]>> = source
        .frames
        .iter()
        .map(|f| source.positions.iter().find(|p| p.frame == f.0).map(|p| proj.project_unchecked(p.lat, p.lon)))
        .collect();
    let planar = xy
        .iter()
        .zip(&source.frames)
        .map(|(p, f)| {
            let yaw = source.headings.iter().find(|h| h.0 == f.0)?.1;
            p.map(|p| Planar { x: p[0], y: p[1], yaw })
        })
        .collect();
    Truths { xy, planar }
}

/// Every step's scan scored and the motion to it.
fn score_and_move(job: &TrackJob, used: &[usize], jump: Option<usize>, t: &mut TrackTimings) -> Result<Vec<Frame>> {
    let src = job.source;
    let progress = if job.verbose { Progress::new("frames", used.len() as u64) } else { Progress::hidden() };
    let mut out: Vec<Frame> = Vec::with_capacity(used.len());
    let (mut reference, mut odometer): (Option<icp::Prepared>, icp::Odometer) = (None, Default::default());
    let valid = match &job.scorer {
        Scorer::Opal { model, .. } => Some(model.valid()),
        Scorer::Baseline { .. } => None,
    };
    for (c, chunk) in used.chunks(FRAMES_PER_BATCH).enumerate() {
        let t0 = Instant::now();
        let raw: Vec<_> = chunk.par_iter().map(|&k| src.read(k)).collect::<Result<_>>()?;
        let t1 = Instant::now();
        let records: Vec<ScanRecord> = chunk
            .par_iter()
            .zip(&raw)
            .map(|(&k, raw)| {
                let data = src.preprocess(k, raw, job.options)?;
                Ok(ScanRecord::from_processed(&src.seq, src.frames[k].0, data, None, None))
            })
            .collect::<Result<_>>()?;
        let t2 = Instant::now();
        let tops = score(job, valid.as_ref(), &records, t)?;
        t.preprocess += (t2 - t1).as_secs_f64();
        t.read += (t1 - t0).as_secs_f64();
        let t3 = Instant::now();
        let prepared: Vec<Option<icp::Prepared>> = match job.odometry {
            Odometry::Scans => raw.par_iter().map(|r| Some(icp::Prepared::new(&r.points))).collect(),
            Odometry::Poses(_) => raw.iter().map(|_| None).collect(),
        };
        for (j, ((&k, top), prep)) in chunk.iter().zip(tops).zip(prepared).enumerate() {
            let i = c * FRAMES_PER_BATCH + j;
            let (motion, fallback, blind, turn_blind) = match (&job.odometry, prep) {
                (_, Some(prep)) if i == 0 => {
                    reference = Some(prep);
                    (Motion::STILL, false, false, false)
                }
                _ if i == 0 => (Motion::STILL, false, false, false),
                (Odometry::Poses(p), _) => {
                    let (a, b) = if Some(i) == jump { (i - 1, i) } else { (used[i - 1], k) };
                    (Motion::between(p[a], p[b]), false, false, false)
                }
                (Odometry::Scans, Some(prep)) => {
                    let found = reference.as_ref().and_then(|r| odometer.next(&prep, r));
                    reference = Some(prep);
                    match found {
                        Some(r) => (Motion::of_transform(&r.pose), false, r.blind(), r.turn_blind()),
                        None => (Motion::of_transform(&odometer.last()), true, false, false),
                    }
                }
                (Odometry::Scans, None) => unreachable!("scans are prepared for scan odometry"),
            };
            out.push(Frame { points: records[j].cells.len(), top, motion, fallback, blind, turn_blind });
        }
        t.odometry += t3.elapsed().as_secs_f64();
        progress.inc(chunk.len() as u64);
    }
    progress.finish();
    stand_in_unmeasured(&mut out);
    if let Some(d) = job.drift {
        out.iter_mut().for_each(|f| f.motion = d.apply(f.motion));
    }
    Ok(out)
}

/// The share of the drive's typical step that is the noise of a step the scans could not measure.
pub const UNMEASURED_SD_SHARE: f64 = 0.5;
/// The noise of a turn the scans could not measure (radians; about 30°), enough for some of the
/// belief to take a junction's branches.
pub const UNMEASURED_TURN_SD: f64 = 0.5;

/// Where the scan registration failed or was blind to the horizontal motion, its distance is
/// only the prior's (the last motion again): replaced by the drive's typical step (the median
/// of its measured ones; the drive is tracked whole, so later steps count too) with broad noise
/// ([`UNMEASURED_SD_SHARE`] of it), so that the belief spreads along the road instead of
/// trusting a guess; nothing changes where no step was measured. Where it failed or was blind
/// to the turn, the turn is straight on with [`UNMEASURED_TURN_SD`].
fn stand_in_unmeasured(frames: &mut [Frame]) {
    for f in frames.iter_mut().skip(1).filter(|f| f.fallback || f.turn_blind) {
        f.motion.turn = 0.0;
        f.motion.unmeasured_turn_sd = Some(UNMEASURED_TURN_SD);
    }
    let mut measured: Vec<f64> =
        frames.iter().skip(1).filter(|f| !(f.fallback || f.blind)).map(|f| f.motion.metres.abs()).collect();
    if measured.is_empty() {
        return;
    }
    measured.sort_by(f64::total_cmp);
    let typical = measured[measured.len() / 2];
    for f in frames.iter_mut().skip(1).filter(|f| f.fallback || f.blind) {
        f.motion.metres = typical;
        f.motion.unmeasured_sd = Some(UNMEASURED_SD_SHARE * typical);
    }
}

/// The top-K of each scan; `valid` is the OPAL scorer's validation snapshot, taken once a drive.
fn score(
    job: &TrackJob,
    valid: Option<&Opal>,
    records: &[ScanRecord],
    t: &mut TrackTimings,
) -> Result<Vec<Vec<(usize, f32)>>> {
    match (&job.scorer, valid) {
        (Scorer::Opal { search, device, .. }, Some(model)) => {
            let t0 = Instant::now();
            let desc = scan_descriptors(model, records, 0, device);
            let t1 = Instant::now();
            let top = job.index.search(&desc, TOP_K, *search, device)?;
            t.describe += (t1 - t0).as_secs_f64();
            t.search += t1.elapsed().as_secs_f64();
            Ok(top)
        }
        (Scorer::Opal { .. }, None) => unreachable!("the OPAL scorer's snapshot is taken before the frames"),
        (Scorer::Baseline { method, cfg, db }, _) => {
            let t0 = Instant::now();
            let q = cfg.scans(*method, records);
            let t1 = Instant::now();
            let cfg = BaselineConfig { candidates: Some(cfg.candidates(*method, TOP_K).max(TOP_K)), ..*cfg };
            let top = baseline::rank(*method, &cfg, &q, db, TOP_K, &Progress::hidden());
            t.describe += (t1 - t0).as_secs_f64();
            t.search += t1.elapsed().as_secs_f64();
            Ok(top)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(metres: f64, fallback: bool, blind: bool) -> Frame {
        let motion = Motion { metres, turn: 0.1, ..Motion::STILL };
        Frame { points: 1000, top: Vec::new(), motion, fallback, blind, turn_blind: blind }
    }

    #[test]
    fn unmeasured_steps_take_the_median_measured_one_with_broad_noise() {
        let mut frames =
            vec![frame(0.0, false, false), frame(0.2, false, true), frame(3.0, false, false), frame(5.0, false, false)];
        frames.extend([frame(4.0, false, false), frame(-1.0, true, false)]);
        stand_in_unmeasured(&mut frames);
        let got: Vec<(f64, Option<f64>)> = frames.iter().map(|f| (f.motion.metres, f.motion.unmeasured_sd)).collect();
        // measured: 3, 5, 4 (the first frame has no step); median 4
        let want = [(0.0, None), (4.0, Some(2.0)), (3.0, None), (5.0, None), (4.0, None), (4.0, Some(2.0))];
        assert_eq!(got, want);
        // with no step measured, nothing to go by: unchanged
        let mut blind = vec![frame(0.0, false, false), frame(0.3, false, true)];
        stand_in_unmeasured(&mut blind);
        assert_eq!((blind[1].motion.metres, blind[1].motion.unmeasured_sd), (0.3, None));
        // a turn that was not measured is straight on with broad noise; a measured one stays
        let turns: Vec<(f64, Option<f64>)> =
            frames.iter().map(|f| (f.motion.turn, f.motion.unmeasured_turn_sd)).collect();
        let u = Some(UNMEASURED_TURN_SD);
        assert_eq!(turns, [(0.1, None), (0.0, u), (0.1, None), (0.1, None), (0.1, None), (0.0, u)]);
    }
}
