//! `opal-build`: build OPAL map databases from OpenStreetMap extracts.

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use opal::output::{chw_to_hwc, write_rgb_png};
use opal::progress::Progress;
use opal::projection::Projection;
use opal::render::render_file;
use opal::tiles::Region;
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
    /// Rasterise a region of an OSM extract into the 3-channel class mosaic (areas / ways / nodes,
    /// 0.5 m per pixel) and a colour preview.
    Tiles(TilesArgs),
}

#[derive(Args)]
struct TilesArgs {
    /// OSM extract: .osm.pbf or .osm XML (detected from the content).
    #[arg(long, value_name = "FILE")]
    osm: PathBuf,
    /// Projection origin, degrees, e.g. 49.0137,8.4251.
    #[arg(long, value_name = "LAT,LON", allow_hyphen_values = true)]
    origin: String,
    /// Region in metres East/North of the origin; each side a multiple of 100 m,
    /// e.g. --bbox=-300,-300,300,300.
    #[arg(long, value_name = "XMIN,YMIN,XMAX,YMAX", allow_hyphen_values = true)]
    bbox: String,
    /// Output: raw class mosaic as RGB PNG (R = areas, G = ways, B = nodes; value = class index).
    #[arg(long, value_name = "OUT.png")]
    mosaic: PathBuf,
    /// Output: colour picture of the region with a legend.
    #[arg(long, value_name = "OUT.png")]
    preview: Option<PathBuf>,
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

fn tiles(args: TilesArgs) -> Result<()> {
    let t0 = Instant::now();
    let o = numbers(&args.origin, 2, "--origin")?;
    if o[0].abs() > 90.0 || o[1].abs() > 180.0 {
        bail!("--origin {}: latitude must be within ±90 and longitude within ±180", args.origin);
    }
    let b = numbers(&args.bbox, 4, "--bbox")?;
    let region = Region::new(b[0], b[1], b[2], b[3])?;
    let proj = Projection::new(o[0], o[1]);
    let progress = Progress::new("tiles", (region.tiles_x() * region.tiles_y()) as u64);
    let (mosaic, stats) = render_file(&args.osm, &proj, &region, &progress)?;
    progress.finish();
    let t_write = Instant::now();
    write_rgb_png(&args.mosaic, mosaic.width, mosaic.height, &chw_to_hwc(&mosaic.data, mosaic.width, mosaic.height))?;
    let mut wrote = vec![format!("{} ({}x{})", args.mosaic.display(), mosaic.width, mosaic.height)];
    if let Some(path) = &args.preview {
        let (w, h, rgb) = opal::preview::render(&mosaic);
        write_rgb_png(path, w, h, &rgb)?;
        wrote.push(path.display().to_string());
    }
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Tiles(args) => tiles(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("opal-build: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
