//! `opal-build tiles`: its arguments, the mosaic of a region, and tile databases (one, or one
//! per trajectory from one read of the extract).

use crate::args::{origin_of, read_positions, region_of, TilesArgs};
use anyhow::{bail, Context, Result};
use opal::geo::positions::{self, seq_from_path};
use opal::geo::projection::Projection;
use opal::map::render::render_file;
use opal::tiledb::build::{build_all, Job, Tiles};
use opal::tiledb::Kind;
use opal::util::output::{encode_planar_png, encode_rgb_png};
use opal::util::progress::Progress;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What `--out` holds where several databases are built, replaced by each one's sequence.
const SEQ: &str = "{seq}";

/// `--mosaic`: render a region to PNG.
fn mosaic(args: &TilesArgs, out: &Path) -> Result<()> {
    let t0 = Instant::now();
    let (Some(origin), Some(bbox)) = (&args.origin, &args.bbox) else {
        bail!("--mosaic needs --origin and --bbox");
    };
    let (lat, lon) = origin_of(origin)?;
    let region = region_of(bbox)?;
    let proj = Projection::new(lat, lon);
    let progress = Progress::new("tiles", (region.tiles_x() * region.tiles_y()) as u64);
    let (mosaic, stats) = render_file(&args.osm, &proj, &region, args.areas, &progress)?;
    progress.finish();
    let t_write = Instant::now();
    // the mosaic and its preview together or neither
    let png =
        encode_planar_png(mosaic.width, mosaic.height, &mosaic.data).with_context(|| out.display().to_string())?;
    let mut files: Vec<(&Path, Vec<u8>)> = vec![(out, png)];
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
    let files: Vec<(&Path, &[u8])> = files.iter().map(|(p, b)| (*p, b.as_slice())).collect();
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

/// The databases an `--out` command builds: one, or one per trajectory (`{seq}` in `--out`).
fn database_jobs(args: &TilesArgs, out: &Path, mode: Kind) -> Result<Vec<Job>> {
    let origin = args.origin.as_deref().map(origin_of).transpose()?;
    let region = args.bbox.as_deref().map(region_of).transpose()?;
    if region.is_some() && origin.is_none() {
        bail!("--bbox needs --origin (the region is in metres from it)");
    }
    let several = args.positions.trajectory.len() > 1 || args.around.len() > 1;
    let tiles: Vec<Tiles> = if several {
        if with_seq(out, "") == out {
            bail!(
                "--out {}: with several --trajectory or --around, it must hold {SEQ} (one database each)",
                out.display()
            );
        }
        if args.seq.is_some() || region.is_some() {
            bail!("--seq and --bbox name one database; with several, each one's comes from its trajectory");
        }
        if args.positions.trajectory.len() > 1 {
            let mut t = Vec::new();
            for p in &args.positions.trajectory {
                t.push(Tiles::At(positions::read_csv(p, &seq_from_path(p), args.positions.skip_first_row)?));
            }
            t
        } else {
            if mode == Kind::Train {
                bail!("--mode train builds tiles at positions: give several --trajectory");
            }
            let mut t = Vec::new();
            for p in &args.around {
                let corridor = Some((positions::read_csv(p, &seq_from_path(p), false)?, args.margin));
                t.push(Tiles::Roads { seq: seq_from_path(p), inset: args.db_inset, corridor });
            }
            t
        }
    } else {
        let positions = read_positions(&args.positions, args.seq.as_deref())?.map(|p| p.1);
        vec![match (mode, positions) {
            (Kind::Train, None) => {
                bail!("--mode train needs positions: --trajectory, --kitti-poses, --oxts or --positions")
            }
            (_, Some(p)) => Tiles::At(p),
            (Kind::Db, None) => {
                let corridor = match args.around.first() {
                    Some(path) => Some((positions::read_csv(path, &seq_from_path(path), false)?, args.margin)),
                    None => None,
                };
                let seq = args.seq.clone().unwrap_or_else(|| seq_from_path(&args.osm));
                Tiles::Roads { seq, inset: args.db_inset, corridor }
            }
        }]
    };
    let command_line = std::env::args_os().map(|a| a.to_string_lossy().into_owned()).collect::<Vec<_>>().join(" ");
    let jobs: Vec<Job> = tiles
        .into_iter()
        .map(|tiles| {
            let seq = match &tiles {
                Tiles::At(p) => p.first().map(|p| p.seq.clone()).unwrap_or_default(),
                Tiles::Roads { seq, .. } => seq.clone(),
            };
            Job {
                osm: args.osm.clone(),
                kind: mode,
                tiles,
                origin,
                region,
                areas: args.areas,
                out: with_seq(out, &seq),
                // the first input is the OSM file
                inputs: inputs(args).into_iter().skip(1).map(|p| p.to_path_buf()).collect(),
                command_line: command_line.clone(),
                // the kill tests' fault-injection point: stop after N parts, as a killed run would
                abort_after_parts: std::env::var("OPAL_ABORT_AFTER_PARTS").ok().and_then(|v| v.parse().ok()),
            }
        })
        .collect();
    if let Some(j) = jobs.iter().enumerate().find_map(|(i, j)| jobs[..i].iter().find(|k| k.out == j.out)) {
        bail!("two databases would be written to {}: their trajectories are of one sequence", j.out.display());
    }
    Ok(jobs)
}

/// `out` with [`SEQ`] replaced by `seq` in every component that holds it (components that are
/// not UTF-8 kept as they are).
fn with_seq(out: &Path, seq: &str) -> PathBuf {
    out.components()
        .map(|c| match c.as_os_str().to_str() {
            Some(s) if s.contains(SEQ) => std::ffi::OsString::from(s.replace(SEQ, seq)),
            _ => c.as_os_str().to_os_string(),
        })
        .collect()
}

/// `--out`: build a tile database, or several from one read.
fn database(args: &TilesArgs, out: &Path, mode: Kind) -> Result<()> {
    let t0 = Instant::now();
    let jobs = database_jobs(args, out, mode)?;
    let summaries = build_all(&jobs)?;
    for (job, s) in jobs.iter().zip(&summaries) {
        let m = &s.write.manifest;
        let files: Vec<&str> = m.files.iter().map(|f| f.name.as_str()).collect();
        let samples = s.samples.map(|n| format!(" ({n} road samples, {} kept)", s.tiles)).unwrap_or_default();
        println!(
            "wrote {} {} tiles{samples} to {}: {} ({:.1} MB, {} B per tile), manifest.json, mosaic.png, preview.png; \
             region {} m around {:.7},{:.7}; read {:.3} s, render + place {:.3} s, crop + write {:.3} s",
            s.tiles,
            mode.name(),
            job.out.display(),
            files.join(", "),
            s.write.bytes as f64 / 1e6,
            s.write.bytes / s.tiles.max(1) as u64,
            s.region,
            s.origin.0,
            s.origin.1,
            s.read_time.as_secs_f64(),
            s.render_time.as_secs_f64(),
            s.write_time.as_secs_f64(),
        );
    }
    let reads = jobs.len().div_ceil(opal::map::osm::region::MAX_REGIONS);
    println!(
        "{} database{} from {} read{} of {} in {:.2} s",
        jobs.len(),
        if jobs.len() == 1 { "" } else { "s" },
        reads,
        if reads == 1 { "" } else { "s" },
        args.osm.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The files a `tiles` command reads.
fn inputs(args: &TilesArgs) -> Vec<&Path> {
    let mut inputs: Vec<&Path> = vec![&args.osm];
    inputs.extend(args.positions.trajectory.iter().chain(&args.positions.positions).map(|p| p.as_path()));
    inputs.extend(args.around.iter().map(|p| p.as_path()));
    inputs
}

/// `opal-build tiles`.
pub fn run(args: TilesArgs) -> Result<()> {
    use opal::util::job::claim_file;
    if let Some(mosaic) = &args.mosaic {
        claim_file(mosaic, &inputs(&args))?;
    }
    if let (Some(mosaic), Some(preview)) = (&args.mosaic, &args.preview) {
        claim_file(preview, &[&args.osm, mosaic])?;
    }
    match (&args.mosaic, &args.out, args.mode) {
        (Some(out), _, _) => mosaic(&args, out),
        (None, Some(out), Some(mode)) => database(&args, out, mode),
        _ => bail!("give --mosaic OUT.png (a region to PNG) or --out DIR --mode train|db (a tile database)"),
    }
}
