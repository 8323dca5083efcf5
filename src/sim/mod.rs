//! Simulated LiDAR drives (`opal-build simulate`, issue 12, in progress): KITTI-like scans
//! ray-cast from a 3-D world built from an OSM extract. So far: the HDL-64E sensor model from
//! its factory calibration ([`sensor`]), exact ray-primitive intersections ([`shapes`]), a
//! labelled world walked by a grid ([`world`]), one simulated scan ([`scan`]) and the KITTI
//! layout it is written in ([`output`]).

pub mod build;
pub mod checks;
pub mod config;
pub mod drive;
pub mod ground;
pub mod job;
pub mod material;
pub mod output;
pub mod polygon;
pub mod preview;
pub mod scan;
pub mod sensor;
pub mod shapes;
pub mod world;
