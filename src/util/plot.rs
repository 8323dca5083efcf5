//! A small RGB canvas for the pictures the tools write (map previews, recall curves,
//! trajectories, training curves): pixels, lines, dots, 8 x 8 bitmap text and plot axes.

use font8x8::UnicodeFonts;

/// Curve colours, in the order the pictures assign them (matplotlib's "tab10").
pub const PALETTE: [[u8; 3]; 8] = [
    [214, 39, 40],
    [31, 119, 180],
    [44, 160, 44],
    [148, 103, 189],
    [255, 127, 14],
    [23, 190, 207],
    [140, 86, 75],
    [227, 119, 194],
];

/// A plot's frame on a canvas: the panel's pixel rectangle and the data ranges it shows.
pub struct Axes {
    /// Top-left corner of the panel, in pixels.
    pub origin: (f64, f64),
    /// Width and height of the panel, in pixels.
    pub size: (f64, f64),
    pub x: (f64, f64),
    pub y: (f64, f64),
}

impl Axes {
    /// The pixel of the data point (x, y).
    pub fn px(&self, x: f64, y: f64) -> (f64, f64) {
        let fx = (x - self.x.0) / (self.x.1 - self.x.0);
        let fy = (y - self.y.0) / (self.y.1 - self.y.0);
        (self.origin.0 + fx * self.size.0, self.origin.1 + (1.0 - fy) * self.size.1)
    }

    /// The frame: `ticks` + 1 grid lines with their values on each axis, the title above and
    /// the x label below.
    pub fn draw(&self, c: &mut Canvas, ticks: usize, title: &str, x_label: &str) {
        let ((left, top), (w, h)) = (self.origin, self.size);
        for k in 0..=ticks {
            let f = k as f64 / ticks as f64;
            let (v, u) = (self.y.0 + f * (self.y.1 - self.y.0), self.x.0 + f * (self.x.1 - self.x.0));
            let (_, py) = self.px(self.x.0, v);
            let (px, _) = self.px(u, self.y.0);
            c.line((left, py), (left + w, py), [230, 230, 230], 1);
            let label = tick_label(v);
            c.text((left - 8.0 * label.len() as f64 - 6.0).max(0.0) as usize, py as usize - 4, &label);
            c.line((px, top + h), (px, top + h + 4.0), [0, 0, 0], 1);
            let label = tick_label(u);
            c.text((px - 4.0 * label.len() as f64).max(0.0) as usize, (top + h + 8.0) as usize, &label);
        }
        c.line((left, top), (left, top + h), [0, 0, 0], 1);
        c.line((left, top + h), (left + w, top + h), [0, 0, 0], 1);
        c.text(left as usize, (top - 20.0).max(0.0) as usize, title);
        let centre = left + w / 2.0 - 4.0 * x_label.len() as f64;
        c.text(centre.max(0.0) as usize, (top + h + 22.0) as usize, x_label);
    }
}

/// A tick's value with no more digits than it needs.
fn tick_label(v: f64) -> String {
    if v == v.round() && v.abs() >= 1.0 {
        format!("{v:.0}")
    } else if (10.0 * v).round() == 10.0 * v {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// A round upper end for an axis showing values up to `v` (1, 2 or 5 times a power of ten).
pub fn nice_ceiling(v: f64) -> f64 {
    if v <= 0.0 || !v.is_finite() {
        return 1.0;
    }
    let p = 10f64.powf(v.log10().floor());
    [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * p).find(|&c| c >= v).unwrap_or(10.0 * p)
}

/// Interleaved 8-bit RGB, row-major.
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

impl Canvas {
    /// A canvas filled with `background`.
    pub fn new(width: usize, height: usize, background: [u8; 3]) -> Canvas {
        Canvas { width, height, rgb: background.iter().copied().cycle().take(3 * width * height).collect() }
    }

    pub fn set(&mut self, x: usize, y: usize, c: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = 3 * (y * self.width + x);
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Set a pixel given in signed coordinates (outside pixels are ignored).
    fn set_i(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 {
            self.set(x as usize, y as usize, c);
        }
    }

    /// Text in black, 8 px per character, top-left at (x, y).
    pub fn text(&mut self, x: usize, y: usize, s: &str) {
        self.text_in(x, y, s, [0, 0, 0]);
    }

    pub fn text_in(&mut self, x: usize, y: usize, s: &str, c: [u8; 3]) {
        for (k, ch) in s.chars().enumerate() {
            let Some(glyph) = font8x8::BASIC_FONTS.get(ch) else {
                continue;
            };
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) != 0 {
                        self.set(x + 8 * k + col, y + row, c);
                    }
                }
            }
        }
    }

    /// A line from (x0, y0) to (x1, y1), `width` px thick (Bresenham, square pen).
    pub fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3], width: i64) {
        let (mut x, mut y, x1, y1) = (x0.round() as i64, y0.round() as i64, x1.round() as i64, y1.round() as i64);
        let (dx, dy) = ((x1 - x).abs(), -(y1 - y).abs());
        let (sx, sy) = (if x < x1 { 1 } else { -1 }, if y < y1 { 1 } else { -1 });
        let mut err = dx + dy;
        let h = width / 2;
        loop {
            for oy in -h..width - h {
                for ox in -h..width - h {
                    self.set_i(x + ox, y + oy, c);
                }
            }
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// A filled disc of radius `r` px centred at (x, y).
    pub fn dot(&mut self, (x, y): (f64, f64), r: f64, c: [u8; 3]) {
        let (cx, cy, ri) = (x.round() as i64, y.round() as i64, r.ceil() as i64);
        for oy in -ri..=ri {
            for ox in -ri..=ri {
                if (ox * ox + oy * oy) as f64 <= r * r {
                    self.set_i(cx + ox, cy + oy, c);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ceiling_rounds_up_to_1_2_5() {
        assert_eq!(nice_ceiling(0.126), 0.2);
        assert_eq!(nice_ceiling(7.05), 10.0);
        assert_eq!(nice_ceiling(14.4), 20.0);
        assert_eq!(nice_ceiling(3.0), 5.0);
        assert_eq!(nice_ceiling(0.0), 1.0);
    }

    #[test]
    fn axes_map_the_data_corners_to_the_panel_corners() {
        let a = Axes { origin: (10.0, 20.0), size: (100.0, 50.0), x: (0.0, 4.0), y: (1.0, 3.0) };
        assert_eq!(a.px(0.0, 1.0), (10.0, 70.0));
        assert_eq!(a.px(4.0, 3.0), (110.0, 20.0));
        assert_eq!(a.px(2.0, 2.0), (60.0, 45.0));
    }
}
