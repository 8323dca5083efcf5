//! Training curves: the loss of every step (`metrics.csv`) and the validation of every epoch
//! (`epochs.csv`) of one or more runs, read back and drawn as one picture (`training.png`).

use crate::error::{Error, Result};
use crate::util::chart::{self, font, nice_ceiling, PALETTE};
use plotters::prelude::*;
use std::path::Path;

/// Steps over which the drawn training loss is averaged (the per-step loss is noisy).
const SMOOTHING_STEPS: usize = 10;

/// What a run's logs hold, for the picture.
#[derive(Debug, Clone, PartialEq)]
pub struct Curves {
    pub label: String,
    /// (step, loss) of every step.
    pub steps: Vec<(f64, f64)>,
    /// The validation of every epoch.
    pub epochs: Vec<EpochPoint>,
}

/// One epoch's validation, for the picture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochPoint {
    /// The step after the epoch.
    pub step: f64,
    pub val_loss: Option<f64>,
    pub val_top1: Option<f64>,
    /// Top-1 recall @5 m on the validation road databases.
    pub val_recall: Option<f64>,
}

/// A CSV log's rows as the values of the named columns (an empty cell is `None`).
fn read_columns(path: &Path, names: &[&str]) -> Result<Vec<Vec<Option<f64>>>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let columns = names
        .iter()
        .map(|n| {
            header.iter().position(|h| h == n).ok_or_else(|| Error::Input {
                path: path.into(),
                line: 1,
                msg: format!("no column `{n}` in the header"),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    lines
        .enumerate()
        .filter(|(_, l)| !l.is_empty())
        .map(|(i, l)| {
            let cells: Vec<&str> = l.split(',').collect();
            columns
                .iter()
                .zip(names)
                .map(|(&c, n)| match cells.get(c).copied().unwrap_or_default() {
                    "" => Ok(None),
                    v => v.parse().map(Some).map_err(|_| Error::Input {
                        path: path.into(),
                        line: i + 2,
                        msg: format!("`{n}` is not a number: {v:?}"),
                    }),
                })
                .collect()
        })
        .collect()
}

/// The curves of the run in `run_dir`, labelled `label`.
pub fn read(run_dir: &Path, label: &str) -> Result<Curves> {
    let need = |path: &Path, row: &[Option<f64>], line: usize| {
        row.iter().copied().collect::<Option<Vec<f64>>>().ok_or_else(|| Error::Input {
            path: path.into(),
            line,
            msg: "an empty step or loss".into(),
        })
    };
    // a run kept by its epochs alone (its per-step log gone) has no training-loss curve
    let metrics = run_dir.join("metrics.csv");
    let mut steps = Vec::new();
    if metrics.exists() {
        for (i, row) in read_columns(&metrics, &["step", "loss"])?.iter().enumerate() {
            let v = need(&metrics, row, i + 2)?;
            steps.push((v[0], v[1]));
        }
    }
    let path = run_dir.join("epochs.csv");
    let mut epochs = Vec::new();
    // runs from before the road validation have no `val_recall` column
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let has_recall = text.lines().next().is_some_and(|h| h.split(',').any(|c| c == "val_recall"));
    let names: &[&str] =
        if has_recall { &["step", "val_loss", "val_top1", "val_recall"] } else { &["step", "val_loss", "val_top1"] };
    for (i, row) in read_columns(&path, names)?.iter().enumerate() {
        let step = need(&path, &row[..1], i + 2)?[0];
        epochs.push(EpochPoint { step, val_loss: row[1], val_top1: row[2], val_recall: row.get(3).copied().flatten() });
    }
    Ok(Curves { label: label.into(), steps, epochs })
}

/// Running mean over the last `SMOOTHING_STEPS` values.
fn smoothed(steps: &[(f64, f64)]) -> Vec<(f64, f64)> {
    (0..steps.len())
        .map(|i| {
            let w = &steps[i.saturating_sub(SMOOTHING_STEPS - 1)..=i];
            (steps[i].0, w.iter().map(|p| p.1).sum::<f64>() / w.len() as f64)
        })
        .collect()
}

/// Width and height of [`write_picture`]'s charts, px.
pub const PICTURE_SIZE: (u32, u32) = (1200, 500);

/// Two charts side by side: the loss per step (training, smoothed: lines; validation after each
/// epoch: dots) and the validation top-1 and road recall after each epoch (dots and squares), a
/// colour per run, into the PNG `out`.
pub fn write_picture(runs: &[Curves], out: &Path) -> Result<()> {
    let max_step = runs
        .iter()
        .flat_map(|r| r.steps.iter().map(|p| p.0).chain(r.epochs.iter().map(|e| e.step)))
        .fold(1.0, f64::max);
    let loss = runs
        .iter()
        .flat_map(|r| smoothed(&r.steps).into_iter().map(|p| p.1).chain(r.epochs.iter().filter_map(|e| e.val_loss)))
        .fold(0.0, f64::max);
    let top1 = runs
        .iter()
        .flat_map(|r| r.epochs.iter().flat_map(|e| [e.val_top1, e.val_recall]).flatten())
        .fold(0.0, f64::max);
    let x = 0.0..nice_ceiling(max_step);
    chart::write(out, PICTURE_SIZE, |root| {
        let panels = root.split_evenly((1, 2));
        let titles = [
            ("loss (lines: training, mean of 10 steps; dots: validation)", "loss", nice_ceiling(loss)),
            (
                "validation (dots: own tile top-1; squares: road recall@5m)",
                "share of scans",
                nice_ceiling(top1.max(1e-3)),
            ),
        ];
        for (k, (area, (title, y_desc, y_max))) in panels.iter().zip(titles).enumerate() {
            let mut c = ChartBuilder::on(area)
                .caption(title, font(16.0))
                .margin(14)
                .x_label_area_size(46)
                .y_label_area_size(64)
                .build_cartesian_2d(x.clone(), 0.0..y_max)?;
            chart::quiet_grid(&mut c.configure_mesh())
                .x_desc("step")
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_desc(y_desc)
                .draw()?;
            for (run, colour) in runs.iter().zip(PALETTE.iter().cycle()) {
                let validation: Vec<(f64, f64)> = run
                    .epochs
                    .iter()
                    .filter_map(|e| if k == 0 { e.val_loss } else { e.val_top1 }.map(|v| (e.step, v)))
                    .collect();
                if k == 0 {
                    let style = colour.stroke_width(2);
                    c.draw_series(LineSeries::new(smoothed(&run.steps), style))?
                        .label(run.label.as_str())
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
                }
                c.draw_series(LineSeries::new(validation.iter().copied(), colour.stroke_width(1)))?;
                c.draw_series(validation.iter().map(|&p| Circle::new(p, 4, colour.filled())))?;
                if k == 1 {
                    let recall: Vec<(f64, f64)> =
                        run.epochs.iter().filter_map(|e| e.val_recall.map(|v| (e.step, v))).collect();
                    c.draw_series(LineSeries::new(recall.iter().copied(), colour.stroke_width(2)))?;
                    c.draw_series(recall.iter().map(|&(x, y)| {
                        EmptyElement::at((x, y)) + Rectangle::new([(-4, -4), (4, 4)], colour.filled())
                    }))?;
                }
            }
            if k == 0 {
                chart::legend(&mut c, SeriesLabelPosition::UpperRight)?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("opal-curves-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn reads_the_logs_the_training_writes() {
        let d = scratch("read");
        std::fs::write(d.join("metrics.csv"), "step,epoch,loss,lr,seconds\n1,1,5.5,1e-3,1.0\n2,1,4.5,1e-3,2.0\n")
            .unwrap();
        std::fs::write(
            d.join("epochs.csv"),
            "epoch,step,train_loss,val_loss,val_top1,train_top1,seconds\n1,2,5.0,7.25,0.125,,2.0\n",
        )
        .unwrap();
        let c = read(&d, "run").unwrap();
        assert_eq!(c.steps, vec![(1.0, 5.5), (2.0, 4.5)]);
        let point = EpochPoint { step: 2.0, val_loss: Some(7.25), val_top1: Some(0.125), val_recall: None };
        assert_eq!(c.epochs, vec![point], "a log from before the road recall");
        std::fs::write(
            d.join("epochs.csv"),
            "epoch,step,train_loss,val_loss,val_top1,val_recall,train_top1,seconds,cpu_seconds\n1,2,5.0,,,0.375,,2.0,3.5\n",
        )
        .unwrap();
        let point = EpochPoint { step: 2.0, val_loss: None, val_top1: None, val_recall: Some(0.375) };
        assert_eq!(read(&d, "run").unwrap().epochs, vec![point]);
        write_picture(&[c], &d.join("training.png")).unwrap();
        let (_, _, rgb) = crate::util::output::read_rgb_png(&d.join("training.png")).unwrap();
        let RGBColor(r, g, b) = PALETTE[0];
        assert!(rgb.chunks(3).any(|p| p == [r, g, b]), "the run's colour is drawn");
        // a run whose per-step log is gone: its epochs alone, still drawn
        std::fs::remove_file(d.join("metrics.csv")).unwrap();
        let kept = read(&d, "kept").unwrap();
        assert!(kept.steps.is_empty());
        assert_eq!(kept.epochs, vec![point]);
        write_picture(&[kept], &d.join("kept.png")).unwrap();
        let (w, _, rgb) = crate::util::output::read_rgb_png(&d.join("kept.png")).unwrap();
        let right_panel = rgb.chunks(3).enumerate().filter(|(i, _)| i % w >= w / 2);
        assert!(right_panel.into_iter().any(|(_, p)| p == [r, g, b]), "its validation is drawn");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_bad_cell_names_the_file_and_line() {
        let d = scratch("bad");
        std::fs::write(d.join("metrics.csv"), "step,epoch,loss\n1,1,5.5\n2,1,oops\n").unwrap();
        let e = read(&d, "run").unwrap_err().to_string();
        assert!(e.contains("metrics.csv:3") && e.contains("oops"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn smoothing_averages_the_last_steps() {
        let steps: Vec<(f64, f64)> = (0..20).map(|i| (i as f64, i as f64)).collect();
        let s = smoothed(&steps);
        assert_eq!(s[0], (0.0, 0.0));
        assert_eq!(s[1], (1.0, 0.5));
        assert_eq!(s[19], (19.0, 14.5));
    }
}
