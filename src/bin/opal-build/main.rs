//! `opal-build`: build OPAL map databases from OpenStreetMap extracts.

#[path = "../common/alloc.rs"]
mod alloc;
#[path = "../common/exit.rs"]
mod exit;
mod simulate;
mod tiles;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use opal::geo::positions::{self, seq_from_path, Anchor, Position};
use opal::geo::projection::Projection;
use opal::map::mosaic::Region;
use opal::map::multipolygon::Areas;
use opal::shards::Layout;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(name = "opal-build", version, about = "Build OPAL map databases from OpenStreetMap extracts")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Rasterise OSM into 3-channel class tiles (areas / ways / nodes, 0.5 m per pixel).
    ///
    /// With --mosaic: render a region (--origin, --bbox) to a class mosaic PNG. With --out and
    /// --mode: build a tile database (Parquet): `train` tiles at every frame of a trajectory, or
    /// the `db` test database of tiles every 1 m along roads.
    Tiles(Box<tiles::TilesArgs>),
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
    Simulate(Box<simulate::SimulateArgs>),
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
struct ReplicateArgs {
    /// The extract to copy (.osm.pbf).
    #[arg(value_name = "IN.osm.pbf")]
    input: PathBuf,
    /// Copies to write.
    #[arg(long, value_name = "N")]
    copies: usize,
    /// The file to write.
    #[arg(long, value_name = "OUT.osm.pbf")]
    out: PathBuf,
}

fn replicate(a: ReplicateArgs) -> Result<()> {
    let r = opal::map::osm::replicate::replicate(&a.input, &a.out, a.copies)?;
    println!(
        "wrote {}: {} copies, {} nodes, {} ways, {} relations, {:.1} MB, {}",
        a.out.display(),
        a.copies,
        r.nodes,
        r.ways,
        r.relations,
        r.bytes as f64 / 1e6,
        r.bounds
    );
    Ok(())
}

/// An OSM extract and the region of it a command works on.
#[derive(Args)]
struct MapRegion {
    /// OSM extract: .osm.pbf or .osm XML.
    #[arg(long, value_name = "FILE")]
    osm: PathBuf,
    /// Projection origin, degrees.
    #[arg(long, value_name = "LAT,LON", allow_hyphen_values = true)]
    origin: String,
    /// Region in metres East/North of the origin (sides multiples of 100 m), e.g.
    /// --bbox=-400,-400,400,400.
    #[arg(long, value_name = "XMIN,YMIN,XMAX,YMAX", allow_hyphen_values = true)]
    bbox: String,
    /// How multipolygon relations become areas: `reference` (the reference's parser, for
    /// parity) or `osmium` (OSM's rules: empty roles are outer, the geometry decides the holes,
    /// old-style multipolygons, polygons with holes).
    #[arg(long, value_enum, default_value = "reference")]
    areas: Areas,
}

#[derive(Args)]
struct AgreementArgs {
    #[command(flatten)]
    map: MapRegion,
    /// Dataset root (KITTI layout): ROOT/sequences/SS/ with velodyne/, labels/ and kitti_SS.csv.
    #[arg(long, value_name = "ROOT")]
    scans: PathBuf,
    /// Sequence name, e.g. 07.
    #[arg(long, value_name = "SS")]
    seq: String,
    /// Also write the figures as JSON here.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

fn agreement(args: AgreementArgs) -> Result<()> {
    let (lat, lon) = origin_of(&args.map.origin)?;
    let proj = Projection::new(lat, lon);
    let region = region_of(&args.map.bbox)?;
    let osm = opal::map::osm::read_regions(&args.map.osm, &opal::map::render::read_regions_of(&proj, &region))?;
    let map = opal::map::mapdata::MapData::build(&osm, &proj, region.rect(), args.map.areas)?;
    let footprints = opal::map::footprints::Footprints::of(&map);
    let dir = args.scans.join("sequences").join(&args.seq);
    let a = opal::eval::baseline::agreement::drive_agreement(&footprints, &proj, &dir, &args.seq)?;
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&a)? + "\n";
        opal::util::output::write_atomic(path, |w| std::io::Write::write_all(w, text.as_bytes()))?;
    }
    println!("{a}");
    Ok(())
}

