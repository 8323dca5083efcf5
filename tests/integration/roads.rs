//! The 1 m road sampler against the reference sampler's output for Vaduz.

use crate::util::shared;
use opal::geo::projection::Projection;
use opal::geo::utm::Zone;
use opal::map::mapdata::MapData;
use opal::map::mosaic::Region;
use opal::map::roads::sample_roads;

#[test]
fn road_samples_inside_the_region_match_the_golden_sampler() {
    let osm = opal::map::osm::read(&shared("real/osm/other/liechtenstein-2013-08-03.osm.pbf")).unwrap();
    let proj = Projection::new(47.1365, 9.5215);
    let region = Region::new(-500.0, -500.0, 500.0, 500.0).unwrap();
    let map = MapData::build(&osm, &proj, region.rect(), Default::default()).unwrap();
    let (lat0, lon0) = proj.unproject(0.0, 0.0);
    let samples = sample_roads(&osm, &map, Zone::of(lat0, lon0), 1.0);
    let inside = |lat: f64, lon: f64| {
        let [x, y] = proj.project(lat, lon).unwrap();
        x >= region.xmin && x <= region.xmax && y >= region.ymin && y <= region.ymax
    };
    let got: Vec<(f64, f64)> = samples.iter().filter(|s| inside(s.lat, s.lon)).map(|s| (s.lat, s.lon)).collect();
    let text = std::fs::read_to_string(shared("golden-raster/liechtenstein_vaduz/db_road_1m.csv")).unwrap();
    let want: Vec<(f64, f64)> = text
        .lines()
        .skip(1)
        .map(|l| {
            let (a, b) = l.split_once(',').unwrap();
            (a.parse().unwrap(), b.parse().unwrap())
        })
        .filter(|&(a, b)| inside(a, b))
        .collect();
    eprintln!("road samples inside the region: {} ours, {} golden", got.len(), want.len());
    assert!(want.len() > 1000);
    assert_eq!(got.len(), want.len());
    let worst = got.iter().zip(&want).map(|(g, w)| (g.0 - w.0).abs().max((g.1 - w.1).abs())).fold(0.0, f64::max);
    eprintln!("max deviation {worst:.2e} deg");
    assert!(worst <= 1e-9, "{worst}");
}
