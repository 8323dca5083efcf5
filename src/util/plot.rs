//! A small RGB canvas for the pixel pictures of `opal-build` (map previews, simulated scans):
//! pixels, lines, dots and 8 x 8 bitmap text. Charts with axes are `util::chart`'s.

use font8x8::UnicodeFonts;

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
        for (k, ch) in s.chars().enumerate() {
            let Some(glyph) = font8x8::BASIC_FONTS.get(ch) else {
                continue;
            };
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) != 0 {
                        self.set(x + 8 * k + col, y + row, [0, 0, 0]);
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

impl Canvas {
    /// A scale bar of a round length about a fifth of `span_m` metres, at `ppm` pixels per
    /// metre, its left end at (x0, y0), with its label above it.
    pub fn scale_bar(&mut self, (x0, y0): (f64, f64), span_m: f64, ppm: f64) {
        let metres = scale_bar_length(span_m);
        let x1 = x0 + metres * ppm;
        self.line((x0, y0), (x1, y0), [0, 0, 0], 3);
        for x in [x0, x1] {
            self.line((x, y0 - 6.0), (x, y0 + 2.0), [0, 0, 0], 2);
        }
        self.text(x0 as usize, (y0 - 18.0).max(0.0) as usize, &format!("{metres} m"));
    }

    /// The part `width` x `height` from (x0, y0) (clipped to the canvas).
    pub fn crop(&self, x0: usize, y0: usize, width: usize, height: usize) -> Canvas {
        let (x0, y0) = (x0.min(self.width), y0.min(self.height));
        let (w, h) = (width.min(self.width - x0), height.min(self.height - y0));
        let mut rgb = Vec::with_capacity(3 * w * h);
        for y in y0..y0 + h {
            rgb.extend_from_slice(&self.rgb[3 * (y * self.width + x0)..3 * (y * self.width + x0 + w)]);
        }
        Canvas { width: w, height: h, rgb }
    }

    /// A filled rectangle.
    pub fn fill(&mut self, x0: usize, y0: usize, width: usize, height: usize, c: [u8; 3]) {
        for y in y0..y0 + height {
            for x in x0..x0 + width {
                self.set(x, y, c);
            }
        }
    }
}

/// A round length for a scale bar of about `span / 5` (1, 2 or 5 times a power of ten).
pub fn scale_bar_length(span: f64) -> f64 {
    let target = (span / 5.0).max(1e-9);
    let p = 10f64.powf(target.log10().floor());
    [5.0, 2.0, 1.0].iter().map(|m| m * p).find(|&c| c <= target).unwrap_or(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_bars_are_round_and_about_a_fifth() {
        assert_eq!(scale_bar_length(100.0), 20.0);
        assert_eq!(scale_bar_length(60.0), 10.0);
        assert_eq!(scale_bar_length(2600.0), 500.0);
        assert_eq!(scale_bar_length(4.0), 0.5);
    }
}
