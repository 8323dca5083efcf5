//! The files of an evaluation: `metrics.json`, `recall_curve.csv` and `.png`, `queries.csv` and
//! `trajectory.png` (the queries over the map, coloured by their top-1 distance).

use super::charts::{recall_panel, write_trajectory, Curve, MapPicture};
use super::{EvalJob, EvalReport};
use crate::error::Result;
use crate::ranking::{Method, THRESHOLDS_M};
use crate::shards::TileRecord;
use crate::util::chart::{self, PALETTE};
use crate::util::output::write_atomic;
use std::io::Write;
use std::path::{Path, PathBuf};

const NAMES: [&str; 3] = ["top1", "top5", "top1pct"];

/// The files of an evaluation, into `dir` (the staging folder of `job.out`).
pub(super) fn write_outputs(
    dir: &Path,
    job: &EvalJob,
    method: &Method,
    r: &EvalReport,
    tiles: &[TileRecord],
    db_xy: &[[f64; 2]],
    map: Option<&(PathBuf, crate::tiledb::Manifest)>,
) -> Result<()> {
    let rc = &r.recalls;
    let by_threshold = |row: &[f64; 3]| serde_json::json!({"1m": row[0], "5m": row[1], "10m": row[2]});
    let mut recall = serde_json::Map::new();
    for (n, row) in NAMES.iter().zip(&rc.recall) {
        recall.insert(n.to_string(), by_threshold(row));
    }
    let (model, parameters) = method.provenance();
    let metrics = serde_json::json!({
        "method": r.method,
        "set": job.set,
        "shards": job.shards.display().to_string(),
        "model": model,
        "parameters": parameters,
        "queries": rc.queries,
        "database": rc.database,
        "k": {"top1": rc.k[0], "top5": rc.k[1], "top1pct": rc.k[2]},
        "recall": recall,
        "upper_bound": by_threshold(&rc.upper_bound),
        "recall_at_n": rc.curve.iter().enumerate().map(|(n, c)| serde_json::json!({"n": n + 1, "1m": c[0], "5m": c[1], "10m": c[2]})).collect::<Vec<_>>(),
        "unmatched_queries": r.unmatched,
        "rotate_queries": job.rotate_queries,
        "rerank": job.rerank_of(method),
        "database_tiles": tiles.len(),
        "seconds": r.seconds,
    });
    let json = serde_json::to_string_pretty(&metrics).expect("json") + "\n";
    write_atomic(&dir.join("metrics.json"), |w| w.write_all(json.as_bytes()))?;
    write_atomic(&dir.join("recall_curve.csv"), |w| {
        writeln!(w, "n,recall_1m,recall_5m,recall_10m")?;
        for (n, c) in rc.curve.iter().enumerate() {
            writeln!(w, "{},{:.6},{:.6},{:.6}", n + 1, c[0], c[1], c[2])?;
        }
        Ok(())
    })?;
    write_atomic(&dir.join("queries.csv"), |w| {
        writeln!(w, "frame,east,north,top1_tile_id,top1_east,top1_north,distance_m,hit_1m,hit_5m,hit_10m,similarity")?;
        for q in &r.queries {
            let top1 = match &q.top1 {
                Some(t) => format!(
                    "{},{:.3},{:.3},{:.3},{},{},{},{:.6}",
                    tiles[t.row].tile_id,
                    t.xy[0],
                    t.xy[1],
                    t.distance,
                    q.hit[0] as u8,
                    q.hit[1] as u8,
                    q.hit[2] as u8,
                    t.similarity
                ),
                None => ",,,,0,0,0,".into(),
            };
            writeln!(w, "{},{:.3},{:.3},{top1}", q.frame, q.xy[0], q.xy[1])?;
        }
        Ok(())
    })?;
    let curves: Vec<Curve> = (0..3)
        .map(|t| Curve {
            values: rc.curve.iter().map(|row| row[t]).collect(),
            colour: PALETTE[t],
            label: format!("within {} m", THRESHOLDS_M[t]),
        })
        .collect();
    let title = format!("{}: recall@N, {} queries, {} tiles", r.method, rc.queries, rc.database);
    chart::write(&dir.join("recall_curve.png"), (760, 500), |a| recall_panel(a, &title, &curves))?;
    let map = match map {
        Some((dir, m)) => {
            let (width, height, rgb) = crate::util::output::read_rgb_png(&dir.join("preview.png"))?;
            let [west, _, east, north] = m.provenance.region;
            let map_width = (((east - west) * m.ppm).round() as usize).min(width);
            Some(MapPicture { width, height, rgb, west, north, ppm: m.ppm, map_width })
        }
        None => None,
    };
    write_trajectory(&dir.join("trajectory.png"), &r.queries, db_xy, map.as_ref())
}
