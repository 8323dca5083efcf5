//! The pictures of evaluations: recall@N curves (`recall_curve.png`, `comparison.png`) and the
//! queries over the map with their top-1 results (`trajectory.png`).

use super::QueryResult;
use crate::error::Result;
use crate::ranking::CURVE_N;
use crate::util::chart::{self, font, Area, Drawn};
use plotters::prelude::*;
use std::path::Path;

/// One curve of a recall@N chart: recall at N = 1..=CURVE_N.
pub(super) struct Curve {
    pub values: Vec<f64>,
    pub colour: RGBColor,
    pub label: String,
}

/// A recall@N chart on `area`: axes with their names, a grid, the curves and their legend.
pub(super) fn recall_panel(area: &Area, title: &str, curves: &[Curve]) -> Drawn {
    let mut chart = ChartBuilder::on(area)
        .caption(title, font(17.0))
        .margin(14)
        .x_label_area_size(46)
        .y_label_area_size(58)
        .build_cartesian_2d(1..CURVE_N as i32, 0f64..1f64)?;
    chart::quiet_grid(&mut chart.configure_mesh())
        .x_desc("N (tiles retrieved)")
        .y_desc("recall (share of queries)")
        .draw()?;
    for c in curves {
        let style = c.colour.stroke_width(2);
        let points = c.values.iter().enumerate().map(|(i, &v)| (i as i32 + 1, v));
        chart
            .draw_series(LineSeries::new(points, style))?
            .label(c.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
    }
    chart::legend(&mut chart, SeriesLabelPosition::LowerRight)
}

/// The map behind the trajectory: the database's preview picture and where it lies.
pub(super) struct MapPicture {
    /// The preview's pixels (RGB), `width` x `height`.
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
    /// The region's West and North edges, m, and its pixels per metre.
    pub west: f64,
    pub north: f64,
    pub ppm: f64,
    /// Map columns of the preview (the legend lies to their right).
    pub map_width: usize,
}

/// Errors from 0 up to this, m, run green to yellow; beyond it, yellow to red.
const ERROR_MID_M: f64 = 10.0;
/// Errors of this and more are red.
const ERROR_MAX_M: f64 = 100.0;
/// The smallest side of the trajectory's view, m (so a few close queries are not a blur).
const MIN_VIEW_M: f64 = 60.0;
/// The trajectory's plotting area, px (square: one metre is as long both ways).
const VIEW_PX: u32 = 760;
/// The trajectory picture's margins around the plotting area (axes, title, legend), px.
const LEFT: u32 = 78;
const RIGHT: u32 = 170;
const TOP: u32 = 44;
const BOTTOM: u32 = 58;

/// The colour of a top-1 error of `d` m: green at 1 m and less, yellow at 10 m, red from 100 m,
/// on a logarithmic scale.
pub(super) fn error_colour(d: f64) -> RGBColor {
    let (green, yellow, red) = ([0.0, 150.0, 60.0], [235.0, 185.0, 0.0], [205.0, 20.0, 20.0]);
    let f = (d.max(1.0).log10() / ERROR_MAX_M.log10()).clamp(0.0, 1.0);
    let mid = ERROR_MID_M.log10() / ERROR_MAX_M.log10();
    let (a, b, t) = if f <= mid { (green, yellow, f / mid) } else { (yellow, red, (f - mid) / (1.0 - mid)) };
    let c = |k: usize| (a[k] + t * (b[k] - a[k])).round() as u8;
    RGBColor(c(0), c(1), c(2))
}

/// A square East-North view holding every query and top-1 result (or, with none, the database),
/// padded: (west, south, side) in m.
fn view(queries: &[QueryResult], db_xy: &[[f64; 2]]) -> (f64, f64, f64) {
    let mut points: Vec<[f64; 2]> =
        queries.iter().flat_map(|q| std::iter::once(q.xy).chain(q.top1.as_ref().map(|t| t.xy))).collect();
    if points.is_empty() {
        points = db_xy.to_vec();
    }
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    for p in &points {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if points.is_empty() {
        (lo, hi) = ([0.0; 2], [0.0; 2]);
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]);
    let side = (span * 1.15 + 20.0).max(MIN_VIEW_M);
    let centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    (centre[0] - side / 2.0, centre[1] - side / 2.0, side)
}

/// `trajectory.png`: each query's true position (a black dot) joined to its top-1 tile (a cross)
/// by a line coloured by the error, over the map (faded) or the database tiles' positions (grey),
/// with axes in metres, a scale bar and a legend of the colours.
pub(super) fn write_trajectory(
    path: &Path,
    queries: &[QueryResult],
    db_xy: &[[f64; 2]],
    map: Option<&MapPicture>,
) -> Result<()> {
    let (west, south, side) = view(queries, db_xy);
    let (width, height) = (LEFT + VIEW_PX + RIGHT, TOP + VIEW_PX + BOTTOM);
    let hits = queries.iter().filter(|q| q.hit[2]).count();
    let title = format!("top-1 tile of each query: {hits} of {} within 10 m", queries.len());
    chart::write(path, (width, height), |root| {
        root.draw(&Text::new(title.as_str(), (LEFT as i32, 12), font(18.0)))?;
        let inner = root.margin(TOP, BOTTOM - 50, LEFT - 70, RIGHT);
        let mut c = ChartBuilder::on(&inner)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(west..west + side, south..south + side)?;
        let (px, py) = c.plotting_area().get_pixel_range();
        if let Some(m) = map {
            // The map under the plot, faded to 55 % so the results stand out.
            for y in py.clone() {
                for x in px.clone() {
                    let e = west + (f64::from(x - px.start) + 0.5) / f64::from(VIEW_PX) * side;
                    let n = south + side - (f64::from(y - py.start) + 0.5) / f64::from(VIEW_PX) * side;
                    let (u, v) = ((e - m.west) * m.ppm, (m.north - n) * m.ppm);
                    let inside = u >= 0.0 && v >= 0.0 && (u as usize) < m.map_width && (v as usize) < m.height;
                    let rgb = if inside {
                        let i = 3 * (v as usize * m.width + u as usize);
                        let fade = |k: usize| (0.55 * f64::from(m.rgb[i + k]) + 0.45 * 255.0) as u8;
                        RGBColor(fade(0), fade(1), fade(2))
                    } else {
                        RGBColor(228, 228, 228)
                    };
                    root.draw_pixel((x, y), &rgb)?;
                }
            }
        } else {
            c.draw_series(db_xy.iter().map(|p| Circle::new((p[0], p[1]), 1, RGBColor(175, 175, 175).filled())))?;
        }
        chart::quiet_grid(&mut c.configure_mesh())
            .disable_mesh()
            .x_desc("east (m)")
            .y_desc("north (m)")
            .x_label_formatter(&|v| metres(*v, side))
            .y_label_formatter(&|v| metres(*v, side))
            .draw()?;
        // The worst first, so that the short (green) lines are not buried under the long ones.
        let mut ranked: Vec<(&QueryResult, &super::Top1)> =
            queries.iter().filter_map(|q| q.top1.as_ref().map(|t| (q, t))).collect();
        ranked.sort_by(|a, b| b.1.distance.total_cmp(&a.1.distance));
        for (q, t) in ranked {
            let colour = error_colour(t.distance);
            c.draw_series(std::iter::once(PathElement::new(
                vec![(q.xy[0], q.xy[1]), (t.xy[0], t.xy[1])],
                colour.stroke_width(2),
            )))?;
            c.draw_series(std::iter::once(Cross::new((t.xy[0], t.xy[1]), 5, colour.stroke_width(2))))?;
        }
        c.draw_series(queries.iter().map(|q| Circle::new((q.xy[0], q.xy[1]), 2, BLACK.filled())))?;
        // The scale bar, lower left inside the plot.
        let bar = crate::util::plot::scale_bar_length(side);
        let bar_px = (bar / side * f64::from(VIEW_PX)).round() as i32;
        let (x0, y0) = (px.start + 16, py.end - 22);
        root.draw(&Rectangle::new([(x0 - 8, y0 - 26), (x0 + bar_px + 8, y0 + 10)], WHITE.mix(0.85).filled()))?;
        root.draw(&Rectangle::new([(x0, y0), (x0 + bar_px, y0 + 5)], BLACK.filled()))?;
        root.draw(&Text::new(format!("{bar} m"), (x0, y0 - 22), font(14.0)))?;
        error_legend(root, (px.end + 20, py.start), map.is_some())?;
        Ok(())
    })
}

/// A tick's value in metres, with a decimal only in a view of under 20 m.
fn metres(v: f64, side: f64) -> String {
    if side < 20.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.0}")
    }
}