#[derive(Args)]
struct ShardsArgs {
    /// A tile database folder (from `opal-build tiles --out`); repeat for several.
    #[arg(long = "tiles", value_name = "DB_DIR", required = true)]
    tiles: Vec<PathBuf>,
    /// Root of the scans (KITTI: ROOT/sequences/SS/velodyne; KITTI-360: ROOT/data_3d_raw/SEQ/...).
    #[arg(long, value_name = "ROOT", requires = "sequences")]
    scans: Option<PathBuf>,
    /// Folder layout of --scans.
    #[arg(long, value_enum, default_value = "kitti")]
    layout: Layout,
    /// Sequences to shard, comma-separated, e.g. 00,07.
    #[arg(long, value_name = "SEQS", value_delimiter = ',')]
    sequences: Vec<String>,
    /// Trajectory CSVs giving each frame's position (and heading); matched to sequences by
    /// the file name's trailing digits (kitti_00.csv -> 00). Repeat for several.
    #[arg(long, value_name = "CSV")]
    trajectory: Vec<PathBuf>,
    /// Label folder name beside velodyne/ (labels, pred_labels, predictions; KITTI-360: pred =
    /// ROOT/SEQ_pred), or `none` to set every label to 0.
    #[arg(long, value_name = "FOLDER|none", default_value = "labels")]
    labels: String,
    /// Drop the moving-object classes before anything else ("w/o moving objects" ablation).
    #[arg(long)]
    drop_moving: bool,
    /// Output folder of the shard set.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Frames per scan shard.
    #[arg(long, value_name = "N", default_value_t = opal::shards::FRAMES_PER_SHARD)]
    frames_per_shard: usize,
    /// Tiles per tile shard.
    #[arg(long, value_name = "N", default_value_t = opal::shards::TILES_PER_SHARD)]
    tiles_per_shard: usize,
}

/// Where tiles (or simulated scans) are: one source of positions.
#[derive(Args)]
struct PositionArgs {
    /// Positions: a trajectory CSV with a header holding frame,lat_deg,lon_deg (OPAL's
    /// kitti_XX.csv), or a plain lat,lon CSV with or without a header.
    /// `tiles --out` takes several, one database each.
    #[arg(long, value_name = "CSV", group = "source")]
    trajectory: Vec<PathBuf>,
    /// Positions: KITTI odometry poses (poses/XX.txt), with --kitti-calib and --anchor.
    #[arg(long, value_name = "POSES.txt", group = "source", requires_all = ["kitti_calib", "anchor"])]
    kitti_poses: Option<PathBuf>,
    /// KITTI odometry calib.txt (its Tr line: Velodyne -> camera 0).
    #[arg(long, value_name = "CALIB.txt")]
    kitti_calib: Option<PathBuf>,
    /// Geo-anchor of frame 0: a trajectory CSV (its frame-0 row) or LAT,LON,ALT,YAW (optionally ,PITCH,ROLL)
    /// (radians, yaw counter-clockwise from East) of the frame-0 Velodyne pose.
    #[arg(long, value_name = "CSV_OR_POSE", allow_hyphen_values = true)]
    anchor: Option<String>,
    /// Positions: a KITTI raw / KITTI-360 OXTS folder (oxts/ with data/*.txt), with --imu-to-velo.
    #[arg(long, value_name = "DIR", group = "source", requires = "imu_to_velo")]
    oxts: Option<PathBuf>,
    /// calib_imu_to_velo.txt for --oxts.
    #[arg(long, value_name = "FILE")]
    imu_to_velo: Option<PathBuf>,
    /// Positions: a CSV of lat,lon or (header `east,north`) metres in the region's projection.
    #[arg(long, value_name = "CSV", group = "source")]
    positions: Option<PathBuf>,
    /// Drop the first data row of a positions CSV, as the reference's loader does by accident.
    #[arg(long)]
    skip_first_row: bool,
}

