//! The commands `index` (describe tile databases once) and `locate` (new scans against an index).

use crate::args::{IndexArgs, LocateArgs, VerifyArgs};
use crate::methods::load_network;
use anyhow::{Context, Result};
use opal::geo::positions::{self, seq_from_path};
use opal::index::locate::{locate, LocateJob, SPARSE_POINTS};
use opal::index::{build_index, Index, IndexJob, Search};
use opal::shards::{find_scans, Labels, ScanSource};
use std::path::PathBuf;
use std::time::Instant;

pub(crate) fn run_verify(a: VerifyArgs) -> Result<()> {
    let (tiles, files, bytes) = opal::index::search::verify(&a.index)?;
    println!("{}: {tiles} tiles, {files} files ({:.1} MB) match index.json", a.index.display(), bytes as f64 / 1e6);
    Ok(())
}

pub(crate) fn run_index(a: IndexArgs) -> Result<()> {
    let (device, on) = opal::net::device::device_from_env()?;
    anyhow::ensure!(a.compact_dims > 0 && a.part_tiles > 0, "--compact-dims and --part-tiles must be at least 1");
    let (model, source) = load_network(&a.network, &device, !a.quiet)?;
    let t0 = Instant::now();
    let job = IndexJob {
        model: &model,
        source: &source,
        databases: a.tiles.clone(),
        out: a.out.clone(),
        compact_dims: a.compact_dims,
        part_tiles: a.part_tiles,
        device: &device,
        verbose: !a.quiet,
    };
    let s = build_index(&job)?;
    if !a.quiet {
        eprintln!(
            "indexed {} tiles of {} databases ({}-D descriptors; {} parts written, {} kept) to {}: {:.1} MB, \
             in {:.1} s on {on}",
            s.tiles,
            a.tiles.len(),
            s.descriptor_dim,
            s.parts_written,
            s.parts_kept,
            a.out.display(),
            s.bytes as f64 / 1e6,
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// Frames `A..B` (both included).
pub(crate) fn frame_range(s: &str) -> Result<std::ops::RangeInclusive<i32>> {
    let (a, b) = s.split_once("..").with_context(|| format!("--frames {s}: expected A..B"))?;
    let n = |v: &str| v.trim().parse::<i32>().with_context(|| format!("--frames {s}: {v:?} is not a frame number"));
    let (a, b) = (n(a)?, n(b)?);
    anyhow::ensure!(a <= b, "--frames {s}: the first frame is after the last");
    Ok(a..=b)
}

/// The scans of the arguments, with their true positions where a trajectory gives them.
fn sources(a: &LocateArgs) -> Result<Vec<ScanSource>> {
    let mut out = Vec::new();
    if let Some(file) = &a.scan {
        let frame = seq_from_path(file).parse::<i32>().unwrap_or(0);
        let labels = a.labels.as_ref().filter(|l| *l != "none").map(|l| vec![PathBuf::from(l)]);
        out.push(ScanSource {
            seq: "scan".into(),
            frames: vec![(frame, file.clone())],
            labels,
            positions: Vec::new(),
            headings: Vec::new(),
        });
    } else if let Some(root) = &a.scans {
        let labels = match a.labels.as_deref().unwrap_or("labels") {
            "none" => Labels::None,
            l => Labels::Folder(l.into()),
        };
        let range = a.frames.as_deref().map(frame_range).transpose()?;
        for seq in &a.sequences {
            let mut src = find_scans(root, a.layout, seq, &labels)?;
            if let Some(r) = &range {
                src.retain_frames(|f| r.contains(&f));
                anyhow::ensure!(
                    !src.frames.is_empty(),
                    "sequence {seq}: no scans in --frames {}",
                    a.frames.as_deref().unwrap_or("")
                );
            }
            out.push(src);
        }
    } else {
        anyhow::bail!("give the scans: --scans ROOT --sequences SS, or --scan FILE.bin");
    }
    for src in &mut out {
        let t = if a.scan.is_some() {
            a.trajectory.first()
        } else {
            a.trajectory.iter().find(|t| seq_from_path(t) == src.seq)
        };
        if let Some(t) = t {
            src.positions = positions::read_csv(t, &src.seq, false)?;
        }
    }
    Ok(out)
}

pub(crate) fn run_locate(a: LocateArgs) -> Result<()> {
    let (device, on) = opal::net::device::device_from_env()?;
    opal::index::results::ResultFormat::of(&a.out)?;
    let mut inputs: Vec<&std::path::Path> = vec![&a.index];
    inputs.extend(a.scans.as_deref().into_iter().chain(a.scan.as_deref()));
    inputs.extend(a.network.model.as_deref().into_iter().chain(a.network.reference_weights.as_deref()));
    opal::util::job::claim_file(&a.out, &inputs)?;
    let scans = sources(&a)?;
    let t0 = Instant::now();
    let index = Index::open(&a.index)?;
    let (model, _) = load_network(&a.network, &device, !a.quiet)?;
    let search = if a.exact { Search::Exact } else { Search::Compact { candidates: a.candidates.max(1) } };
    let job = LocateJob {
        model: &model,
        index: &index,
        scans: &scans,
        top_k: a.top_k,
        search,
        rerank: a.rerank.map(|k| k as usize),
        options: opal::scan::lidar::Options { drop_moving: a.drop_moving },
        min_points: a.min_points,
        device: &device,
        verbose: !a.quiet,
    };
    let located = locate(&job)?;
    for s in located.scans.iter().filter(|s| s.points < SPARSE_POINTS) {
        eprintln!(
            "opal-train: warning: {}: {} points after the filter (fewer than {SPARSE_POINTS}): its answer says little \
             (--min-points refuses such scans)",
            s.file.display(),
            s.points
        );
    }
    let rows = opal::index::results::write_results(&a.out, &index, &located)?;
    match &located.recalls {
        Some(r) => print!("{}", r.table()),
        None if !a.trajectory.is_empty() => {
            eprintln!("opal-train: warning: the trajectory does not give every scan's position: no recall table")
        }
        None => {}
    }
    if !a.quiet {
        let t = located.timings;
        eprintln!(
            "located {} scans against {} tiles ({}) in {:.1} s on {on} (read {:.2} s, pre-processing {:.2} s, \
             descriptors {:.2} s, search {:.2} s); wrote {rows} results to {}",
            located.scans.len(),
            index.len(),
            if a.exact { "exact".to_string() } else { format!("compact, {} candidates re-ranked", a.candidates) },
            t0.elapsed().as_secs_f64(),
            t.read,
            t.preprocess,
            t.describe,
            t.search,
            a.out.display()
        );
    }
    Ok(())
}
