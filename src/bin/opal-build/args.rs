//! The command line of `opal-build`: its commands and their arguments, and the reading of the
//! arguments' values (origins, regions, positions).

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use opal::geo::positions::{self, seq_from_path, Anchor, Position};
use opal::map::mosaic::Region;
use opal::map::multipolygon::Areas;
use opal::shards::Layout;
use opal::sim::config::WorldConfig;
use opal::sim::drive::KITTI_LATERAL;
use opal::tiledb::Kind;
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "opal-build", version, about = "Build OPAL map databases from OpenStreetMap extracts")]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Command,
}

#[derive(Subcommand)]
pub(crate) enum Command {
    /// Rasterise OSM into 3-channel class tiles (areas / ways / nodes, 0.5 m per pixel).
    ///
    /// With --mosaic: render a region (--origin, --bbox) to a class mosaic PNG. With --out and
    /// --mode: build a tile database (Parquet): `train` tiles at every frame of a trajectory, or
    /// the `db` test database of tiles every 1 m along roads.
    Tiles(Box<TilesArgs>),
    /// Pre-process LiDAR scans and tile databases into Parquet training shards: per-point polar
    /// grid indices, features and labels, visibility masks, and the map sampling table.
    ///
    /// Without --scans only the tile shards of the databases are written. A rerun keeps the
    /// shards that are complete and unchanged and rebuilds the rest.
    Shards(ShardsArgs),
    /// Simulate a labelled LiDAR drive through a 3-D world built from an OSM extract: KITTI
    /// HDL-64E scans with SemanticKITTI labels, in the KITTI odometry layout that `tiles` and
    /// `shards` read (ROOT/sequences/SS/velodyne, labels, poses.txt, calib.txt, kitti_SS.csv).
    ///
    /// The world is built over --bbox, and every pose must lie in it. The same inputs and seed
    /// give the same files; a rerun after an interruption keeps the frames already written and
    /// completes the rest.
    Simulate(Box<SimulateArgs>),
    /// How a labelled drive's building points agree with its map at the true poses, bin by bin:
    /// the scans' Building descriptors (1° wedges of the building points, turned by the
    /// trajectory's yaw) against the rays cast from the OSM footprints (360 bins, 50 m). Prints
    /// the shares of bins with a building on both sides, on the map only and in the scan only,
    /// and the median difference and share within 1 m where both have one.
    Agreement(AgreementArgs),
    /// Write a large PBF for tests and benchmarks: COPIES renumbered copies of a real extract,
    /// shifted on a grid (copy 0 where the extract is), sorted (nodes, ways, relations by id).
    Replicate(ReplicateArgs),
}

#[derive(Args)]
pub(crate) struct ReplicateArgs {
    /// The extract to copy (.osm.pbf).
    #[arg(value_name = "IN.osm.pbf")]
    pub(crate) input: PathBuf,
    /// Copies to write.
    #[arg(long, value_name = "N")]
    pub(crate) copies: usize,
    /// The file to write.
    #[arg(long, value_name = "OUT.osm.pbf")]
    pub(crate) out: PathBuf,
}

/// An OSM extract and the region of it a command works on.
#[derive(Args)]
pub(crate) struct MapRegion {
    /// OSM extract: .osm.pbf or .osm XML.
    #[arg(long, value_name = "FILE")]
    pub(crate) osm: PathBuf,
    /// Projection origin, degrees.
    #[arg(long, value_name = "LAT,LON", allow_hyphen_values = true)]
    pub(crate) origin: String,
    /// Region in metres East/North of the origin (sides multiples of 100 m), e.g.
    /// --bbox=-400,-400,400,400.
    #[arg(long, value_name = "XMIN,YMIN,XMAX,YMAX", allow_hyphen_values = true)]
    pub(crate) bbox: String,
    /// How multipolygon relations become areas: `reference` (the reference's parser, for
    /// parity) or `osmium` (OSM's rules: empty roles are outer, the geometry decides the holes,
    /// old-style multipolygons, polygons with holes).
    #[arg(long, value_enum, default_value = "reference")]
    pub(crate) areas: Areas,
}

