//! A colour picture of a class mosaic for people: areas filled, ways drawn over them, nodes as
//! 3 x 3 dots, and a legend of the classes present with the OSM attribution; optionally a drive
//! over it with a scale bar.

use crate::consts::PPM;
use crate::map::classes::Channel;
use crate::map::mosaic::Mosaic;
use crate::util::plot::Canvas;

const BACKGROUND: [u8; 3] = [245, 245, 240];
const LEGEND_W: usize = 220;
const LINE_H: usize = 12;

/// A distinct colour per node class, spread around the hue circle.
fn node_colour(index: usize) -> [u8; 3] {
    let h = (index as f64 * 137.508) % 360.0 / 60.0;
    let x = 1.0 - (h % 2.0 - 1.0).abs();
    let (r, g, b) = match h as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    [(r * 220.0) as u8, (g * 220.0) as u8, (b * 220.0) as u8]
}

/// The colour of pixel value `value` (1-based class) of `channel`: the class table's, else the
/// class's hue.
fn colour(channel: Channel, value: u8) -> [u8; 3] {
    let i = value as usize - 1;
    channel.table()[i].colour.unwrap_or_else(|| node_colour(i))
}

/// Render the preview as interleaved RGB; returns (width, height, pixels).
pub fn render(mosaic: &Mosaic) -> (usize, usize, Vec<u8>) {
    let cv = canvas(mosaic);
    (cv.width, cv.height, cv.rgb)
}

/// Colour of a drive drawn over the preview.
const DRIVE: [u8; 3] = [220, 20, 60];

/// The preview with a drive over it (`drive`: positions in metres East/North of the mosaic's
/// origin, in order; a red line with its start as a dot) and a scale bar, bottom left; the map
/// at 1/`shrink` of the mosaic's resolution (each block of `shrink` x `shrink` pixels shows the
/// highest class index of each channel in it, so that thin ways stay), the legend at full size.
pub fn render_with_drive(mosaic: &Mosaic, drive: &[[f64; 2]], shrink: usize) -> (usize, usize, Vec<u8>) {
    let small = shrunk(mosaic, shrink.max(1));
    let mut cv = canvas(&small);
    let r = &small.region;
    let ppm = PPM / shrink.max(1) as f64;
    let px = |p: &[f64; 2]| ((p[0] - r.xmin) * ppm, (r.ymax - p[1]) * ppm);
    for w in drive.windows(2) {
        cv.line(px(&w[0]), px(&w[1]), DRIVE, 3);
    }
    if let Some(first) = drive.first() {
        cv.dot(px(first), 6.0, DRIVE);
    }
    // the scale bar: a round length of about a fifth of the width, with its label above it
    cv.scale_bar((12.0, small.height as f64 - 14.0), r.xmax - r.xmin, ppm);
    (cv.width, cv.height, cv.rgb)
}

/// The mosaic at 1/k of its resolution: per channel, the highest value of each k x k block.
fn shrunk(mosaic: &Mosaic, k: usize) -> Mosaic {
    if k == 1 {
        return mosaic.clone();
    }
    let (w, h) = (mosaic.width.div_ceil(k), mosaic.height.div_ceil(k));
    let mut data = vec![0u8; 3 * w * h];
    let plane = mosaic.width * mosaic.height;
    for c in 0..3 {
        for y in 0..mosaic.height {
            for x in 0..mosaic.width {
                let v = mosaic.data[c * plane + y * mosaic.width + x];
                let out = &mut data[c * w * h + (y / k) * w + x / k];
                *out = (*out).max(v);
            }
        }
    }
    Mosaic { region: mosaic.region, width: w, height: h, data }
}

fn canvas(mosaic: &Mosaic) -> Canvas {
    let (w, h) = (mosaic.width, mosaic.height);
    let hist = mosaic.histogram();
    let entries: usize = hist.iter().map(|hc| hc.iter().skip(1).filter(|&&n| n > 0).count() + 2).sum();
    let legend_h = (entries + 4) * LINE_H;
    let mut cv = Canvas::new(w + LEGEND_W, h.max(legend_h), BACKGROUND);
    let plane = w * h;
    let (areas, ways, nodes) = (&mosaic.data[..plane], &mosaic.data[plane..2 * plane], &mosaic.data[2 * plane..]);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if ways[i] > 0 {
                cv.set(x, y, colour(Channel::Ways, ways[i]));
            } else if areas[i] > 0 {
                cv.set(x, y, colour(Channel::Areas, areas[i]));
            }
        }
    }
    for y in 0..h {
        for x in 0..w {
            let v = nodes[y * w + x];
            if v > 0 {
                for (dx, dy) in (0..9).map(|k| (k % 3, k / 3)) {
                    if x + dx >= 1 && y + dy >= 1 && x + dx - 1 < w && y + dy - 1 < h {
                        cv.set(x + dx - 1, y + dy - 1, colour(Channel::Nodes, v));
                    }
                }
            }
        }
    }
    let x0 = w + 8;
    let mut y = 6;
    for (c, ch) in Channel::ALL.iter().enumerate() {
        cv.text(x0, y, ch.name());
        y += LINE_H;
        for (v, &n) in hist[c].iter().enumerate().skip(1) {
            if n == 0 {
                continue;
            }
            let col = colour(*ch, v as u8);
            for dy in 0..9 {
                for dx in 0..9 {
                    cv.set(x0 + dx, y + dy, col);
                }
            }
            cv.text(x0 + 14, y + 1, ch.table()[v - 1].name);
            y += LINE_H;
        }
        y += LINE_H;
    }
    cv.text(x0, y, "(c) OpenStreetMap");
    cv.text(x0, y + LINE_H, "contributors, ODbL");
    cv
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::mosaic::Region;

    #[test]
    fn a_drive_is_drawn_where_it_went_with_a_scale_bar_at_the_shrunk_resolution() {
        // 100 m x 100 m of empty map, at 0.5 m per pixel
        let region = Region::new(0.0, 0.0, 100.0, 100.0).unwrap();
        let mosaic = Mosaic { region, width: 200, height: 200, data: vec![0; 3 * 200 * 200] };
        let (w, h, rgb) = render_with_drive(&mosaic, &[[10.0, 70.0], [90.0, 70.0]], 2);
        assert_eq!((w, h.min(100)), (100 + LEGEND_W, 100));
        let at = |x: usize, y: usize| [rgb[3 * (y * w + x)], rgb[3 * (y * w + x) + 1], rgb[3 * (y * w + x) + 2]];
        // 1 m per pixel: the drive runs along row 30 from column 10 to 90
        assert_eq!(at(50, 30), DRIVE);
        assert_eq!(at(50, 60), BACKGROUND);
        // the scale bar: 20 m (a fifth of 100 m), 20 px from x = 12, 14 px above the bottom
        assert_eq!(at(20, 100 - 14), [0, 0, 0]);
        assert_eq!(at(40, 100 - 14), BACKGROUND);
        // the mosaic's own preview keeps its resolution
        assert_eq!(render(&mosaic).0, 200 + LEGEND_W);
    }
}
