//! Build a tile database: positions (a trajectory, or 1 m road samples) -> the region and its
//! rendered mosaic -> one cropped tile per position -> Parquet (spec §4.3–§5).

use crate::consts::{MAX_EXTENT_M, REGION_MARGIN_M, TILE_SIZE_M};
use crate::error::{Error, Result};
use crate::geo::positions::Position;
use crate::geo::projection::Projection;
use crate::geo::utm::Zone;
use crate::map::footprints::Footprints;
use crate::map::mapdata::MapData;
use crate::map::mosaic::{Mosaic, Region};
use crate::map::multipolygon::Areas;
use crate::map::osm::{self, OsmData};
use crate::map::render::{read_box, render_data};
use crate::map::roads::sample_roads;
use crate::tiledb::{self, tile_id, Kind, Provenance, TileMeta, WriteSummary};
use crate::util::job::{claim, Claim, TILE_DATABASE};
use crate::util::output::{encode_planar_png, encode_rgb_png};
use crate::util::progress::Progress;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Where the tiles of a database come from.
#[derive(Debug, Clone)]
pub enum Tiles {
    /// One tile per given position (a trajectory, or a `--positions` list).
    At(Vec<Position>),
    /// The road database: 1 m samples along road ways.
    Roads {
        /// Sequence name written in the `seq` column.
        seq: String,
        /// Keep only samples at least this far inside the region (metres).
        inset: f64,
        /// Keep only samples within this distance (metres) of a trajectory.
        corridor: Option<(Vec<Position>, f64)>,
    },
}

/// A database to build.
#[derive(Debug, Clone)]
pub struct Job {
    pub osm: PathBuf,
    pub kind: Kind,
    pub tiles: Tiles,
    /// Projection origin; by default the midpoint of the positions' lat/lon bounding box.
    pub origin: Option<(f64, f64)>,
    /// Region; by default the positions' extent floored/ceiled to 100 m plus a 100 m margin.
    pub region: Option<Region>,
    /// How multipolygons become areas.
    pub areas: Areas,
    pub out: PathBuf,
    /// The files the positions were read from (an output over one is refused).
    pub inputs: Vec<PathBuf>,
    pub command_line: String,
    /// Stop at once, as a kill would, once this many parts are renamed into place: the
    /// fault-injection point of the kill tests (`OPAL_ABORT_AFTER_PARTS` in `opal-build`).
    pub abort_after_parts: Option<usize>,
}

/// What building a database did.
#[derive(Debug, Clone)]
pub struct Summary {
    pub tiles: usize,
    pub region: Region,
    pub origin: (f64, f64),
    pub write: WriteSummary,
    pub read_time: Duration,
    pub render_time: Duration,
    pub write_time: Duration,
    /// Road samples before the region / corridor filter (road databases).
    pub samples: Option<usize>,
}

/// The reference's region of points, with `margin` metres around their extent (floored/ceiled
/// to the tile size first).
fn region_around(xy: &[[f64; 2]], margin: f64) -> Result<Region> {
    let r = Region::around(xy).ok_or_else(|| Error::Usage("no positions to derive a region from".into()))??;
    let grow = (margin - REGION_MARGIN_M).max(0.0);
    let grow = (grow / TILE_SIZE_M).ceil() * TILE_SIZE_M;
    Region::new(r.xmin - grow, r.ymin - grow, r.xmax + grow, r.ymax + grow)
}

/// Latitude/longitude of the positions that have them.
fn latlons(p: &[Position]) -> Vec<(f64, f64)> {
    p.iter().filter(|p| p.east_north.is_none()).map(|p| (p.lat, p.lon)).collect()
}

/// Project positions, filling in lat/lon of east/north ones; errors name the frame.
fn place(proj: &Projection, positions: &mut [Position], what: &Path) -> Result<Vec<[f64; 2]>> {
    positions
        .iter_mut()
        .map(|p| match p.east_north {
            Some([e, n]) => {
                if e.abs() > MAX_EXTENT_M || n.abs() > MAX_EXTENT_M {
                    return Err(Error::Invalid {
                        path: what.into(),
                        msg: format!("frame {}: ({e}, {n}) is more than 25 km from the origin", p.frame),
                    });
                }
                (p.lat, p.lon) = proj.unproject(e, n);
                Ok([e, n])
            }
            None => proj
                .project(p.lat, p.lon)
                .map_err(|cause| Error::Invalid { path: what.into(), msg: format!("frame {}: {cause}", p.frame) }),
        })
        .collect()
}

