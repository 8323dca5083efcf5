//! Several methods on one set: each one's evaluation in a folder of its own, then one table
//! (`comparison.csv`, and as text for the terminal) and one picture with a recall@N curve per
//! method at each threshold (`comparison.png`), as the paper's figure of recall curves.

use super::recall::{CURVE_N, THRESHOLDS_M};
use super::report::{curve_panel, Curve, COLOURS};
use super::{evaluate, EvalJob, EvalReport, Method};
use crate::error::{Error, Result};
use crate::util::output::write_atomic;
use crate::util::plot::Canvas;
use std::io::Write;

/// Evaluate each method on `job`'s set into `job.out/METHOD/`, then write `comparison.csv`
/// and `comparison.png` to `job.out`. Returns the reports in the order of `methods`.
pub fn compare(job: &EvalJob, methods: &[Method], verbose: bool) -> Result<Vec<EvalReport>> {
    for (i, m) in methods.iter().enumerate() {
        if methods[..i].iter().any(|o| o.name() == m.name()) {
            return Err(Error::Config(format!("method {} is listed twice", m.name())));
        }
    }
    if methods.len() > COLOURS.len() {
        return Err(Error::Config(format!("at most {} methods at once", COLOURS.len())));
    }
    let mut reports = Vec::new();
    for m in methods {
        if verbose {
            eprintln!("== {}", m.name());
        }
        let sub = EvalJob { out: job.out.join(m.name()), ..job.clone() };
        reports.push(evaluate(&sub, m, verbose)?);
    }
    write_atomic(&job.out.join("comparison.csv"), |w| {
        write!(w, "method,queries,database,unmatched_queries,seconds")?;
        for row in ["top1", "top5", "top1pct"] {
            for t in ["1m", "5m", "10m"] {
                write!(w, ",{row}_{t}")?;
            }
        }
        writeln!(w)?;
        for r in &reports {
            write!(w, "{},{},{},{},{:.3}", r.method, r.recalls.queries, r.recalls.database, r.unmatched, r.seconds)?;
            for v in r.recalls.recall.iter().flatten() {
                write!(w, ",{v:.6}")?;
            }
            writeln!(w)?;
        }
        Ok(())
    })?;
    let (w, h, rgb) = picture(&reports);
    crate::util::output::write_rgb_png(&job.out.join("comparison.png"), w, h, &rgb)?;
    Ok(reports)
}

/// The methods' recalls side by side, as text.
pub fn table(reports: &[EvalReport]) -> String {
    let mut s = format!("{:<14}", "recall");
    for row in ["top-1", "top-5", "top-1 %"] {
        for t in THRESHOLDS_M {
            s += &format!("{:>12}", format!("{row}@{t}m"));
        }
    }
    s += "\n";
    for r in reports {
        s += &format!("{:<14}", r.method);
        for v in r.recalls.recall.iter().flatten() {
            s += &format!("{v:>12.4}");
        }
        s += "\n";
    }
    if let Some(r) = reports.first() {
        s += &format!(
            "{} queries, {} database tiles (top-1 % = top-{})\n",
            r.recalls.queries, r.recalls.database, r.recalls.k[2]
        );
    }
    s
}

/// Three panels (1, 5, 10 m), a curve per method in each.
fn picture(reports: &[EvalReport]) -> (usize, usize, Vec<u8>) {
    let (pw, ph, gap) = (330.0, 300.0, 70.0);
    let mut c = Canvas::new((3.0 * (pw + gap) + 20.0) as usize, 400, [255, 255, 255]);
    for (t, &threshold) in THRESHOLDS_M.iter().enumerate() {
        let curves: Vec<Curve> = reports
            .iter()
            .zip(COLOURS)
            .map(|(r, colour)| Curve {
                values: r.recalls.curve.iter().take(CURVE_N).map(|row| row[t]).collect(),
                colour,
                label: r.method.to_string(),
            })
            .collect();
        let left = gap - 14.0 + t as f64 * (pw + gap);
        curve_panel(&mut c, (left, 50.0), (pw, ph), &format!("recall@N within {threshold} m"), &curves);
    }
    if let Some(r) = reports.first() {
        c.text(10, 8, &format!("{} queries, {} database tiles", r.recalls.queries, r.recalls.database));
    }
    (c.width, c.height, c.rgb)
}