/// The legend right of the trajectory: the markers, then the error colour bar (1 to 100 m).
fn error_legend(root: &Area, (x, y): (i32, i32), map: bool) -> Drawn {
    root.draw(&Circle::new((x + 6, y + 8), 4, BLACK.filled()))?;
    root.draw(&Text::new("query (true", (x + 18, y), font(13.0)))?;
    root.draw(&Text::new("position)", (x + 18, y + 15), font(13.0)))?;
    root.draw(&Cross::new((x + 6, y + 44), 5, BLACK.stroke_width(2)))?;
    root.draw(&Text::new("its top-1 tile", (x + 18, y + 37), font(13.0)))?;
    root.draw(&Text::new("top-1 error", (x, y + 76), font(14.0)))?;
    let (bar_top, bar_h) = (y + 98, 200);
    for k in 0..bar_h {
        // From 100 m at the top to 1 m at the bottom, logarithmic.
        let d = 10f64.powf(2.0 * f64::from(bar_h - k) / f64::from(bar_h));
        root.draw(&PathElement::new(vec![(x, bar_top + k), (x + 18, bar_top + k)], error_colour(d)))?;
    }
    for (label, at) in [("100 m +", 0), ("10 m", bar_h / 2), ("1 m", bar_h)] {
        root.draw(&Text::new(label, (x + 26, bar_top + at - 7), font(13.0)))?;
    }
    if map {
        root.draw(&Text::new("map: (c) OpenStreetMap", (x, bar_top + bar_h + 40), font(12.0)))?;
        root.draw(&Text::new("contributors, ODbL", (x, bar_top + bar_h + 55), font(12.0)))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_colours_run_green_yellow_red() {
        assert_eq!(error_colour(0.2), RGBColor(0, 150, 60));
        assert_eq!(error_colour(1.0), RGBColor(0, 150, 60));
        assert_eq!(error_colour(10.0), RGBColor(235, 185, 0));
        assert_eq!(error_colour(100.0), RGBColor(205, 20, 20));
        assert_eq!(error_colour(5000.0), RGBColor(205, 20, 20));
        let (a, b) = (error_colour(3.0), error_colour(30.0));
        assert!(a.0 > 0 && a.0 < 235 && b.1 < 185 && b.1 > 20, "{a:?} {b:?}");
    }

    fn query(xy: [f64; 2], top1: [f64; 2]) -> QueryResult {
        let distance = ((xy[0] - top1[0]).powi(2) + (xy[1] - top1[1]).powi(2)).sqrt();
        let t = super::super::Top1 { row: 0, xy: top1, distance, similarity: 0.5 };
        QueryResult { frame: 0, xy, top1: Some(t), hit: [false, distance <= 5.0, distance <= 10.0] }
    }

    /// The pixel of the East-North point `p` in a trajectory of `queries` (from the view).
    fn pixel(queries: &[QueryResult], p: [f64; 2]) -> (usize, usize) {
        let (west, south, side) = view(queries, &[]);
        let f = f64::from(VIEW_PX) / side;
        let x = f64::from(LEFT) + (p[0] - west) * f;
        let y = f64::from(TOP) + (south + side - p[1]) * f;
        (x as usize, y as usize)
    }

    #[test]
    fn each_query_is_joined_to_its_top1_in_the_colour_of_its_error() {
        let d = std::env::temp_dir().join(format!("opal-trajectory-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        // A query 3 m from its top-1 tile, one 150 m away; the map is one colour (blue).
        let queries = [query([0.0, 0.0], [3.0, 0.0]), query([0.0, 40.0], [150.0, 40.0])];
        let map = MapPicture {
            width: 200,
            height: 100,
            rgb: [0u8, 0, 255].repeat(200 * 100),
            west: -100.0,
            north: 100.0,
            ppm: 1.0,
            map_width: 180,
        };
        let path = d.join("trajectory.png");
        write_trajectory(&path, &queries, &[], Some(&map)).unwrap();
        let (w, h, rgb) = crate::util::output::read_rgb_png(&path).unwrap();
        assert_eq!((w, h), ((LEFT + VIEW_PX + RIGHT) as usize, (TOP + VIEW_PX + BOTTOM) as usize));
        let at = |(x, y): (usize, usize)| [rgb[3 * (y * w + x)], rgb[3 * (y * w + x) + 1], rgb[3 * (y * w + x) + 2]];
        let near = |(x, y): (usize, usize), c: RGBColor| {
            (y - 2..=y + 2).any(|yy| (x - 2..=x + 2).any(|xx| at((xx, yy)) == [c.0, c.1, c.2]))
        };
        // Half-way along each line: its error's colour.
        assert!(near(pixel(&queries, [1.8, 0.0]), error_colour(3.0)), "the 3 m line");
        assert!(near(pixel(&queries, [75.0, 40.0]), error_colour(150.0)), "the 150 m line");
        // The true positions are black dots.
        assert_eq!(at(pixel(&queries, [0.0, 40.0])), [0, 0, 0]);
        // The map, faded, where it lies (x < 80 m, y > 0), and grey beyond its map columns.
        let faded = [114, 114, 255];
        assert_eq!(at(pixel(&queries, [20.0, 20.0])), faded);
        assert_eq!(at(pixel(&queries, [120.0, 20.0])), [228, 228, 228]);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
