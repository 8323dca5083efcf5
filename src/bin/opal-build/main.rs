//! `opal-build`: build OPAL map databases from OpenStreetMap extracts.

mod simulate;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use opal::geo::projection::Projection;
use opal::map::mosaic::Region;
use opal::map::render::render_file;
use opal::shards::Layout;
use opal::tiledb::build::{build, Job, Tiles};
use opal::tiledb::positions::{self, seq_from_path, Anchor, Position};
use opal::tiledb::Kind;
use opal::util::output::{encode_planar_png, encode_rgb_png};
use opal::util::progress::Progress;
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
    let map = opal::map::mapdata::MapData::build(&osm, &proj, region.rect())?;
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

#[derive(Args)]
struct TilesArgs {
    /// OSM extract: .osm.pbf or .osm XML (detected from the content).
    #[arg(long, value_name = "FILE")]
    osm: PathBuf,
    /// Projection origin, degrees, e.g. 49.0137,8.4251 (default: the midpoint of the positions'
    /// lat/lon bounding box).
    #[arg(long, value_name = "LAT,LON", allow_hyphen_values = true)]
    origin: Option<String>,
    /// Region in metres East/North of the origin; each side a multiple of 100 m, e.g.
    /// --bbox=-300,-300,300,300 (default: the positions' extent to 100 m plus a 100 m margin).
    #[arg(long, value_name = "XMIN,YMIN,XMAX,YMAX", allow_hyphen_values = true)]
    bbox: Option<String>,
    /// Output: raw class mosaic as RGB PNG (R = areas, G = ways, B = nodes; value = class index).
    #[arg(long, value_name = "OUT.png", conflicts_with = "out")]
    mosaic: Option<PathBuf>,
    /// Output: colour picture of the region with a legend (with --mosaic); with positions
    /// (--trajectory and the like), the drive over it in red with a scale bar.
    #[arg(long, value_name = "OUT.png", requires = "mosaic")]
    preview: Option<PathBuf>,
    /// Draw the map of a drive's --preview at 1/N of the mosaic's resolution (the legend stays).
    #[arg(long, value_name = "N", default_value_t = 1, requires = "preview")]
    preview_shrink: usize,
    /// Output folder of a tile database: tiles.parquet (or tiles-NNNNN.parquet parts),
    /// manifest.json, mosaic.png, preview.png.
    #[arg(long, value_name = "DIR", requires = "mode")]
    out: Option<PathBuf>,
    /// Kind of database to build (with --out).
    #[arg(long, value_enum, requires = "out")]
    mode: Option<Kind>,
    #[command(flatten)]
    positions: PositionArgs,
    /// Sequence name (default: the trailing digits of the positions file's name, e.g. 00).
    #[arg(long)]
    seq: Option<String>,
    /// Road database: keep only samples at least M metres inside the region (50 keeps every
    /// tile fully inside).
    #[arg(long, value_name = "M", default_value_t = 0.0)]
    db_inset: f64,
    /// Road database: keep only samples near this trajectory CSV (see --margin).
    #[arg(long, value_name = "CSV")]
    around: Option<PathBuf>,
    /// Corridor half-width in metres for --around.
    #[arg(long, value_name = "M", default_value_t = 50.0, requires = "around")]
    margin: f64,
}

