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
    /// Map-world discrepancy, each default checked against real KITTI 07's per-bin agreement
    /// of building points with OSM footprints (`scripts/check-world.py`,
    /// `docs/results/world-vs-kitti07.md`; README, "A world that differs from its map").
    ///
    /// Mapped buildings the world lacks (demolished, or standing but not seen as buildings): 0.15,
    /// set with the footprint offset below so that both stand-ins of `scripts/check-world.py` come
    /// near real KITTI 07's 12 % of bins with a map building the scan does not show (Brovelli and
    /// Zamboni 2018 find OSM buildings absent from the reference, without a share for cities).
    /// Mapped trees the world lacks: 0.1 (a choice). The relative standard deviation of a
    /// building's height: 0 (off; a roof above the eye is never seen).
    pub drop_buildings: f64,
    pub drop_trees: f64,
    pub height_jitter: f64,
    /// A building's shift from its footprint, standard deviation per axis: 0.45 m. The studies'
    /// 3-4 m (Fan et al. 2014, Munich against ATKIS: about 4 m on average; Brovelli and Zamboni
    /// 2018, Lombardy: below the 3 m tolerance of the 1:5000 reference) are measured against
    /// references whose own error is as large, so they bound the offset from above; 0.45 m is
    /// where the simulated median difference meets real KITTI 07's 0.56 m within 0.2 m on both
    /// stand-ins (`scripts/check-world.py`: the Karlsruhe centre, and Triesen, as built-up as KITTI
    /// 07). Each corner's own move (shape error; Fan et al.: outlines similar, simplified): 0.1 m.
    pub footprint_offset_m: f64,
    pub footprint_shape_m: f64,
    /// Buildings in the world the map lacks, per 100 m of each side of an urban road, behind
    /// its sidewalk: 0.05, so that bins with a building in the scan only stay near real KITTI
    /// 07's 1 % (Karlsruhe is mapped nearly completely; completeness elsewhere is far lower:
    /// Hecht et al. 2013 for Germany, Brovelli and Zamboni 2018 for Lombardy).
    pub unmapped_buildings_per_100m: f64,
    /// Share of the road segments' sides of urban roads lined by a fence, wall or hedge the map
    /// lacks, along the back of the sidewalk: 0.3 (a choice; front-garden boundaries).
    pub unmapped_barriers: f64,
    /// The terrain the map has no heights for: the root mean square grade along the roads, 1.1
    /// % (the median over the ten KITTI odometry drives of their 20 m grades, 0.4-6.4 %:
    /// `scripts/kitti_grades.py`), in waves of about 400 m (a choice) ([`super::terrain`]).
    pub terrain_grade: f64,
    pub terrain_wavelength_m: f64,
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
            drop_buildings: 0.15,
            drop_trees: 0.1,
            height_jitter: 0.0,
            footprint_offset_m: 0.45,
            footprint_shape_m: 0.1,
            unmapped_buildings_per_100m: 0.05,
            unmapped_barriers: 0.3,
            terrain_grade: 0.011,
            terrain_wavelength_m: 400.0,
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
        WorldConfig { parked_cars_per_100m: 0.0, unmapped_trees_per_100m: 0.0, unmapped_poles_per_100m: 0.0, ..self }
            .without_discrepancy()
    }

    /// The configuration without map-world discrepancy: every mapped building and tree stands
    /// where and as the map has it, no building or barrier stands that the map lacks, and the
    /// ground is flat.
    /// Parked cars and unmapped trees and poles stay.
    pub fn without_discrepancy(self) -> WorldConfig {
        WorldConfig {
            drop_buildings: 0.0,
            drop_trees: 0.0,
            height_jitter: 0.0,
            footprint_offset_m: 0.0,
            footprint_shape_m: 0.0,
            unmapped_buildings_per_100m: 0.0,
            unmapped_barriers: 0.0,
            terrain_grade: 0.0,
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
