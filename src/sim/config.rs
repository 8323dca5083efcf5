//! The sizes and densities of the simulated world, each with its default and where that
//! default comes from. All are recorded in `simulation.json`.

use crate::map::osm::physical::{Physical, RoadKind};
use serde::Serialize;

/// How the world is built from the map.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WorldConfig {
    /// Height of a storey (`building:levels`, `building:min_level`), m: 3 m, the storey height
    /// of the OSM wiki's Simple 3D Buildings page.
    pub storey_m: f64,
    /// Height of a building with neither `height` nor `building:levels`, m: 10 m, about three
    /// storeys, the usual size of the blocks around the KITTI drives (a choice, not a survey).
    pub building_m: f64,
    /// Width of a lane (`lanes`), m: 3.0 m, the common urban lane of German cross-sections
    /// (RASt 06 uses 2.75-3.5 m).
    pub lane_m: f64,
    /// Width of a sidewalk strip beside an urban road, m: 2.0 m (RASt 06's usual minimum 2.5 m
    /// less a kerb; a choice).
    pub sidewalk_m: f64,
    /// Width of a footway or cycleway without a `width` tag, m.
    pub path_m: f64,
    /// Height of fences, walls and hedges, m (typical garden barriers; a choice).
    pub fence_m: f64,
    pub wall_m: f64,
    pub hedge_m: f64,
    /// Bottom and top of a forest's canopy volume, m (a choice: trunks below, crowns above).
    pub canopy_m: [f64; 2],
    /// Height and crown radius of a tree without a `height` tag, m (a street tree; a choice).
    pub tree_m: f64,
    pub crown_radius_m: f64,
    /// Spacing of the trees of a tree row, m.
    pub tree_row_spacing_m: f64,
    /// Height of street lamps, traffic signals and poles without a `height` tag, m.
    pub pole_m: f64,
    /// Height of the top of a traffic sign's plate, m.
    pub sign_m: f64,
    /// Parked cars per 100 m of each side of a residential, tertiary or secondary road, on a
    /// 2 m parking strip between carriageway and sidewalk (0: none, and no strip).
    pub parked_cars_per_100m: f64,
    /// Trees and poles that the map does not have, per 100 m of each side of an urban road.
    pub unmapped_trees_per_100m: f64,
    pub unmapped_poles_per_100m: f64,
    /// Map-world discrepancy: the shares of mapped buildings and trees left out of the world,
    /// and the relative standard deviation of a building's height.
    pub drop_buildings: f64,
    pub drop_trees: f64,
    pub height_jitter: f64,
    /// Cell of the ground-label raster, m.
    pub ground_cell_m: f64,
    /// Cell of the grid that indexes the objects, m.
    pub grid_cell_m: f64,
}

impl Default for WorldConfig {
    fn default() -> WorldConfig {
        WorldConfig {
            storey_m: 3.0,
            building_m: 10.0,
            lane_m: 3.0,
            sidewalk_m: 2.0,
            path_m: 2.0,
            fence_m: 1.5,
            wall_m: 2.0,
            hedge_m: 1.5,
            canopy_m: [3.0, 20.0],
            tree_m: 8.0,
            crown_radius_m: 2.5,
            tree_row_spacing_m: 8.0,
            pole_m: 6.0,
            sign_m: 2.5,
            parked_cars_per_100m: 4.0,
            unmapped_trees_per_100m: 1.0,
            unmapped_poles_per_100m: 2.0,
            drop_buildings: 0.0,
            drop_trees: 0.0,
            height_jitter: 0.0,
            ground_cell_m: 0.25,
            grid_cell_m: 8.0,
        }
    }
}

/// Length, width and height of a parked car, m: the car anchor of the common KITTI 3-D
/// detection set-ups (3.9 x 1.6 x 1.56 m, about the mean KITTI car).
pub const CAR_SIZE_M: [f64; 3] = [3.9, 1.6, 1.56];

/// Width of the parking strip beside a road with parked cars, m.
pub const PARKING_STRIP_M: f64 = 2.0;

impl WorldConfig {
    /// The configuration with every distractor off: no parked cars, no unmapped objects, no
    /// discrepancy (the world is the map).
    pub fn without_distractors(self) -> WorldConfig {
        WorldConfig {
            parked_cars_per_100m: 0.0,
            unmapped_trees_per_100m: 0.0,
            unmapped_poles_per_100m: 0.0,
            drop_buildings: 0.0,
            drop_trees: 0.0,
            height_jitter: 0.0,
            ..self
        }
    }

    /// The carriageway width of a road: its `width` tag, else `lanes` x the lane width, else
    /// the default of its kind (two lanes of the kind's usual width; one for service roads and
    /// tracks; a choice after RASt 06).
    pub fn road_width(&self, p: &Physical) -> f64 {
        if let Some(w) = p.width.filter(|w| *w > 0.0) {
            return w as f64;
        }
        if let Some(l) = p.lanes.filter(|l| *l >= 1.0) {
            return l as f64 * self.lane_m;
        }
        match p.road {
            RoadKind::Motorway | RoadKind::Trunk => 7.5,
            RoadKind::Primary => 7.0,
            RoadKind::Secondary => 6.5,
            RoadKind::Tertiary => 6.0,
            RoadKind::Residential | RoadKind::Other => 5.5,
            RoadKind::Service => 3.5,
            RoadKind::Track => 3.0,
        }
    }

    /// The height and the base of a building: `height`, else `building:levels` x a storey,
    /// else the default; `min_height`, else `building:min_level` x a storey, else 0.
    pub fn building_span(&self, p: &Physical) -> (f64, f64) {
        let top = p
            .height
            .map(f64::from)
            .or(p.levels.map(|l| l as f64 * self.storey_m))
            .filter(|h| *h > 0.0)
            .unwrap_or(self.building_m);
        let base = p.min_height.map(f64::from).or(p.min_level.map(|l| l as f64 * self.storey_m)).unwrap_or(0.0);
        (base, top)
    }
}

/// Whether a road of this kind is urban: it has sidewalks and unmapped street furniture.
pub fn urban(kind: RoadKind) -> bool {
    matches!(
        kind,
        RoadKind::Primary | RoadKind::Secondary | RoadKind::Tertiary | RoadKind::Residential | RoadKind::Other
    )
}

/// Whether cars park beside a road of this kind.
pub fn parking(kind: RoadKind) -> bool {
    matches!(kind, RoadKind::Secondary | RoadKind::Tertiary | RoadKind::Residential)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::osm::physical::Physical;

    #[test]
    fn widths_and_heights_follow_the_tags_first() {
        let c = WorldConfig::default();
        let tags = |t: &[(&str, &str)]| Physical::of(t);
        assert_eq!(c.road_width(&tags(&[("highway", "residential"), ("width", "9")])), 9.0);
        assert_eq!(c.road_width(&tags(&[("highway", "residential"), ("lanes", "3")])), 9.0);
        assert_eq!(c.road_width(&tags(&[("highway", "service")])), 3.5);
        assert_eq!(c.building_span(&tags(&[("height", "21"), ("building:levels", "2")])), (0.0, 21.0));
        assert_eq!(c.building_span(&tags(&[("building:levels", "4"), ("building:min_level", "1")])), (3.0, 12.0));
        assert_eq!(c.building_span(&tags(&[("building", "yes")])), (0.0, 10.0));
    }
}
