//! The files of an evaluation: `metrics.json`, `recall_curve.csv` and `.png`, `queries.csv` and
//! `trajectory.png` (the queries over the map, coloured by their top-1 distance).

use super::recall::{Recalls, CURVE_N, THRESHOLDS_M};
use super::{EvalJob, EvalReport, Method, QueryResult};
use crate::error::Result;
use crate::shards::TileRecord;
use crate::util::output::write_atomic;
use crate::util::plot::{Canvas, PALETTE};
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
    let (w, h, rgb) = curve_picture(rc, r.method);
    crate::util::output::write_rgb_png(&dir.join("recall_curve.png"), w, h, &rgb)?;
    let (w, h, rgb) = trajectory_picture(&r.queries, db_xy, map)?;
    crate::util::output::write_rgb_png(&dir.join("trajectory.png"), w, h, &rgb)
}

/// One curve of a recall@N plot: recall at N = 1..=CURVE_N.
pub(super) struct Curve {
    pub values: Vec<f64>,
    pub colour: [u8; 3],
    pub label: String,
}

/// A curve's legend entry (a stroke of its colour, then its label), top-left at (x, y).
pub(super) fn legend_entry(c: &mut Canvas, (x, y): (usize, usize), curve: &Curve) {
    c.line((x as f64, y as f64 + 4.0), (x as f64 + 20.0, y as f64 + 4.0), curve.colour, 2);
    c.text(x + 26, y, &curve.label);
}

/// A recall@N panel (axes, grid, curves; with `legend`, a legend in its lower right) with its
/// top-left corner at (left, top).
pub(super) fn curve_panel(
    c: &mut Canvas,
    (left, top): (f64, f64),
    (pw, ph): (f64, f64),
    title: &str,
    curves: &[Curve],
    legend: bool,
) {
    let x = |n: f64| left + (n - 1.0) / (CURVE_N as f64 - 1.0) * pw;
    let y = |v: f64| top + (1.0 - v) * ph;
    for k in 0..=10 {
        let v = k as f64 / 10.0;
        c.line((left, y(v)), (left + pw, y(v)), [230, 230, 230], 1);
        c.text((left - 48.0).max(0.0) as usize + 8, y(v) as usize - 4, &format!("{v:.1}"));
    }
    for n in [1, 5, 10, 15, 20, 25] {
        c.line((x(n as f64), top + ph), (x(n as f64), top + ph + 4.0), [0, 0, 0], 1);
        c.text(x(n as f64) as usize - 4, (top + ph + 8.0) as usize, &n.to_string());
    }
    c.line((left, top), (left, top + ph), [0, 0, 0], 1);
    c.line((left, top + ph), (left + pw, top + ph), [0, 0, 0], 1);
    for curve in curves {
        for n in 1..curve.values.len() {
            let (a, b) = ((x(n as f64), y(curve.values[n - 1])), (x(n as f64 + 1.0), y(curve.values[n])));
            c.line(a, b, curve.colour, 2);
        }
    }
    if legend {
        for (i, curve) in curves.iter().enumerate() {
            let top = (top + ph) as usize - 20 - 14 * (curves.len() - i);
            legend_entry(c, ((left + pw) as usize - 150, top), curve);
        }
    }
    c.text(left as usize, (top - 20.0).max(0.0) as usize, title);
    c.text((left + pw / 2.0) as usize - 4, (top + ph + 22.0) as usize, "N");
}

/// The recall@N curves (1, 5, 10 m) as a plot.
fn curve_picture(rc: &Recalls, method: &str) -> (usize, usize, Vec<u8>) {
    let mut c = Canvas::new(640, 420, [255, 255, 255]);
    let curves: Vec<Curve> = (0..3)
        .map(|t| Curve {
            values: rc.curve.iter().map(|row| row[t]).collect(),
            colour: PALETTE[t],
            label: format!("{} m", THRESHOLDS_M[t]),
        })
        .collect();
    let title = format!("{method}: recall@N, {} queries, {} tiles", rc.queries, rc.database);
    curve_panel(&mut c, (56.0, 30.0), (540.0, 330.0), &title, &curves, true);
    (c.width, c.height, c.rgb)
}

/// East-North metres to picture pixels.
type ToPixel = Box<dyn Fn([f64; 2]) -> (f64, f64)>;

/// Queries coloured by their top-1 outcome (green within 10 m, red beyond) over the map
/// preview (with `map`) or the database tiles' positions (grey).
fn trajectory_picture(
    queries: &[QueryResult],
    db_xy: &[[f64; 2]],
    map: Option<&(PathBuf, crate::tiledb::Manifest)>,
) -> Result<(usize, usize, Vec<u8>)> {
    let (green, red) = ([20, 170, 60], [220, 30, 30]);
    let (mut c, to_px): (Canvas, ToPixel) = match map {
        Some((dir, m)) => {
            let (w, h, rgb) = crate::util::output::read_rgb_png(&dir.join("preview.png"))?;
            let [xmin, _, _, ymax] = m.provenance.region;
            let ppm = m.ppm;
            (Canvas { width: w, height: h, rgb }, Box::new(move |p| ((p[0] - xmin) * ppm, (ymax - p[1]) * ppm)))
        }
        None => {
            let all = db_xy.iter().chain(queries.iter().map(|q| &q.xy));
            let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
            for p in all {
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1.0);
            let s = 760.0 / span;
            let (w, h) = (((hi[0] - lo[0]) * s) as usize + 40, ((hi[1] - lo[1]) * s) as usize + 40);
            let mut c = Canvas::new(w, h, [255, 255, 255]);
            let f = move |p: [f64; 2]| (20.0 + (p[0] - lo[0]) * s, 20.0 + (hi[1] - p[1]) * s);
            for &p in db_xy {
                c.set(f(p).0 as usize, f(p).1 as usize, [170, 170, 170]);
            }
            (c, Box::new(f))
        }
    };
    for q in queries {
        c.dot(to_px(q.xy), 2.5, if q.hit[2] { green } else { red });
    }
    let hits = queries.iter().filter(|q| q.hit[2]).count();
    c.text_in(8, 8, &format!("top-1 within 10 m: {hits}/{}", queries.len()), [0, 0, 0]);
    Ok((c.width, c.height, c.rgb))
}
