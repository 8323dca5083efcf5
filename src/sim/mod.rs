//! Simulated LiDAR drives (`opal-build simulate`, issue 12, in progress): KITTI-like scans
//! ray-cast from a 3-D world built from an OSM extract. So far: the HDL-64E sensor model from
//! its factory calibration ([`sensor`]) and exact ray-primitive intersections ([`shapes`]).

pub mod scan;
pub mod sensor;
pub mod shapes;
pub mod world;
