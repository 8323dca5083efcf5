//! The 3-D world of a region, built from its map: buildings extruded from their polygons,
//! barriers, canopies, trees, poles and signs standing on a ground whose labels come from the
//! roads, paths and areas; then what real drives see and maps lack (parked cars, unmapped trees
//! and poles) and the chosen map-world discrepancy. Every random choice derives from the seed
//! and the element's id, so the world does not depend on the order of the map.

use super::builder::{barrier_style, rng, Builder, Stream};
use super::config::{parking, urban, WorldConfig, PARKING_STRIP_M};
use super::ground::{band, disc, Ground, GroundKind};
use super::material::label;

use super::terrain::Terrain;
use super::world::World;
use crate::geo::projection::Projection;
use crate::map::classes::Class;
use crate::map::mapdata::MapData;
use crate::map::osm::physical::{Physical, PropKind, Sidewalk};
use crate::map::osm::OsmData;

use rustc_hash::FxHashMap as HashMap;

pub use super::builder::WorldStats;

fn ring(r: &[geo::Coord]) -> Vec<[f64; 2]> {
    let mut v: Vec<[f64; 2]> = r.iter().map(|c| [c.x, c.y]).collect();
    if v.len() > 1 && v.first() == v.last() {
        v.pop();
    }
    v
}

/// Build the world of the map data `map` (read from `osm`, in the frame of `proj`) over
/// `extent` (`[xmin, ymin, xmax, ymax]`, metres).
pub fn build_world(
    osm: &OsmData,
    map: &MapData,
    proj: &Projection,
    extent: [f64; 4],
    cfg: &WorldConfig,
    seed: u64,
) -> (World, WorldStats) {
    let way_phys: HashMap<i64, Physical> = osm.ways.iter().map(|w| (w.id, w.physical)).collect();
    let rel_phys: HashMap<i64, Physical> = osm.relations.iter().map(|r| (r.id, r.physical)).collect();
    let mut b = Builder {
        cfg,
        seed,
        objects: Vec::new(),
        ground: Ground::new(extent, cfg.ground_cell_m, GroundKind::Terrain),
        occupied: Ground::new(extent, cfg.ground_cell_m, GroundKind::Terrain),
        terrain: Terrain::new(cfg.terrain_grade, cfg.terrain_wavelength_m, seed),
        stats: WorldStats::default(),
    };
    add_areas(&mut b, map, &way_phys, &rel_phys);
    // roads: carriageway, parking strip and sidewalks on the ground, first, so that the
    // placement of cars and street furniture below can see them
    let roads = add_lines(&mut b, map, &way_phys);
    add_props(&mut b, osm, proj, extent);
    for r in &roads {
        super::street::street_side(&mut b, r.id, &r.xy, &r.phys, r.width, r.strip, r.walk);
    }
    b.stats.objects = b.objects.len();
    let world = World::new(b.objects, b.ground, extent, cfg.grid_cell_m).with_terrain(b.terrain);
    (world, b.stats)
}

/// A road of the map as its ground was laid: what its street side is placed along.
struct Road {
    id: i64,
    xy: Vec<[f64; 2]>,
    phys: Physical,
    /// The carriageway's width, the parking strip's and the sidewalks', m.
    width: f64,
    strip: f64,
    walk: f64,
}

/// The map's areas: buildings (some left out, their heights jittered and footprints displaced
/// as the configuration says), canopies of forests, and the ground kind of the rest.
fn add_areas(b: &mut Builder, map: &MapData, way_phys: &HashMap<i64, Physical>, rel_phys: &HashMap<i64, Physical>) {
    let (cfg, seed) = (b.cfg, b.seed);
    for area in &map.areas {
        let phys = if area.relation { rel_phys.get(&area.id) } else { way_phys.get(&area.id) };
        let phys = phys.copied().unwrap_or_default();
        let rings: Vec<Vec<[f64; 2]>> = area.rings.iter().map(|r| ring(r)).filter(|r| r.len() >= 3).collect();
        if rings.is_empty() {
            continue;
        }
        if area.class == Class::BUILDING {
            let mut r = rng(seed, Stream::Building, area.id * 2 + area.relation as i64);
            if r.unit() < cfg.drop_buildings {
                b.stats.buildings_left_out += 1;
                continue;
            }
            let (z0, mut z1) = cfg.building_span(&phys);
            if cfg.height_jitter > 0.0 {
                z1 = (z1 * (1.0 + cfg.height_jitter * r.normal())).max(z0 + 2.0);
            }
            if z1 <= z0 {
                continue;
            }
            let mut rings = rings;
            super::discrepancy::displace(&mut rings, cfg.footprint_offset_m, cfg.footprint_shape_m, &mut r);
            b.occupied.fill(&rings, GroundKind::OtherGround);
            b.solid(rings, z0, z1, label::BUILDING);
            b.stats.buildings += 1;
            continue;
        }
        let kind = match area.class.name() {
            "road" | "busway" => GroundKind::Road,
            "parking" => GroundKind::Parking,
            "path" | "cycleway" => GroundKind::Sidewalk,
            "playground" | "water" => GroundKind::OtherGround,
            "grass" | "park" | "forest" => GroundKind::Terrain,
            _ => continue,
        };
        b.ground.fill(&rings, kind);
        if area.class.name() == "forest" {
            let [z0, z1] = cfg.canopy_m;
            b.solid(rings, z0, z1, label::VEGETATION);
            b.stats.canopies += 1;
        }
    }
}