#[derive(Args)]
pub(crate) struct AgreementArgs {
    #[command(flatten)]
    pub(crate) map: MapRegion,
    /// Dataset root (KITTI layout): ROOT/sequences/SS/ with velodyne/, labels/ and kitti_SS.csv.
    #[arg(long, value_name = "ROOT")]
    pub(crate) scans: PathBuf,
    /// Sequence name, e.g. 07.
    #[arg(long, value_name = "SS")]
    pub(crate) seq: String,
    /// Also write the figures as JSON here.
    #[arg(long, value_name = "FILE")]
    pub(crate) json: Option<PathBuf>,
}

#[derive(Args)]
pub(crate) struct ShardsArgs {
    /// A tile database folder (from `opal-build tiles --out`); repeat for several.
    #[arg(long = "tiles", value_name = "DB_DIR", required = true)]
    pub(crate) tiles: Vec<PathBuf>,
    /// Root of the scans (KITTI: ROOT/sequences/SS/velodyne; KITTI-360: ROOT/data_3d_raw/SEQ/...).
    #[arg(long, value_name = "ROOT", requires = "sequences")]
    pub(crate) scans: Option<PathBuf>,
    /// Folder layout of --scans.
    #[arg(long, value_enum, default_value = "kitti")]
    pub(crate) layout: Layout,
    /// Sequences to shard, comma-separated, e.g. 00,07.
    #[arg(long, value_name = "SEQS", value_delimiter = ',')]
    pub(crate) sequences: Vec<String>,
    /// Trajectory CSVs giving each frame's position (and heading); matched to sequences by
    /// the file name's trailing digits (kitti_00.csv -> 00). Repeat for several.
    #[arg(long, value_name = "CSV")]
    pub(crate) trajectory: Vec<PathBuf>,
    /// Label folder name beside velodyne/ (labels, pred_labels, predictions; KITTI-360: pred =
    /// ROOT/SEQ_pred), or `none` to set every label to 0.
    #[arg(long, value_name = "FOLDER|none", default_value = "labels")]
    pub(crate) labels: String,
    /// Drop the moving-object classes before anything else ("w/o moving objects" ablation).
    #[arg(long)]
    pub(crate) drop_moving: bool,
    /// Output folder of the shard set.
    #[arg(long, value_name = "DIR")]
    pub(crate) out: PathBuf,
    /// Frames per scan shard.
    #[arg(long, value_name = "N", default_value_t = opal::shards::FRAMES_PER_SHARD)]
    pub(crate) frames_per_shard: usize,
    /// Tiles per tile shard.
    #[arg(long, value_name = "N", default_value_t = opal::shards::TILES_PER_SHARD)]
    pub(crate) tiles_per_shard: usize,
}

/// Where tiles (or simulated scans) are: one source of positions.
#[derive(Args)]
pub(crate) struct PositionArgs {
    /// Positions: a trajectory CSV with a header holding frame,lat_deg,lon_deg (OPAL's
    /// kitti_XX.csv), or a plain lat,lon CSV with or without a header.
    /// `tiles --out` takes several, one database each.
    #[arg(long, value_name = "CSV", group = "source")]
    pub(crate) trajectory: Vec<PathBuf>,
    /// Positions: KITTI odometry poses (poses/XX.txt), with --kitti-calib and --anchor.
    #[arg(long, value_name = "POSES.txt", group = "source", requires_all = ["kitti_calib", "anchor"])]
    pub(crate) kitti_poses: Option<PathBuf>,
    /// KITTI odometry calib.txt (its Tr line: Velodyne -> camera 0).
    #[arg(long, value_name = "CALIB.txt")]
    pub(crate) kitti_calib: Option<PathBuf>,
    /// Geo-anchor of frame 0: a trajectory CSV (its frame-0 row) or LAT,LON,ALT,YAW (optionally ,PITCH,ROLL)
    /// (radians, yaw counter-clockwise from East) of the frame-0 Velodyne pose.
    #[arg(long, value_name = "CSV_OR_POSE", allow_hyphen_values = true)]
    pub(crate) anchor: Option<String>,
    /// Positions: a KITTI raw / KITTI-360 OXTS folder (oxts/ with data/*.txt), with --imu-to-velo.
    #[arg(long, value_name = "DIR", group = "source", requires = "imu_to_velo")]
    pub(crate) oxts: Option<PathBuf>,
    /// calib_imu_to_velo.txt for --oxts.
    #[arg(long, value_name = "FILE")]
    pub(crate) imu_to_velo: Option<PathBuf>,
    /// Positions: a CSV of lat,lon or (header `east,north`) metres in the region's projection.
    #[arg(long, value_name = "CSV", group = "source")]
    pub(crate) positions: Option<PathBuf>,
    /// Drop the first data row of a positions CSV, as the reference's loader does by accident.
    #[arg(long)]
    pub(crate) skip_first_row: bool,
}

