//! A picture of a simulated scan for people: its points from above, coloured by label, over the
//! training tile of its pose (the map's preview colours, faded), north up, with a legend.

use super::material::colour;
use super::scan::{Pose, SimScan};
use crate::consts::{PPM, TILE_PX, TILE_SIZE_M};
use crate::map::mosaic::{Mosaic, Region};
use crate::util::plot::Canvas;

/// Pixels of the picture per tile pixel (0.5 m): 4 gives 8 px per metre.
const SCALE: usize = 4;
const LEGEND_W: usize = 150;

/// The preview of `scan`, taken at `pose`, over `mosaic`; returns (width, height, RGB).
pub fn render(mosaic: &Mosaic, pose: &Pose, scan: &SimScan) -> (usize, usize, Vec<u8>) {
    let [cx, cy, _] = pose.position;
    let crop = mosaic.crop([cx, cy]);
    let half = TILE_SIZE_M / 2.0;
    let tile = Mosaic {
        region: Region { xmin: cx - half, ymin: cy - half, xmax: cx + half, ymax: cy + half },
        width: TILE_PX,
        height: TILE_PX,
        data: crop.raster,
    };
    let (map_w, _, map_rgb) = crate::map::preview::render(&tile);
    let side = TILE_PX * SCALE;
    let mut cv = Canvas::new(side + LEGEND_W, side, [255, 255, 255]);
    for y in 0..side {
        for x in 0..side {
            let i = 3 * ((y / SCALE) * map_w + x / SCALE);
            let fade = |v: u8| ((v as u16 + 2 * 255) / 3) as u8;
            cv.set(x, y, [fade(map_rgb[i]), fade(map_rgb[i + 1]), fade(map_rgb[i + 2])]);
        }
    }
    // points in the crop's pixel frame: the crop's pixel (0, 0) is its north-west corner
    let (s, c) = pose.heading.sin_cos();
    let px_per_m = PPM * SCALE as f64;
    let mut present: Vec<u16> = Vec::new();
    // ground first, so that objects are drawn over it
    let mut order: Vec<usize> = (0..scan.points.len()).collect();
    order.sort_by_key(|&i| (scan.points[i][2] > -1.5) as u8);
    for i in order {
        let p = scan.points[i];
        let (x, y) = (c * p[0] as f64 - s * p[1] as f64, s * p[0] as f64 + c * p[1] as f64);
        let (u, v) = ((x + half) * px_per_m, (half - y) * px_per_m);
        if u < 0.0 || v < 0.0 || u >= side as f64 || v >= side as f64 {
            continue;
        }
        let label = (scan.labels[i] & 0xFFFF) as u16;
        if !present.contains(&label) {
            present.push(label);
        }
        cv.set(u as usize, v as usize, colour(label).0);
    }
    // the sensor and its heading
    let centre = (side as f64 / 2.0, side as f64 / 2.0);
    cv.line(centre, (centre.0 + 24.0 * c, centre.1 - 24.0 * s), [0, 0, 0], 3);
    cv.dot(centre, 5.0, [0, 0, 0]);
    present.sort();
    let x0 = side + 8;
    for (k, l) in present.iter().enumerate() {
        let (col, name) = colour(*l);
        let y = 8 + 14 * k;
        for d in 0..81 {
            cv.set(x0 + d % 9, y + d / 9, col);
        }
        cv.text(x0 + 14, y + 1, name);
    }
    cv.text(x0, side - 30, "100 m x 100 m");
    cv.text(x0, side - 18, "(c) OSM, ODbL");
    (cv.width, cv.height, cv.rgb)
}
