//! The OSM branch's polar resampling and building visibility mask, bit for bit as the reference
//! computes them with PyTorch on the CPU in float32 (`OSM_Encoder.cartesian_to_polar` and
//! `generate_visibility_mask`, spec §7.1–§7.2; `golden-raster/polar_grid_torch_cpu_float32.json`).
//!
//! Sample (ring i, angle j) reads the tile bilinearly (align-corners, zero padding) at
//! `u = 100 + r_i cos θ_j`, `v = 100 − r_i sin θ_j` with `θ = linspace(−π, π, 360)` and
//! `r = linspace(0, 100 px, 480)`. The four taps and weights of every cell are precomputed once
//! ([`SampleTable`]), so a consumer needs no trigonometry.

use crate::consts::{POLAR_ORIGIN_PX, POLAR_RINGS, POLAR_SECTORS, TILE_PX};
use crate::map::classes::Class;
use std::sync::OnceLock;

/// `torch.linspace(start, end, n)` in float32 as PyTorch's CPU kernel computes it: a single
/// rounded step, `fma(step, i, start)` for the first half and `fma(-step, n-1-i, end)` after.
pub fn torch_linspace(start: f32, end: f32, n: usize) -> Vec<f32> {
    let step = ((end as f64 - start as f64) / (n - 1) as f64) as f32;
    let half = n / 2;
    (0..n)
        .map(|i| if i < half { step.mul_add(i as f32, start) } else { (-step).mul_add((n - 1 - i) as f32, end) })
        .collect()
}

/// Entries where PyTorch's float32 `cos` (SLEEF) differs by one ulp from the correctly rounded
/// value of `cos(θ_j)`: (angle index, float32 bits).
const TORCH_COS_PATCH: [(usize, u32); 20] = [
    (6, 0xbf7e96fc),
    (61, 0xbef6e4ba),
    (63, 0xbee70b78),
    (83, 0xbdf1625d),
    (119, 0x3efacf1e),
    (121, 0x3f052367),
    (138, 0x3f3f63d8),
    (142, 0x3f4ad061),
    (145, 0x3f52bb98),
    (176, 0x3f7f8514),
    (183, 0x3f7f8514),
    (214, 0x3f52bb98),
    (217, 0x3f4ad061),
    (221, 0x3f3f63d8),
    (238, 0x3f052367),
    (240, 0x3efacf1e),
    (276, 0xbdf1625d),
    (296, 0xbee70b78),
    (298, 0xbef6e4ba),
    (353, 0xbf7e96fc),
];

/// The same for `sin`.
const TORCH_SIN_PATCH: [(usize, u32); 26] = [
    (6, 0xbdd6ab13),
    (19, 0xbea72350),
    (32, 0xbf07ff37),
    (57, 0xbf5715d0),
    (77, 0xbf79a70f),
    (94, 0xbf7f4ac8),
    (114, 0xbf694977),
    (120, 0xbf5cf3b5),
    (126, 0xbf4e2ec7),
    (130, 0xbf43103f),
    (149, 0xbf0241bb),
    (152, 0xbeed05b4),
    (155, 0xbed4e0b4),
    (204, 0x3ed4e0b4),
    (207, 0x3eed05b4),
    (210, 0x3f0241bb),
    (229, 0x3f43103f),
    (233, 0x3f4e2ec7),
    (239, 0x3f5cf3b5),
    (245, 0x3f694977),
    (265, 0x3f7f4ac8),
    (282, 0x3f79a70f),
    (302, 0x3f5715d0),
    (327, 0x3f07ff37),
    (340, 0x3ea72350),
    (353, 0x3dd6ab13),
];

/// The float32 tables of the sampler.
#[derive(Debug, Clone, PartialEq)]
pub struct PolarGrid {
    pub theta: Vec<f32>,
    pub radius_px: Vec<f32>,
    pub cos: Vec<f32>,
    pub sin: Vec<f32>,
}

/// The sampler's tables (computed once).
pub fn grid() -> &'static PolarGrid {
    static G: OnceLock<PolarGrid> = OnceLock::new();
    G.get_or_init(|| {
        let pi = std::f32::consts::PI;
        let theta = torch_linspace(-pi, pi, POLAR_SECTORS);
        let radius_px = torch_linspace(0.0, POLAR_ORIGIN_PX, POLAR_RINGS);
        let mut cos: Vec<f32> = theta.iter().map(|&t| (t as f64).cos() as f32).collect();
        let mut sin: Vec<f32> = theta.iter().map(|&t| (t as f64).sin() as f32).collect();
        for (i, b) in TORCH_COS_PATCH {
            cos[i] = f32::from_bits(b);
        }
        for (i, b) in TORCH_SIN_PATCH {
            sin[i] = f32::from_bits(b);
        }
        PolarGrid { theta, radius_px, cos, sin }
    })
}