/// The map's lines: roads (carriageway, parking strips and sidewalks on the ground), paths,
/// barriers and tree rows. Returns the roads.
fn add_lines(b: &mut Builder, map: &MapData, way_phys: &HashMap<i64, Physical>) -> Vec<Road> {
    let cfg = b.cfg;
    let mut roads = Vec::new();
    for line in &map.lines {
        let xy: Vec<[f64; 2]> = line.xy.iter().map(|c| [c.x, c.y]).collect();
        let phys = way_phys.get(&line.id).copied().unwrap_or_default();
        match line.class.name() {
            "road" | "busway" => {
                let w = cfg.road_width(&phys);
                let strip = if parking(phys.road) && cfg.parked_cars_per_100m > 0.0 { PARKING_STRIP_M } else { 0.0 };
                let walk = if urban(phys.road) { cfg.sidewalk_m } else { 0.0 };
                let sides: &[f64] = match phys.sidewalk {
                    Sidewalk::No => &[],
                    Sidewalk::Left => &[1.0],
                    Sidewalk::Right => &[-1.0],
                    Sidewalk::Untagged | Sidewalk::Both => &[1.0, -1.0],
                };
                for s in xy.windows(2) {
                    if let Some(r) = band(s[0], s[1], -w / 2.0, w / 2.0) {
                        b.ground.fill(&[r], GroundKind::Road);
                    }
                    for side in [1.0, -1.0] {
                        if let Some(r) = band(s[0], s[1], side * w / 2.0, side * (w / 2.0 + strip)) {
                            b.ground.fill(&[r], GroundKind::Parking);
                        }
                    }
                    for &side in sides {
                        let (from, to) = (w / 2.0 + strip, w / 2.0 + strip + walk);
                        if let Some(r) = band(s[0], s[1], side * from, side * to) {
                            b.ground.fill(&[r], GroundKind::Sidewalk);
                        }
                    }
                }
                for p in &xy {
                    b.ground.fill(&[disc(*p, w / 2.0)], GroundKind::Road);
                }
                roads.push(Road { id: line.id, xy, phys, width: w, strip, walk });
            }
            "path" | "cycleway" => {
                let w = phys.width.map(f64::from).unwrap_or(cfg.path_m);
                for s in xy.windows(2) {
                    if let Some(r) = band(s[0], s[1], -w / 2.0, w / 2.0) {
                        b.ground.fill(&[r], GroundKind::Sidewalk);
                    }
                }
            }
            name @ ("fence" | "wall" | "hedge") => {
                let (height, thickness, label) = barrier_style(cfg, name);
                b.stats.barrier_segments += b.barrier(&xy, phys.height.map_or(height, f64::from), thickness, label);
            }
            "tree_row" => {
                for s in xy.windows(2) {
                    let len = (s[1][0] - s[0][0]).hypot(s[1][1] - s[0][1]);
                    let n = (len / cfg.tree_row_spacing_m).floor() as usize;
                    for k in 0..=n {
                        let f = if n == 0 { 0.5 } else { k as f64 / n as f64 };
                        let at = [s[0][0] + f * (s[1][0] - s[0][0]), s[0][1] + f * (s[1][1] - s[0][1])];
                        mapped_tree(b, line.id * 4096 + k as i64, at, None);
                    }
                }
            }
            _ => {}
        }
    }
    roads
}

/// The map's point features inside `extent`: trees, poles and signs.
fn add_props(b: &mut Builder, osm: &OsmData, proj: &Projection, extent: [f64; 4]) {
    for p in &osm.props {
        let [x, y] = proj.project_unchecked(p.lat, p.lon);
        if x < extent[0] || y < extent[1] || x > extent[2] || y > extent[3] {
            continue;
        }
        match p.kind {
            PropKind::Tree => mapped_tree(b, p.id, [x, y], p.height),
            PropKind::Pole => {
                b.pole([x, y], p.height);
                b.stats.poles += 1;
            }
            PropKind::Sign => {
                b.sign([x, y]);
                b.stats.signs += 1;
            }
        }
    }
}