/// Where tiles (or simulated scans) are: one source of positions.
#[derive(Args)]
struct PositionArgs {
    /// Positions: a trajectory CSV with a header holding frame,lat_deg,lon_deg (OPAL's
    /// kitti_XX.csv), or a plain lat,lon CSV with or without a header.
    #[arg(long, value_name = "CSV", group = "source")]
    trajectory: Option<PathBuf>,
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

/// `--mosaic`: render a region to PNG.
fn mosaic(args: &TilesArgs, out: &std::path::Path) -> Result<()> {
    let t0 = Instant::now();
    let (Some(origin), Some(bbox)) = (&args.origin, &args.bbox) else {
        bail!("--mosaic needs --origin and --bbox");
    };
    let (lat, lon) = origin_of(origin)?;
    let region = region_of(bbox)?;
    let proj = Projection::new(lat, lon);
    let progress = Progress::new("tiles", (region.tiles_x() * region.tiles_y()) as u64);
    let (mosaic, stats) = render_file(&args.osm, &proj, &region, &progress)?;
    progress.finish();
    let t_write = Instant::now();
    // the mosaic and its preview together or neither
    let png =
        encode_planar_png(mosaic.width, mosaic.height, &mosaic.data).with_context(|| out.display().to_string())?;
    let mut files: Vec<(&std::path::Path, Vec<u8>)> = vec![(out, png)];
    let mut wrote = vec![format!("{} ({}x{})", out.display(), mosaic.width, mosaic.height)];
    if let Some(path) = &args.preview {
        // with positions, the drive over the map with a scale bar
        let drive: Vec<[f64; 2]> = match read_positions(&args.positions, None)? {
            Some((_, positions)) => positions.iter().map(|p| proj.project_unchecked(p.lat, p.lon)).collect(),
            None => Vec::new(),
        };
        let (w, h, rgb) = if drive.is_empty() {
            opal::map::preview::render(&mosaic)
        } else {
            opal::map::preview::render_with_drive(&mosaic, &drive, args.preview_shrink)
        };
        files.push((path, encode_rgb_png(w, h, &rgb).with_context(|| path.display().to_string())?));
        wrote.push(path.display().to_string());
    }
    let files: Vec<(&std::path::Path, &[u8])> = files.iter().map(|(p, b)| (*p, b.as_slice())).collect();
    opal::util::output::write_files_atomic(&files)?;
    let hist = mosaic.histogram();
    let px = |c: usize| hist[c].iter().skip(1).sum::<u64>();
    let absent = if stats.map.absent_refs > 0 {
        format!(" ({} absent node refs dropped from {} ways)", stats.map.absent_refs, stats.map.ways_with_absent_refs)
    } else {
        String::new()
    };
    println!(
        "read {} nodes, {} ways, {} relations{absent}; drew {} areas, {} lines, {} nodes into {} tiles \
         (pixels: areas {}, ways {}, nodes {}); wrote {} in {:.3} s (read {:.3} s, render {:.3} s, write {:.3} s)",
        stats.read.nodes,
        stats.read.ways,
        stats.read.relations,
        stats.areas,
        stats.lines,
        stats.nodes,
        stats.tiles,
        px(0),
        px(1),
        px(2),
        wrote.join(", "),
        t0.elapsed().as_secs_f64(),
        stats.read_time.as_secs_f64(),
        stats.render_time.as_secs_f64(),
        t_write.elapsed().as_secs_f64(),
    );
    Ok(())
}

/// The positions named on the command line, if any, and the file they came from; their sequence
/// is `seq`, else the trailing digits of the file's name.
fn read_positions(args: &PositionArgs, seq: Option<&str>) -> Result<Option<(PathBuf, Vec<Position>)>> {
    let seq = |p: &std::path::Path| seq.map_or_else(|| seq_from_path(p), str::to_string);
    Ok(Some(if let Some(p) = args.trajectory.as_ref().or(args.positions.as_ref()) {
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

/// `--out`: build a tile database.
fn database(args: &TilesArgs, out: &std::path::Path, mode: Kind) -> Result<()> {
    let t0 = Instant::now();
    let origin = args.origin.as_deref().map(origin_of).transpose()?;
    let region = args.bbox.as_deref().map(region_of).transpose()?;
    if region.is_some() && origin.is_none() {
        bail!("--bbox needs --origin (the region is in metres from it)");
    }
    let positions = read_positions(&args.positions, args.seq.as_deref())?.map(|p| p.1);
    let (kind, tiles) = match (mode, positions) {
        (Kind::Train, None) => {
            bail!("--mode train needs positions: --trajectory, --kitti-poses, --oxts or --positions")
        }
        (Kind::Train, Some(p)) => (Kind::Train, Tiles::At(p)),
        (Kind::Db, Some(p)) => (Kind::Db, Tiles::At(p)),
        (Kind::Db, None) => {
            let corridor = match &args.around {
                Some(path) => Some((positions::read_csv(path, &seq_from_path(path), false)?, args.margin)),
                None => None,
            };
            let seq = args.seq.clone().unwrap_or_else(|| seq_from_path(&args.osm));
            (Kind::Db, Tiles::Roads { seq, inset: args.db_inset, corridor })
        }
    };
    let job = Job {
        osm: args.osm.clone(),
        kind,
        tiles,
        origin,
        region,
        out: out.to_path_buf(),
        command_line: std::env::args_os().map(|a| a.to_string_lossy().into_owned()).collect::<Vec<_>>().join(" "),
        // the kill tests' fault-injection point: die after N parts, as a killed run would
        abort_after_parts: std::env::var("OPAL_ABORT_AFTER_PARTS").ok().and_then(|v| v.parse().ok()),
    };
    let s = build(&job)?;
    let m = &s.write.manifest;
    let files: Vec<&str> = m.files.iter().map(|f| f.name.as_str()).collect();
    let samples = s.samples.map(|n| format!(" ({n} road samples, {} kept)", s.tiles)).unwrap_or_default();
    println!(
        "wrote {} {} tiles{samples} to {}: {} ({:.1} MB, {} B per tile), manifest.json, mosaic.png, preview.png; \
         region {} m around {:.7},{:.7}; in {:.2} s (read {:.3} s, render + place {:.3} s, crop + write {:.3} s)",
        s.tiles,
        kind.name(),
        out.display(),
        files.join(", "),
        s.write.bytes as f64 / 1e6,
        s.write.bytes / s.tiles.max(1) as u64,
        s.region,
        s.origin.0,
        s.origin.1,
        t0.elapsed().as_secs_f64(),
        s.read_time.as_secs_f64(),
        s.render_time.as_secs_f64(),
        s.write_time.as_secs_f64(),
    );
    Ok(())
}

fn tiles(args: TilesArgs) -> Result<()> {
    use opal::util::output::{refuse_other_kind, refuse_output_over_inputs};
    let mut inputs: Vec<&std::path::Path> = vec![&args.osm];
    inputs.extend(args.positions.trajectory.as_deref().or(args.positions.positions.as_deref()));
    inputs.extend(args.around.as_deref());
    for out in [&args.mosaic, &args.out].into_iter().flatten() {
        refuse_output_over_inputs(out, &inputs)?;
    }
    if let (Some(mosaic), Some(preview)) = (&args.mosaic, &args.preview) {
        refuse_output_over_inputs(preview, &[&args.osm, mosaic])?;
    }
    if let Some(out) = &args.out {
        refuse_other_kind(out, "tile database")?;
    }
    match (&args.mosaic, &args.out, args.mode) {
        (Some(out), _, _) => mosaic(&args, out),
        (None, Some(out), Some(mode)) => database(&args, out, mode),
        _ => bail!("give --mosaic OUT.png (a region to PNG) or --out DIR --mode train|db (a tile database)"),
    }
}

fn shards(args: ShardsArgs) -> Result<()> {
    let mut inputs: Vec<&std::path::Path> = args.tiles.iter().map(|p| p.as_path()).collect();
    inputs.extend(args.scans.as_deref());
    inputs.extend(args.trajectory.iter().map(|p| p.as_path()));
    opal::util::output::refuse_output_over_inputs(&args.out, &inputs)?;
    opal::util::output::refuse_other_kind(&args.out, "shard set")?;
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
        layout: args.scans.as_ref().map(|_| layout),
        labels,
        options: opal::scan::lidar::Options { drop_moving: args.drop_moving },
        frames_per_shard: args.frames_per_shard,
        tiles_per_shard: args.tiles_per_shard,
        // the tests' fault-injection point: die after N shards, as a killed run would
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
/// allocator and 1.2 s with it, most of the difference page faults).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    opal::map::osm::quiet_reader_panics();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Tiles(args) => tiles(*args),
        Command::Shards(args) => shards(args),
        Command::Simulate(args) => simulate::simulate(*args),
        Command::Agreement(args) => agreement(args),
        Command::Replicate(args) => replicate(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("opal-build: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
