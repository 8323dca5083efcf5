//! `track.png`: the map around the drive (the road database's preview, or its road tiles where
//! the preview is missing), the true drive as a purple line, each frame's single-scan top-1 as a
//! small dot and its tracked position as a large one, both coloured by their error (green within
//! 5 m, orange within 10 m, red beyond; blue without a trajectory), a key and a scale bar.

use super::job::TrackRow;
use crate::consts::PPM;
use crate::map::mosaic::Region;
use crate::util::plot::Canvas;

/// Metres of map shown around the drive.
const MARGIN_M: f64 = 60.0;
/// The picture's longest side at most, pixels (a blank map is drawn at a coarser scale).
const MAX_SIDE_PX: f64 = 2400.0;
const NEAR: [u8; 3] = [30, 160, 60];
const MIDDLE: [u8; 3] = [240, 150, 20];
const FAR: [u8; 3] = [210, 30, 30];
const UNKNOWN: [u8; 3] = [40, 90, 220];
const ROAD: [u8; 3] = [190, 190, 190];
const TRUTH: [u8; 3] = [150, 0, 170];

fn colour(error: Option<f64>) -> [u8; 3] {
    match error {
        None => UNKNOWN,
        Some(e) if e <= 5.0 => NEAR,
        Some(e) if e <= 10.0 => MIDDLE,
        Some(_) => FAR,
    }
}

/// The map to draw on: a preview picture (full resolution, [`PPM`]) of `region`.
pub struct Background {
    pub canvas: Canvas,
    pub region: Region,
}

/// The picture of `rows` (positions in the index's frame) over `background`, or over `roads`
/// (the index's tile positions) on a blank map.
pub fn draw(rows: &[TrackRow], background: Option<Background>, roads: &[[f64; 2]]) -> Canvas {
    let points: Vec<[f64; 2]> = rows.iter().flat_map(|r| [r.truth_xy, r.xy]).flatten().collect();
    let bound = |f: fn(&[f64; 2]) -> f64, max: bool| {
        let v = points.iter().map(f);
        if max {
            v.fold(f64::NEG_INFINITY, f64::max) + MARGIN_M
        } else {
            v.fold(f64::INFINITY, f64::min) - MARGIN_M
        }
    };
    let (mut x0, mut y0, mut x1, mut y1) =
        (bound(|p| p[0], false), bound(|p| p[1], false), bound(|p| p[0], true), bound(|p| p[1], true));
    if points.is_empty() {
        (x0, y0, x1, y1) = (0.0, 0.0, 100.0, 100.0);
    }
    let blank = background.is_none();
    let (mut cv, ppm, left, top) = match background {
        Some(b) => {
            let r = b.region;
            let (x0, y0, x1, y1) = (x0.max(r.xmin), y0.max(r.ymin), x1.min(r.xmax), y1.min(r.ymax));
            let (px, py) = (((x0 - r.xmin) * PPM) as usize, ((r.ymax - y1) * PPM) as usize);
            let (w, h) = (((x1 - x0) * PPM).max(1.0) as usize, ((y1 - y0) * PPM).max(1.0) as usize);
            (b.canvas.crop(px, py, w, h), PPM, r.xmin + px as f64 / PPM, r.ymax - py as f64 / PPM)
        }
        None => {
            let ppm = PPM.min(MAX_SIDE_PX / (x1 - x0).max(y1 - y0));
            let cv = Canvas::new(((x1 - x0) * ppm) as usize + 1, ((y1 - y0) * ppm) as usize + 1, [250, 250, 248]);
            (cv, ppm, x0, y1)
        }
    };
    let px = |p: [f64; 2]| ((p[0] - left) * ppm, (top - p[1]) * ppm);
    if cv.width <= 1 || cv.height <= 1 {
        return cv;
    }
    if blank {
        for &p in roads {
            cv.dot(px(p), 1.0, ROAD);
        }
    }
    let truth: Vec<[f64; 2]> = rows.iter().filter_map(|r| r.truth_xy).collect();
    for w in truth.windows(2) {
        cv.line(px(w[0]), px(w[1]), TRUTH, 3);
    }
    for r in rows {
        if let Some(p) = r.single_xy {
            cv.dot(px(p), 2.0, colour(r.single_error_m));
        }
    }
    for r in rows {
        if let Some(p) = r.xy {
            cv.dot(px(p), 4.5, [0, 0, 0]);
            cv.dot(px(p), 3.5, colour(r.error_m));
        }
    }
    key(&mut cv);
    let span = cv.width as f64 / ppm;
    cv.scale_bar((12.0, cv.height as f64 - 14.0), span, ppm);
    cv
}

/// What the marks mean, top left on white.
fn key(cv: &mut Canvas) {
    let lines = [
        (None, "purple line: true drive"),
        (Some(4.5), "large dot: tracked position"),
        (Some(2.0), "small dot: single-scan top-1"),
        (None, "green <= 5 m, orange <= 10 m,"),
        (None, "red > 10 m from the truth"),
    ];
    cv.fill(4, 4, 8 * 31 + 24, 12 * lines.len() + 8, [255, 255, 255]);
    for (i, (dot, text)) in lines.iter().enumerate() {
        let y = 8 + 12 * i;
        if let Some(r) = dot {
            cv.dot((14.0, y as f64 + 4.0), *r, NEAR);
        }
        cv.text(26, y, text);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(truth: [f64; 2], est: [f64; 2], single: [f64; 2]) -> TrackRow {
        let d = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        TrackRow {
            frame: 0,
            scan_frame: 0,
            points: 1000,
            xy: Some(est),
            lat_lon: None,
            heading: None,
            confidence: 1.0,
            single_xy: Some(single),
            truth_xy: Some(truth),
            error_m: Some(d(truth, est)),
            single_error_m: Some(d(truth, single)),
            odometry_fallback: false,
            odometry_blind: false,
            odometry: crate::track::motion::Motion::STILL,
        }
    }

    #[test]
    fn marks_are_drawn_where_they_are_in_the_colour_of_their_error() {
        let rows = vec![row([0.0, 0.0], [2.0, 0.0], [0.0, 40.0]), row([100.0, 0.0], [100.0, 20.0], [101.0, 0.0])];
        let cv = draw(&rows, None, &[[50.0, 0.0]]);
        // 60 m around the true and tracked positions: x from -60 to 160 m, y from -60 to 80 m,
        // at 2 px per metre
        assert_eq!((cv.width, cv.height), (441, 281));
        let at = |p: [f64; 2]| {
            let (x, y) = (((p[0] + 60.0) * 2.0).round() as usize, ((80.0 - p[1]) * 2.0).round() as usize);
            [cv.rgb[3 * (y * cv.width + x)], cv.rgb[3 * (y * cv.width + x) + 1], cv.rgb[3 * (y * cv.width + x) + 2]]
        };
        assert_eq!(at([2.0, 0.0]), NEAR);
        assert_eq!(at([100.0, 20.0]), FAR);
        assert_eq!(at([0.0, 40.0]), FAR);
        assert_eq!(at([101.0, 0.0]), NEAR);
        // the true drive between the two frames
        assert_eq!(at([60.0, 0.0]), TRUTH);
    }
}
