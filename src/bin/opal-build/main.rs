//! `opal-build`: build OPAL map databases from OpenStreetMap extracts.

#[path = "../common/alloc.rs"]
mod alloc;
mod args;
#[path = "../common/exit.rs"]
mod exit;
mod simulate;
mod tiles;

use anyhow::{bail, Context, Result};
use args::{origin_of, region_of, AgreementArgs, Cli, Command, ReplicateArgs, ShardsArgs};
use clap::Parser;
use opal::geo::positions::{self, seq_from_path};
use opal::geo::projection::Projection;
use std::process::ExitCode;
use std::time::Instant;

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

fn agreement(args: AgreementArgs) -> Result<()> {
    let (lat, lon) = origin_of(&args.map.origin)?;
    let proj = Projection::new(lat, lon);
    let region = region_of(&args.map.bbox)?;
    let osm = opal::map::osm::read_regions(&args.map.osm, &opal::map::render::read_regions_of(&proj, &region))?;
    let map = opal::map::mapdata::MapData::build(&osm, &proj, region.rect(), args.map.areas)?;
    let footprints = opal::map::footprints::Footprints::of(&map);
    let dir = args.scans.join("sequences").join(&args.seq);
    let a = opal::baseline::agreement::drive_agreement(&footprints, &proj, &dir, &args.seq)?;
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&a)? + "\n";
        opal::util::output::write_atomic(path, |w| std::io::Write::write_all(w, text.as_bytes()))?;
    }
    println!("{a}");
    Ok(())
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
            let mut src = find_scans(root, layout, seq, &labels)
                .with_context(|| format!("sequence {seq}, --labels {} (--labels none: no labels)", args.labels))?;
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
