//! Pixel parity with the reference rasteriser (OpenCV 4.10 family) on real OSM data:
//! `../shared/data/golden-raster/{kotka,liechtenstein_vaduz}`.

use crate::util::{diff_per_channel, json, png_chw, shared};
use opal::geo::projection::Projection;
use opal::map::mosaic::{Mosaic, Region};
use opal::map::render::render_file;
use opal::util::progress::Progress;

/// Render a golden's input with its origin and bbox.
fn render_golden(name: &str) -> (serde_json::Value, Mosaic) {
    let dir = shared(&format!("golden-raster/{name}"));
    let g = json(&dir.join("golden.json"));
    let src = g["source_file"].as_str().unwrap().trim_start_matches("shared/data/");
    let o = &g["projection_ref_latlonalt"];
    let b: Vec<f64> = g["bbox_enu"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let proj = Projection::new(o[0].as_f64().unwrap(), o[1].as_f64().unwrap());
    let region = Region::new(b[0], b[1], b[2], b[3]).unwrap();
    let (mosaic, _) = render_file(&shared(src), &proj, &region, Default::default(), &Progress::hidden()).unwrap();
    (g, mosaic)
}

fn check_golden(name: &str) {
    let (g, mosaic) = render_golden(name);
    check_variants(name, &g, &mosaic);
    let dir = shared(&format!("golden-raster/{name}"));
    let (w, h, want) = png_chw(&dir.join("mosaic.png"));
    assert_eq!((mosaic.width, mosaic.height), (w, h), "{name}: mosaic size");
    let d = diff_per_channel(&mosaic.data, &want);
    let plane = (w * h) as f64;
    eprintln!("{name}: differing pixels per channel (areas, ways, nodes): {d:?} of {}", w * h);
    for (c, &n) in d.iter().enumerate() {
        assert!(n as f64 / plane <= 1e-4, "{name}: channel {c} differs in {n} pixels (more than 0.01 %)");
    }
    // every crop of queries/ equals its PNG
    for q in g["queries"].as_array().unwrap() {
        let xy = &q["enu_xy"];
        let crop = mosaic.crop([xy[0].as_f64().unwrap(), xy[1].as_f64().unwrap()]);
        let rc = &q["mosaic_row0_col0"];
        assert_eq!((crop.row0, crop.col0), (rc[0].as_i64().unwrap(), rc[1].as_i64().unwrap()), "{name} {}", q["name"]);
        let (_, _, tile) = png_chw(&dir.join(q["tile_png"].as_str().unwrap()));
        let dq = diff_per_channel(&crop.raster, &tile);
        assert_eq!(dq, [0, 0, 0], "{name} {}: crop differs (areas, ways, nodes)", q["name"]);
    }
}

/// The other OpenCV families (and Kotka's drop-whole-ways input fix) differ from our mosaic by
/// exactly as many pixels as they differ from the primary golden: the comparison can tell the
/// families apart, and we are the 4.8-4.10 one.
fn check_variants(name: &str, g: &serde_json::Value, mosaic: &Mosaic) {
    let dir = shared(&format!("golden-raster/{name}/variants"));
    for (file, v) in g["variants"].as_object().unwrap() {
        let (_, _, other) = png_chw(&dir.join(file));
        let want = &v["pixels_differing_from_primary_per_channel"];
        let want = ["areas", "ways", "nodes"].map(|c| want[c].as_u64().unwrap() as usize);
        assert_eq!(diff_per_channel(&mosaic.data, &other), want, "{name}: {file}");
    }
}

#[test]
fn kotka_matches_reference_mosaic_and_crops() {
    check_golden("kotka");
}

#[test]
fn vaduz_matches_reference_mosaic_and_crops() {
    check_golden("liechtenstein_vaduz");
}