fn numbers(s: &str, n: usize, what: &str) -> Result<Vec<f64>> {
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

fn origin_of(s: &str) -> Result<(f64, f64)> {
    let o = numbers(s, 2, "--origin")?;
    if o[0].abs() > 90.0 || o[1].abs() > 180.0 {
        bail!("--origin {s}: latitude must be within ±90 and longitude within ±180");
    }
    Ok((o[0], o[1]))
}

fn region_of(s: &str) -> Result<Region> {
    let b = numbers(s, 4, "--bbox")?;
    Ok(Region::new(b[0], b[1], b[2], b[3])?)
}

/// The positions named on the command line, if any, and the file they came from; their sequence
/// is `seq`, else the trailing digits of the file's name.
fn read_positions(args: &PositionArgs, seq: Option<&str>) -> Result<Option<(PathBuf, Vec<Position>)>> {
    let seq = |p: &std::path::Path| seq.map_or_else(|| seq_from_path(p), str::to_string);
    if args.trajectory.len() > 1 {
        bail!("--trajectory given {} times: only `tiles --out` takes several", args.trajectory.len());
    }
    Ok(Some(if let Some(p) = args.trajectory.first().or(args.positions.as_ref()) {
        (p.clone(), positions::read_csv(p, &seq(p), args.skip_first_row)?)
    } else if let Some(p) = &args.kitti_poses {
        let anchor = Anchor::parse(args.anchor.as_deref().unwrap_or_default())?;
        (p.clone(), positions::read_kitti_poses(p, args.kitti_calib.as_deref().unwrap(), &anchor, &seq(p))?)
    } else if let Some(d) = &args.oxts {
        let name = d.parent().filter(|_| d.ends_with("oxts")).unwrap_or(d);
        (d.clone(), positions::read_oxts(d, args.imu_to_velo.as_deref().unwrap(), &seq(name))?)
    } else {
        return Ok(None);
    }))
}

fn shards(args: ShardsArgs) -> Result<()> {
    use opal::shards::{find_scans, Job as ShardJob, Labels};
    let t0 = Instant::now();
    let layout = args.layout;
    let labels = if args.labels == "none" { Labels::None } else { Labels::Folder(args.labels.clone()) };
    let mut scans = Vec::new();
    // a trajectory matched to no sequence would leave its scans without positions, silently
    if let Some(t) = args.trajectory.iter().find(|t| !args.sequences.contains(&seq_from_path(t))) {
        bail!(
            "--trajectory {} is of sequence {:?} (the digits its name ends with), but --sequences are {:?}",
            t.display(),
            seq_from_path(t),
            args.sequences
        );
    }
    if let Some(root) = &args.scans {
        for seq in &args.sequences {
            let mut src = find_scans(root, layout, seq, &labels)?;
            if let Some(t) = args.trajectory.iter().find(|t| seq_from_path(t) == *seq) {
                src.positions = positions::read_csv(t, seq, false)?;
                src.headings = positions::read_headings(t)?;
            }
            scans.push(src);
        }
    }
    let job = ShardJob {
        out: args.out.clone(),
        tile_dbs: args.tiles.clone(),
        scans,
        inputs: args.scans.iter().chain(&args.trajectory).cloned().collect(),
        layout: args.scans.as_ref().map(|_| layout),
        labels,
        options: opal::scan::lidar::Options { drop_moving: args.drop_moving },
        frames_per_shard: args.frames_per_shard,
        tiles_per_shard: args.tiles_per_shard,
        // the tests' fault-injection point: stop after N shards, as a killed run would
        abort_after: std::env::var("OPAL_ABORT_AFTER_SHARDS").ok().and_then(|v| v.parse().ok()),
    };
    let s = opal::shards::build(&job)?;
    if s.sets == 0 && !job.scans.is_empty() && !job.tile_dbs.is_empty() {
        eprintln!(
            "opal-build: warning: no training pairs and no evaluation sets: pairs need a train database of the \
             scans' sequence ({}), evaluation sets a road (db) database",
            args.sequences.join(", ")
        );
    }
    println!(
        "wrote {} shards ({} kept from an earlier run) to {}: {} frames, {} points ({} non-finite and {} moving \
         dropped), {} tiles, {:.1} MB, in {:.2} s",
        s.shards_written,
        s.shards_kept,
        args.out.display(),
        s.frames,
        s.points,
        s.dropped_non_finite,
        s.dropped_moving,
        s.tiles,
        s.bytes as f64 / 1e6,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// mimalloc: it keeps the per-scan buffers of the shard build for the next scan instead of
/// returning them to the kernel (the full KITTI 00 shard benchmark took 3.7 s with the system
/// allocator and 1.2 s with it, most of the difference page faults). The commands that read a
/// region of an OSM file return freed memory at once ([`alloc::Purge::AtOnce`]).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    opal::map::osm::quiet_reader_panics();
    let cli = Cli::parse();
    if matches!(cli.command, Command::Tiles(_) | Command::Simulate(_) | Command::Agreement(_)) {
        alloc::purge(alloc::Purge::AtOnce);
    }
    let result = match cli.command {
        Command::Tiles(args) => tiles::run(*args),
        Command::Shards(args) => shards(args),
        Command::Simulate(args) => simulate::simulate(*args),
        Command::Agreement(args) => agreement(args),
        Command::Replicate(args) => replicate(args),
    };
    exit::exit("opal-build", result)
}