#[derive(Args)]
pub(crate) struct TilesArgs {
    /// OSM extract: .osm.pbf or .osm XML (detected from the content).
    #[arg(long, value_name = "FILE")]
    pub(crate) osm: PathBuf,
    /// Projection origin, degrees, e.g. 49.0137,8.4251 (default: the midpoint of the positions'
    /// lat/lon bounding box).
    #[arg(long, value_name = "LAT,LON", allow_hyphen_values = true)]
    pub(crate) origin: Option<String>,
    /// Region in metres East/North of the origin; each side a multiple of 100 m, e.g.
    /// --bbox=-300,-300,300,300 (default: the positions' extent to 100 m plus a 100 m margin).
    #[arg(long, value_name = "XMIN,YMIN,XMAX,YMAX", allow_hyphen_values = true)]
    pub(crate) bbox: Option<String>,
    /// Output: raw class mosaic as RGB PNG (R = areas, G = ways, B = nodes; value = class index).
    #[arg(long, value_name = "OUT.png", conflicts_with = "out")]
    pub(crate) mosaic: Option<PathBuf>,
    /// Output: colour picture of the region with a legend (with --mosaic); with positions
    /// (--trajectory and the like), the drive over it in red with a scale bar.
    #[arg(long, value_name = "OUT.png", requires = "mosaic")]
    pub(crate) preview: Option<PathBuf>,
    /// Draw the map of a drive's --preview at 1/N of the mosaic's resolution (the legend stays).
    #[arg(long, value_name = "N", default_value_t = 1, requires = "preview")]
    pub(crate) preview_shrink: usize,
    /// Output folder of a tile database: tiles.parquet (or tiles-NNNNN.parquet parts),
    /// manifest.json, mosaic.png, preview.png. With several --trajectory or --around, one
    /// database each, all from one read of --osm: DIR must hold `{seq}`, which each one's
    /// sequence replaces (e.g. --out dbs/{seq}_train).
    #[arg(long, value_name = "DIR", requires = "mode")]
    pub(crate) out: Option<PathBuf>,
    /// Kind of database to build (with --out).
    #[arg(long, value_enum, requires = "out")]
    pub(crate) mode: Option<Kind>,
    #[command(flatten)]
    pub(crate) positions: PositionArgs,
    /// Sequence name (default: the trailing digits of the positions file's name, e.g. 00).
    #[arg(long)]
    pub(crate) seq: Option<String>,
    /// Road database: keep only samples at least M metres inside the region (50 keeps every
    /// tile fully inside).
    #[arg(long, value_name = "M", default_value_t = 0.0)]
    pub(crate) db_inset: f64,
    /// Road database: keep only samples near this trajectory CSV (see --margin); repeat for a
    /// database per trajectory (see --out).
    #[arg(long, value_name = "CSV")]
    pub(crate) around: Vec<PathBuf>,
    /// Corridor half-width in metres for --around.
    #[arg(long, value_name = "M", default_value_t = 50.0, requires = "around")]
    pub(crate) margin: f64,
    /// How multipolygon relations become areas: `reference` (the reference's parser, for
    /// parity) or `osmium` (OSM's rules: empty roles are outer, the geometry decides the holes,
    /// old-style multipolygons, polygons with holes).
    #[arg(long, value_enum, default_value = "reference")]
    pub(crate) areas: Areas,
}

