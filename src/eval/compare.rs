//! Several methods on one set: each one's evaluation in a folder of its own, then one table
//! (`comparison.csv`, and as text for the terminal) and one picture with a recall@N curve per
//! method at each threshold (`comparison.png`), as the paper's figure of recall curves;
//! [`plot_evaluations`] draws the same picture from finished evaluation folders.

use super::charts::{recall_panel, Curve};
use super::{evaluate, EvalJob, EvalReport};
use crate::error::{Error, Result};
use crate::ranking::{Method, CURVE_N, THRESHOLDS_M};
use crate::util::chart::{self, font, PALETTE};
use crate::util::output::write_atomic;
use std::io::Write;
use std::path::{Path, PathBuf};

/// One method's recall@N curve (1, 5, 10 m at N = 1..) with its label.
struct Labelled {
    label: String,
    curve: Vec<[f64; 3]>,
}

/// Evaluate each method on `job`'s set into `job.out/METHOD/`, then write `comparison.csv`
/// and `comparison.png` to `job.out`. Returns the reports in the order of `methods`.
pub fn compare(job: &EvalJob, methods: &[Method], verbose: bool) -> Result<Vec<EvalReport>> {
    for (i, m) in methods.iter().enumerate() {
        if methods[..i].iter().any(|o| o.name() == m.name()) {
            return Err(Error::Config(format!("method {} is listed twice", m.name())));
        }
    }
    if methods.len() > PALETTE.len() {
        return Err(Error::Config(format!("at most {} methods at once", PALETTE.len())));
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
    let curves: Vec<Labelled> =
        reports.iter().map(|r| Labelled { label: r.method.into(), curve: r.recalls.curve.clone() }).collect();
    let header = reports.first().map(|r| (r.recalls.queries, r.recalls.database));
    write_picture(&job.out.join("comparison.png"), &curves, header)?;
    Ok(reports)
}

/// The recall@N picture of `compare` for finished evaluations: each folder's `metrics.json`
/// (written by `evaluate`), labelled with the name given beside it, into the PNG `out`. The
/// evaluations must be of the same queries and database.
pub fn plot_evaluations(evals: &[(String, PathBuf)], out: &Path) -> Result<()> {
    if evals.is_empty() || evals.len() > PALETTE.len() {
        return Err(Error::Config(format!("1 to {} evaluations to plot, not {}", PALETTE.len(), evals.len())));
    }
    let mut curves = Vec::new();
    let mut header = None;
    for (label, dir) in evals {
        let path = dir.join("metrics.json");
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let bad = |msg: String| Error::Invalid { path: path.clone(), msg };
        let m: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
        let count = |k: &str| m[k].as_u64().ok_or_else(|| bad(format!("no count `{k}`")));
        let this = (count("queries")? as usize, count("database")? as usize);
        if let Some((q, d)) = header.filter(|&h| h != this) {
            return Err(bad(format!(
                "{} queries and {} tiles, unlike the first evaluation's {q} and {d}",
                this.0, this.1
            )));
        }
        header = Some(this);
        let rows = m["recall_at_n"].as_array().ok_or_else(|| bad("no `recall_at_n` list".into()))?;
        let curve = rows
            .iter()
            .enumerate()
            .map(|(i, row)| {
                let v = |t: &str| row[t].as_f64().ok_or_else(|| bad(format!("recall_at_n[{i}]: no `{t}`")));
                Ok([v("1m")?, v("5m")?, v("10m")?])
            })
            .collect::<Result<Vec<_>>>()?;
        curves.push(Labelled { label: label.clone(), curve });
    }
    write_picture(out, &curves, header)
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

/// Three charts (1, 5, 10 m), a curve per method in each with its legend, under a header of
/// the queries and database tiles (`header`), into the PNG `path`.
fn write_picture(path: &Path, methods: &[Labelled], header: Option<(usize, usize)>) -> Result<()> {
    let curves_at = |t: usize| -> Vec<Curve> {
        methods
            .iter()
            .zip(PALETTE)
            .map(|(m, colour)| Curve {
                values: m.curve.iter().take(CURVE_N).map(|row| row[t]).collect(),
                colour,
                label: m.label.clone(),
            })
            .collect()
    };
    let title = match header {
        Some((queries, database)) => format!("recall@N of each method: {queries} queries, {database} database tiles"),
        None => "recall@N of each method".into(),
    };
    chart::write(path, (1500, 540), |root| {
        let panels = root.titled(&title, font(19.0))?;
        for (t, (area, threshold)) in panels.split_evenly((1, 3)).iter().zip(THRESHOLDS_M).enumerate() {
            recall_panel(area, &format!("top-N within {threshold} m"), &curves_at(t))?;
        }
        Ok(())
    })
}
