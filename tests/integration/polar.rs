//! The OSM polar sampler and building visibility mask against PyTorch's float32 outputs: the
//! 8 fixtures of `opal-reference/fixtures` and the 48 crops of `golden-raster/*/queries`.

use crate::util::{json, png_chw, read_le, shared};
use opal::map::polar::{first_invisible_ring, grid, polar_building};

/// Visible-cell mask from the first invisible ring per angle, ring-major, 255 = visible.
fn mask(first: &[u16; 360]) -> Vec<u8> {
    (0..480).flat_map(|r| first.iter().map(move |&f| if r < f as usize { 255 } else { 0 })).collect()
}

fn gray_png(path: &std::path::Path) -> Vec<u8> {
    let (_, _, rgb) = opal::util::output::read_rgb_png(path).unwrap();
    rgb.chunks_exact(3).map(|p| p[0]).collect()
}

#[test]
fn tables_equal_pytorch_float32() {
    let t = json(&shared("golden-raster/polar_grid_torch_cpu_float32.json"));
    let g = grid();
    for (name, ours) in [("theta", &g.theta), ("radius_px", &g.radius_px), ("cos_theta", &g.cos), ("sin_theta", &g.sin)]
    {
        let want: Vec<f32> = t[name].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
        assert_eq!(ours, &want, "{name}");
    }
}

#[test]
fn fixtures_polar_image_and_mask_are_bit_exact() {
    let dir = shared("opal-reference/fixtures");
    let f = json(&dir.join("fixtures.json"));
    let tiles = f["query_tiles"].as_array().unwrap();
    assert_eq!(tiles.len(), 8);
    for q in tiles {
        let (_, _, raster) = png_chw(&dir.join(q["tile_png"].as_str().unwrap()));
        let polar = polar_building(&raster);
        let want = read_le(&dir.join(q["polar_building_bin"].as_str().unwrap()), f32::from_le_bytes);
        let same = polar.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits());
        assert!(same, "{}: polar building image differs", q["name"]);
        let m = mask(&first_invisible_ring(&raster));
        assert_eq!(m, gray_png(&dir.join(q["vis_mask_png"].as_str().unwrap())), "{}", q["name"]);
        assert_eq!(m.iter().filter(|&&v| v > 0).count() as u64, q["vis_visible_cells"].as_u64().unwrap());
    }
}

#[test]
fn golden_crops_masks_are_bit_exact() {
    let mut n = 0;
    for name in ["kotka", "liechtenstein_vaduz"] {
        let dir = shared(&format!("golden-raster/{name}"));
        let g = json(&dir.join("golden.json"));
        for q in g["queries"].as_array().unwrap() {
            let (_, _, raster) = png_chw(&dir.join(q["tile_png"].as_str().unwrap()));
            let m = mask(&first_invisible_ring(&raster));
            assert_eq!(m, gray_png(&dir.join(q["vis_png"].as_str().unwrap())), "{name} {}", q["name"]);
            n += 1;
        }
    }
    assert_eq!(n, 48);
}