#[derive(Args)]
pub(crate) struct SimulateArgs {
    #[command(flatten)]
    pub(crate) map: MapRegion,
    /// Dataset root: the sequence is written to ROOT/sequences/SS/ (KITTI odometry layout), or
    /// ROOT/data_3d_raw/SS/, ROOT/labels/SS/, ROOT/data_poses/SS/ and ROOT/calibration/
    /// (KITTI-360).
    #[arg(long, value_name = "ROOT")]
    pub(crate) out: PathBuf,
    /// The folder layout to write.
    #[arg(long, value_enum, default_value = "kitti")]
    pub(crate) layout: opal::shards::Layout,
    /// Sequence name, e.g. 00.
    #[arg(long, value_name = "SS")]
    pub(crate) seq: String,
    /// Poses: a seeded drive of this many metres through the road graph, on the right lane.
    #[arg(long, value_name = "METRES", group = "source")]
    pub(crate) drive: Option<f64>,
    /// Metres between the poses of --drive.
    #[arg(long, value_name = "M", default_value_t = 1.0, requires = "drive")]
    pub(crate) step: f64,
    /// A fixed offset of the car right of the road's centre line, m (default: the car wanders
    /// across its road as KITTI's does, --lateral-*).
    #[arg(long, value_name = "M", requires = "drive")]
    pub(crate) lane_offset: Option<f64>,
    /// The car's mean offset right of the centre line, m (default: calibrated to KITTI 00's
    /// distances to its road database, scripts/calibrate_lateral.py).
    #[arg(long, value_name = "M", default_value_t = KITTI_LATERAL.mean_m, conflicts_with = "lane_offset")]
    pub(crate) lateral_mean: f64,
    /// The offset's standard deviation, m (default: calibrated to KITTI 00 likewise).
    #[arg(long, value_name = "M", default_value_t = KITTI_LATERAL.sd_m, conflicts_with = "lane_offset")]
    pub(crate) lateral_sd: f64,
    /// The offset's correlation length along the drive, m.
    #[arg(long, value_name = "M", default_value_t = KITTI_LATERAL.correlation_m, conflicts_with = "lane_offset")]
    pub(crate) lateral_correlation: f64,
    /// The drive stays this far inside the region's edges, m (the road database's inset).
    #[arg(long, value_name = "M", default_value_t = 50.0, requires = "drive")]
    pub(crate) inset: f64,
    /// The other sources of poses (one of these or --drive); headings from a trajectory's yaw
    /// where it has one, else from the direction of travel.
    #[command(flatten)]
    pub(crate) positions: PositionArgs,
    /// Seed of the drive, the world's random parts and the sensor noise.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// The LiDAR's calibration (one row per laser; default: KITTI's Velodyne HDL-64E S2, built
    /// in).
    #[arg(long, value_name = "CSV")]
    pub(crate) sensor: Option<PathBuf>,
    /// Write a picture of every Nth frame (--preview-every) here: its points over its tile.
    #[arg(long, value_name = "DIR")]
    pub(crate) preview: Option<PathBuf>,
    #[arg(long, value_name = "N", default_value_t = 10, requires = "preview")]
    pub(crate) preview_every: usize,
    /// Head angle between firings, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 0.18)]
    pub(crate) azimuth_step: f64,
    /// Largest range, m.
    #[arg(long, value_name = "M", default_value_t = 120.0)]
    pub(crate) max_range: f64,
    /// Standard deviation of the range noise, m.
    #[arg(long, value_name = "M", default_value_t = 0.02)]
    pub(crate) range_noise: f64,
    /// Share of points relabelled as a semantic segmenter confuses them (0..1).
    #[arg(long, value_name = "SHARE", default_value_t = 0.0)]
    pub(crate) label_noise: f64,
    /// No parked cars, unmapped objects or discrepancy: the world is the map.
    #[arg(long)]
    pub(crate) no_distractors: bool,
    /// Parked cars per 100 m of each side of residential, tertiary and secondary roads.
    #[arg(long, value_name = "N", default_value_t = WorldConfig::default().parked_cars_per_100m)]
    pub(crate) parked_cars: f64,
    /// Unmapped trees per 100 m of each side of urban roads.
    #[arg(long, value_name = "N", default_value_t = WorldConfig::default().unmapped_trees_per_100m)]
    pub(crate) unmapped_trees: f64,
    /// Unmapped poles per 100 m of each side of urban roads.
    #[arg(long, value_name = "N", default_value_t = WorldConfig::default().unmapped_poles_per_100m)]
    pub(crate) unmapped_poles: f64,
    /// Share of mapped buildings left out of the world.
    #[arg(long, value_name = "SHARE", default_value_t = WorldConfig::default().drop_buildings)]
    pub(crate) drop_buildings: f64,
    /// Share of mapped trees left out of the world.
    #[arg(long, value_name = "SHARE", default_value_t = WorldConfig::default().drop_trees)]
    pub(crate) drop_trees: f64,
    /// Relative standard deviation of building heights.
    #[arg(long, value_name = "SD", default_value_t = WorldConfig::default().height_jitter)]
    pub(crate) height_jitter: f64,
    /// Standard deviation per axis of a building's shift from its mapped footprint, m.
    #[arg(long, value_name = "M", default_value_t = WorldConfig::default().footprint_offset_m)]
    pub(crate) footprint_offset: f64,
    /// Standard deviation of each footprint corner's own move (shape error), m.
    #[arg(long, value_name = "M", default_value_t = WorldConfig::default().footprint_shape_m)]
    pub(crate) footprint_shape: f64,
    /// Buildings the map lacks, per 100 m of each side of urban roads.
    #[arg(long, value_name = "N", default_value_t = WorldConfig::default().unmapped_buildings_per_100m)]
    pub(crate) unmapped_buildings: f64,
    /// Share of urban road sides lined by a fence, wall or hedge the map lacks (0..1).
    #[arg(long, value_name = "SHARE", default_value_t = WorldConfig::default().unmapped_barriers)]
    pub(crate) unmapped_barriers: f64,
    /// Root mean square grade of the terrain the map has no heights for (0.01: 1 %).
    #[arg(long, value_name = "SHARE", default_value_t = WorldConfig::default().terrain_grade)]
    pub(crate) terrain_grade: f64,
    /// Wavelength of the terrain's waves, m.
    #[arg(long, value_name = "M", default_value_t = WorldConfig::default().terrain_wavelength_m)]
    pub(crate) terrain_wavelength: f64,
    /// No map-world discrepancy (buildings and trees where and as mapped, none the map lacks,
    /// flat ground);
    /// parked cars and unmapped trees and poles stay.
    #[arg(long)]
    pub(crate) no_discrepancy: bool,
    /// Height of a building without height tags, m.
    #[arg(long, value_name = "M", default_value_t = WorldConfig::default().building_m)]
    pub(crate) building_height: f64,
    /// Height of a storey, m.
    #[arg(long, value_name = "M", default_value_t = WorldConfig::default().storey_m)]
    pub(crate) storey: f64,
    /// Width of a lane, m.
    #[arg(long, value_name = "M", default_value_t = WorldConfig::default().lane_m)]
    pub(crate) lane_width: f64,
}

