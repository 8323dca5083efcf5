//! Simulated LiDAR drives (`opal-build simulate`): KITTI-like labelled scans ray-cast from a
//! 3-D world built from an OSM extract. The HDL-64E sensor from its factory calibration
//! ([`sensor`]) and what surfaces are made of ([`material`]); exact ray-primitive intersections
//! ([`shapes`], with [`polygon`] for large caps) over a ground whose labels come from the map
//! ([`ground`]) and whose heights the map lacks ([`terrain`]), indexed by a grid ([`world`]); the world built from the map ([`build`], sized
//! by [`config`]), with what streets hold and maps lack ([`street`]) and the footprints' errors
//! ([`discrepancy`]); where the car drives ([`drive`]); one scan ([`scan`]); where its files go
//! ([`layout`]: KITTI's or KITTI-360's) and what they hold ([`output`]); the whole run with its record and resumption ([`job`]); pictures
//! ([`preview`]) and the measures that compare scans with real ones and with the map ([`checks`]).

pub mod build;
mod builder;
pub mod checks;
pub mod config;
pub mod discrepancy;
#[cfg(test)]
mod discrepancy_tests;
pub mod drive;
pub mod ground;
pub mod job;
pub mod layout;
pub mod material;
pub mod output;
pub mod polygon;
pub mod preview;
pub mod scan;
pub mod sensor;
pub mod shapes;
pub mod street;
pub mod terrain;
pub mod world;