/// Keep the points within `radius` of any of `track` (a grid of `radius`-sized cells).
fn near(track: &[[f64; 2]], radius: f64) -> impl Fn([f64; 2]) -> bool + '_ {
    let cell = radius.max(1.0);
    let key = move |p: [f64; 2]| ((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64);
    let mut grid: rustc_hash::FxHashMap<(i64, i64), Vec<[f64; 2]>> = Default::default();
    for &p in track {
        grid.entry(key(p)).or_default().push(p);
    }
    move |p| {
        let (i, j) = key(p);
        (i - 1..=i + 1).any(|a| {
            (j - 1..=j + 1).any(|b| {
                grid.get(&(a, b)).is_some_and(|v| v.iter().any(|q| (q[0] - p[0]).hypot(q[1] - p[1]) <= radius))
            })
        })
    }
}

/// Where a database lies: its projection, region and positions, before anything is read.
struct Plan {
    proj: Projection,
    origin: (f64, f64),
    region: Region,
    /// The positions of `Tiles::At`, or the corridor's track; lat/lon filled in.
    positions: Vec<Position>,
    /// Their East/North in `proj`.
    xy: Vec<[f64; 2]>,
}

fn plan(job: &Job) -> Result<Plan> {
    let mut positions = match &job.tiles {
        Tiles::At(p) => p.clone(),
        Tiles::Roads { corridor, .. } => corridor.as_ref().map(|c| c.0.clone()).unwrap_or_default(),
    };
    let origin = match job.origin {
        Some(o) => o,
        None => Projection::from_points(latlons(&positions)).map(|p| p.origin()).ok_or_else(|| {
            Error::Usage(
                "give a projection origin (and a region), or positions with lat/lon to derive them from".into(),
            )
        })?,
    };
    let proj = Projection::new(origin.0, origin.1);
    let xy = place(&proj, &mut positions, &job.osm)?;
    let region = match job.region {
        Some(r) => r,
        None => {
            let margin = match &job.tiles {
                Tiles::Roads { corridor: Some((_, m)), .. } => m + TILE_SIZE_M / 2.0,
                _ => REGION_MARGIN_M,
            };
            region_around(&xy, margin)?
        }
    };
    region.check_memory()?;
    Ok(Plan { proj, origin, region, positions, xy })
}

/// Build the database described by `job`.
pub fn build(job: &Job) -> Result<Summary> {
    Ok(build_all(std::slice::from_ref(job))?.remove(0))
}

/// Build the databases of `jobs`, all from one OSM file, reading it once for every
/// [`osm::region::MAX_REGIONS`] of them (each read keeps what their regions hold).
pub fn build_all(jobs: &[Job]) -> Result<Vec<Summary>> {
    if let Some(other) = jobs.iter().find(|j| j.osm != jobs[0].osm) {
        return Err(Error::Usage(format!(
            "one read serves databases of one OSM file, not of {} and {}",
            jobs[0].osm.display(),
            other.osm.display()
        )));
    }
    let plans: Vec<Plan> = jobs.iter().map(plan).collect::<Result<_>>()?;
    let _claims: Vec<Claim> = jobs
        .iter()
        .map(|j| {
            let inputs: Vec<&Path> =
                std::iter::once(j.osm.as_path()).chain(j.inputs.iter().map(|p| p.as_path())).collect();
            claim(&TILE_DATABASE, &j.out, &inputs)
        })
        .collect::<Result<_>>()?;
    let osm_sha256 = crate::util::hash::sha256_file(&jobs[0].osm)?;
    let mut out = Vec::with_capacity(jobs.len());
    for (jobs, plans) in jobs.chunks(osm::region::MAX_REGIONS).zip(plans.chunks(osm::region::MAX_REGIONS)) {
        let t0 = Instant::now();
        let boxes = plans.iter().map(|p| read_box(&p.proj, &p.region)).collect();
        let osm_data = osm::read_regions(&jobs[0].osm, &osm::region::Regions::new(boxes).expect("1 to 16 regions"))?;
        let read_time = t0.elapsed();
        for (job, plan) in jobs.iter().zip(plans) {
            out.push(finish(job, plan, &osm_data, &osm_sha256, read_time)?);
        }
    }
    Ok(out)
}