/// Bilinear taps of every polar cell, ring-major (`cell = ring * 360 + angle`): pixel indices
/// (`row * 200 + col`, or -1 for a tap outside the tile) and float32 weights in the order
/// north-west, north-east, south-west, south-east. The sample is
/// `((w0 v0 + w1 v1) + w2 v2) + w3 v3` with `v = 0` outside, in float32.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleTable {
    pub taps: Vec<[i32; 4]>,
    pub weights: Vec<[f32; 4]>,
}

/// The sampling table (computed once).
pub fn sample_table() -> &'static SampleTable {
    static T: OnceLock<SampleTable> = OnceLock::new();
    T.get_or_init(|| {
        let g = grid();
        let n = TILE_PX as i64;
        let size = (TILE_PX - 1) as f32;
        let half = size / 2.0;
        let mut taps = Vec::with_capacity(POLAR_RINGS * POLAR_SECTORS);
        let mut weights = Vec::with_capacity(POLAR_RINGS * POLAR_SECTORS);
        for &r in &g.radius_px {
            for j in 0..POLAR_SECTORS {
                // grid = (u / 199) * 2 - 1, then align-corners unnormalisation (g + 1) * 99.5
                let u = POLAR_ORIGIN_PX + r * g.cos[j];
                let v = POLAR_ORIGIN_PX - r * g.sin[j];
                let ix = ((u / size) * 2.0 - 1.0 + 1.0) * half;
                let iy = ((v / size) * 2.0 - 1.0 + 1.0) * half;
                let (x0, y0) = (ix.floor(), iy.floor());
                let (dx, dy) = (ix - x0, iy - y0);
                let w = [(1.0 - dy) * (1.0 - dx), (1.0 - dy) * dx, dy * (1.0 - dx), dy * dx];
                let (x0, y0) = (x0 as i64, y0 as i64);
                let tap = |x: i64, y: i64| if x >= 0 && y >= 0 && x < n && y < n { (y * n + x) as i32 } else { -1 };
                taps.push([tap(x0, y0), tap(x0 + 1, y0), tap(x0, y0 + 1), tap(x0 + 1, y0 + 1)]);
                weights.push(w);
            }
        }
        SampleTable { taps, weights }
    })
}

/// Resample a 200 x 200 float image to the polar grid (`[480, 360]`, ring-major).
pub fn resample(image: &[f32]) -> Vec<f32> {
    (0..POLAR_RINGS * POLAR_SECTORS).map(|c| sample_cell(image, c)).collect()
}

/// The sample of polar cell `c` (ring * 360 + angle), in PyTorch's order of operations.
#[inline]
fn sample_cell(image: &[f32], c: usize) -> f32 {
    let t = sample_table();
    let (tap, w) = (t.taps[c], t.weights[c]);
    let v = |k: usize| if tap[k] >= 0 { image[tap[k] as usize] } else { 0.0 };
    w[0] * v(0) + w[1] * v(1) + w[2] * v(2) + w[3] * v(3)
}

/// The polar image of a tile's building outlines (`ways == building_outline` as 0/1).
pub fn polar_building(raster: &[u8]) -> Vec<f32> {
    resample(&building_image(raster))
}

/// `ways == building_outline` of a tile as a 0/1 float image.
fn building_image(raster: &[u8]) -> Vec<f32> {
    let plane = TILE_PX * TILE_PX;
    raster[plane..2 * plane].iter().map(|&v| if v == Class::BUILDING_OUTLINE.index { 1.0 } else { 0.0 }).collect()
}

/// The OSM visibility mask of a tile as the first invisible ring per angle: the first ring whose
/// building sample is strictly above 0.5, or 479 when the ray hits none. Ring r of angle a is
/// visible iff `r < first[a]`.
pub fn first_invisible_ring(raster: &[u8]) -> [u16; POLAR_SECTORS] {
    let plane = TILE_PX * TILE_PX;
    let ways = &raster[plane..2 * plane];
    let none = [(POLAR_RINGS - 1) as u16; POLAR_SECTORS];
    if !ways.contains(&Class::BUILDING_OUTLINE.index) {
        return none;
    }
    let img = building_image(raster);
    // walk each ray outwards only as far as its first hit
    std::array::from_fn(|a| {
        (0..POLAR_RINGS).find(|&r| sample_cell(&img, r * POLAR_SECTORS + a) > 0.5).unwrap_or(POLAR_RINGS - 1) as u16
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linspace_ends_exactly() {
        let t = torch_linspace(-std::f32::consts::PI, std::f32::consts::PI, 360);
        assert_eq!((t[0], t[359]), (-std::f32::consts::PI, std::f32::consts::PI));
        let r = torch_linspace(0.0, 100.0, 480);
        assert_eq!((r[0], r[479]), (0.0, 100.0));
    }

    #[test]
    fn empty_tile_is_visible_to_ring_478() {
        let first = first_invisible_ring(&vec![0u8; crate::consts::TILE_BYTES]);
        assert!(first.iter().all(|&f| f == 479));
    }
}
