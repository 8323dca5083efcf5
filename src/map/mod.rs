//! OpenStreetMap to class rasters: reading extracts ([`osm`]), the reference's class tables
//! ([`classes`]), areas, lines and nodes in metres ([`mapdata`]), the building footprints as vectors for exact ray casts ([`footprints`]), the rasteriser ([`raster`]),
//! tiles and mosaics of a region ([`mosaic`], drawn by [`render`]), the road samples of the test
//! database ([`roads`]), the polar resampling and building visibility of a tile ([`polar`]) and
//! the colour picture of a mosaic ([`preview`]).

pub mod classes;
pub mod footprints;
pub mod mapdata;
pub mod mosaic;
pub mod multipolygon;
pub mod osm;
pub mod polar;
pub mod preview;
pub mod raster;
pub mod render;
pub mod roads;