fn mapped_tree(b: &mut Builder, id: i64, at: [f64; 2], height: Option<f32>) {
    if rng(b.seed, Stream::Tree, id).unit() < b.cfg.drop_trees {
        b.stats.trees_left_out += 1;
    } else {
        b.tree(at, height);
        b.stats.trees += 1;
    }
}

/// The Karlsruhe sample's map and its world, for the tests of the world's parts.
#[cfg(test)]
pub(super) mod testing {
    use super::*;
    use crate::map::mosaic::Region;
    use std::path::Path;

    pub fn karlsruhe_map() -> (OsmData, MapData, Projection) {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/osm/ira_2011_09_26_drive_0005_sync.osm.pbf");
        let osm = crate::map::osm::read(&path).unwrap();
        let proj = Projection::new(49.0113, 8.4231);
        let region = Region::new(-400.0, -400.0, 400.0, 400.0).unwrap();
        let map = MapData::build(&osm, &proj, region.rect(), Default::default()).unwrap();
        (osm, map, proj)
    }

    pub fn karlsruhe(cfg: &WorldConfig, seed: u64) -> (World, WorldStats) {
        let (osm, map, proj) = karlsruhe_map();
        build_world(&osm, &map, &proj, [-400.0, -400.0, 400.0, 400.0], cfg, seed)
    }
}

#[cfg(test)]
mod tests {
    use super::testing::karlsruhe;
    use super::*;
    use crate::sim::shapes::Shape;
    use crate::sim::world::Object;

    #[test]
    fn the_karlsruhe_world_has_its_buildings_and_cars_off_the_carriageways() {
        // without discrepancy: every mapped building stands, as mapped, on flat ground
        let cfg = WorldConfig::default().without_discrepancy();
        let (world, stats) = karlsruhe(&cfg, 1);
        // the sample's 170 buildings, every one standing
        assert_eq!((stats.buildings, stats.buildings_left_out), (170, 0));
        assert!(stats.parked_cars > 50 && stats.unmapped_poles > 50 && stats.unmapped_trees > 20, "{stats:?}");
        let cars: Vec<&Object> = world.objects().iter().filter(|o| o.label == label::CAR).collect();
        assert_eq!(cars.len(), stats.parked_cars);
        // one instance id per car, and no car on a carriageway (its centre is on the strip)
        let mut ids: Vec<u16> = cars.iter().map(|o| o.instance).collect();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), cars.len());
        for car in &cars {
            let Shape::Box { centre, .. } = car.shape else { panic!("a car is a box") };
            assert_ne!(world.ground_label(centre[0], centre[1]), label::ROAD, "{car:?}");
        }
        // walls reach the tagged or default height: none is lower than a storey
        assert!(world.objects().iter().all(|o| match o.shape {
            Shape::Wall { z1, .. } if o.label == label::BUILDING => z1 >= cfg.storey_m,
            _ => true,
        }));
        // the same seed, the same world; another seed moves the cars
        let (again, s2) = karlsruhe(&cfg, 1);
        assert_eq!((again.objects(), s2), (world.objects(), stats));
        assert_ne!(karlsruhe(&cfg, 2).0.objects(), world.objects());
    }

    #[test]
    fn distractors_and_discrepancy_switch_off_and_on() {
        let (world, stats) = karlsruhe(&WorldConfig::default().without_distractors(), 1);
        assert_eq!((stats.parked_cars, stats.unmapped_trees, stats.unmapped_poles), (0, 0, 0));
        assert!(world.objects().iter().all(|o| o.label != label::CAR));
        assert_eq!((stats.unmapped_buildings, stats.unmapped_barrier_segments, stats.buildings_left_out), (0, 0, 0));
        assert!(world.terrain().is_flat());
        let cfg = WorldConfig { drop_buildings: 1.0, drop_trees: 1.0, ..WorldConfig::default() };
        let (_, stats) = karlsruhe(&cfg, 1);
        assert_eq!((stats.buildings, stats.buildings_left_out, stats.trees), (0, 170, 0));
        assert!(stats.trees_left_out > 0);
        // the defaults leave out about their share of the mapped buildings
        let (_, stats) = karlsruhe(&WorldConfig::default(), 1);
        assert_eq!(stats.buildings + stats.buildings_left_out, 170);
        let share = stats.buildings_left_out as f64 / 170.0;
        assert!((share - WorldConfig::default().drop_buildings).abs() < 0.06, "{share}");
    }
}