pub(crate) fn numbers(s: &str, n: usize, what: &str) -> Result<Vec<f64>> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{what} {s:?}: expected {n} comma-separated numbers"))?;
    if v.len() != n || v.iter().any(|x| !x.is_finite()) {
        bail!("{what} {s:?}: expected {n} comma-separated finite numbers");
    }
    Ok(v)
}

pub(crate) fn origin_of(s: &str) -> Result<(f64, f64)> {
    let o = numbers(s, 2, "--origin")?;
    if o[0].abs() > 90.0 || o[1].abs() > 180.0 {
        bail!("--origin {s}: latitude must be within ±90 and longitude within ±180");
    }
    Ok((o[0], o[1]))
}

pub(crate) fn region_of(s: &str) -> Result<Region> {
    let b = numbers(s, 4, "--bbox")?;
    Ok(Region::new(b[0], b[1], b[2], b[3])?)
}

/// The positions named on the command line, if any, and the file they came from; their sequence
/// is `seq`, else the trailing digits of the file's name.
pub(crate) fn read_positions(args: &PositionArgs, seq: Option<&str>) -> Result<Option<(PathBuf, Vec<Position>)>> {
    let seq = |p: &std::path::Path| seq.map_or_else(|| seq_from_path(p), str::to_string);
    if args.trajectory.len() > 1 {
        bail!("--trajectory given {} times: only `tiles --out` takes several", args.trajectory.len());
    }
    Ok(Some(if let Some(p) = args.trajectory.first().or(args.positions.as_ref()) {
        (p.clone(), positions::read_csv(p, &seq(p), args.skip_first_row)?)
    } else if let Some(p) = &args.kitti_poses {
        let anchor = Anchor::parse(args.anchor.as_deref().unwrap_or_default()).context("--anchor")?;
        (p.clone(), positions::read_kitti_poses(p, args.kitti_calib.as_deref().unwrap(), &anchor, &seq(p))?)
    } else if let Some(d) = &args.oxts {
        let name = d.parent().filter(|_| d.ends_with("oxts")).unwrap_or(d);
        (d.clone(), positions::read_oxts(d, args.imu_to_velo.as_deref().unwrap(), &seq(name))?)
    } else {
        return Ok(None);
    }))
}