/// Render, crop and write one database of what was read.
fn finish(job: &Job, plan: &Plan, osm_data: &OsmData, osm_sha256: &str, read_time: Duration) -> Result<Summary> {
    let Plan { proj, origin, region, positions, xy } = plan;
    let t1 = Instant::now();
    let progress = Progress::new("render", (region.tiles_x() * region.tiles_y()) as u64);
    let (mosaic, map) = render_data(osm_data, proj, region, job.areas, &progress)?;
    progress.finish();
    let (metas, samples) = match &job.tiles {
        Tiles::At(_) => (train_tiles(job.kind, positions, xy, region)?, None),
        Tiles::Roads { seq, inset, corridor } => {
            let (metas, n) =
                road_tiles(osm_data, &map, proj, region, seq, *inset, corridor.as_ref().map(|c| (&xy[..], c.1)));
            if metas.is_empty() {
                return Err(Error::Invalid {
                    path: job.osm.clone(),
                    msg: format!(
                        "the road database is empty: no road samples in the region {region}{}",
                        if corridor.is_some() { " near the trajectory" } else { "" }
                    ),
                });
            }
            (metas, Some(n))
        }
    };
    let render_time = t1.elapsed();
    let t2 = Instant::now();
    let pictures = pictures(&mosaic).map_err(|e| Error::io(&job.out, e))?;
    let prov = Provenance {
        projection_origin: [origin.0, origin.1],
        region: [region.xmin, region.ymin, region.xmax, region.ymax],
        osm_file: job.osm.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        osm_sha256: osm_sha256.to_string(),
        tool: format!("opal-rs {}", env!("CARGO_PKG_VERSION")),
        command_line: job.command_line.clone(),
    };
    let progress = Progress::new("write", metas.len() as u64);
    let write = tiledb::write(
        &job.out,
        tiledb::write::Contents {
            kind: job.kind,
            tiles: &metas,
            mosaic: &mosaic,
            footprints: &Footprints::of(&map),
            prov: &prov,
            extras: &pictures,
        },
        &progress,
        job.abort_after_parts,
    )?;
    progress.finish();
    Ok(Summary {
        tiles: metas.len(),
        region: *region,
        origin: *origin,
        write,
        read_time,
        render_time,
        write_time: t2.elapsed(),
        samples,
    })
}

/// `mosaic.png` and `preview.png` of a database, encoded.
fn pictures(mosaic: &Mosaic) -> std::io::Result<Vec<(String, Vec<u8>)>> {
    let raw = encode_planar_png(mosaic.width, mosaic.height, &mosaic.data)?;
    let (w, h, rgb) = crate::map::preview::render(mosaic);
    Ok(vec![("mosaic.png".into(), raw), ("preview.png".into(), encode_rgb_png(w, h, &rgb)?)])
}

/// One tile per position; every position must lie inside the region.
fn train_tiles(kind: Kind, positions: &[Position], xy: &[[f64; 2]], region: &Region) -> Result<Vec<TileMeta>> {
    positions
        .iter()
        .zip(xy)
        .enumerate()
        .map(|(i, (p, &[east, north]))| {
            if !(region.xmin..=region.xmax).contains(&east) || !(region.ymin..=region.ymax).contains(&north) {
                return Err(Error::Usage(format!(
                    "seq {} frame {}: position ({east:.2}, {north:.2}) m lies outside the region {region}",
                    p.seq, p.frame
                )));
            }
            let frame = if kind == Kind::Db { -1 } else { p.frame };
            Ok(TileMeta {
                tile_id: tile_id(kind, &p.seq, frame, i as u64),
                kind,
                seq: p.seq.clone(),
                frame,
                lat: p.lat,
                lon: p.lon,
                east,
                north,
            })
        })
        .collect()
}

/// The road database of the region: 1 m samples in the UTM zone of the region centre, kept if
/// they lie `inset` metres inside the region (and near the corridor's track, if any).
fn road_tiles(
    osm: &OsmData,
    map: &MapData,
    proj: &Projection,
    region: &Region,
    seq: &str,
    inset: f64,
    corridor: Option<(&[[f64; 2]], f64)>,
) -> (Vec<TileMeta>, usize) {
    let (clat, clon) = proj.unproject((region.xmin + region.xmax) / 2.0, (region.ymin + region.ymax) / 2.0);
    let samples = sample_roads(osm, map, Zone::of(clat, clon), 1.0);
    let near_track = corridor.map(|(track, radius)| near(track, radius));
    let mut out = Vec::new();
    for (i, s) in samples.iter().enumerate() {
        let [east, north] = proj.project_unchecked(s.lat, s.lon);
        let inside = east >= region.xmin + inset
            && east <= region.xmax - inset
            && north >= region.ymin + inset
            && north <= region.ymax - inset;
        if !inside || near_track.as_ref().is_some_and(|f| !f([east, north])) {
            continue;
        }
        out.push(TileMeta {
            tile_id: tile_id(Kind::Db, seq, -1, i as u64),
            kind: Kind::Db,
            seq: seq.to_string(),
            frame: -1,
            lat: s.lat,
            lon: s.lon,
            east,
            north,
        });
    }
    (out, samples.len())
}
