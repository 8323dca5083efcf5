//! Render a region of an OSM file: read, check the region against the data, place the
//! drawable elements in the region's frame, and rasterise every tile.

use crate::error::{Error, Result};
use crate::geo::projection::Projection;
use crate::map::mapdata::{MapData, MapStats};
use crate::map::mosaic::{Mosaic, Region};
use crate::map::multipolygon::Areas;
use crate::map::osm::{self, Counts, GeoBox, OsmData};
use crate::util::progress::Progress;
use std::path::Path;
use std::time::{Duration, Instant};

/// What rendering a region did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderStats {
    /// Elements in the file.
    pub read: Counts,
    pub map: MapStats,
    /// Elements drawn: areas, lines, nodes.
    pub areas: usize,
    pub lines: usize,
    pub nodes: usize,
    pub tiles: usize,
    pub read_time: Duration,
    pub render_time: Duration,
}

/// The lat/lon box of a region.
pub fn region_geobox(proj: &Projection, region: &Region) -> GeoBox {
    osm::region::geo_box(proj, region.rect(), 0.0)
}

/// What reading must keep of a file to draw `region`: [`osm::region::READ_MARGIN_M`] around it.
pub fn read_box(proj: &Projection, region: &Region) -> GeoBox {
    osm::region::geo_box(proj, region.rect(), osm::region::READ_MARGIN_M)
}

/// [`read_box`] as the one region of a read.
pub fn read_regions_of(proj: &Projection, region: &Region) -> osm::region::Regions {
    osm::region::Regions::new(vec![read_box(proj, region)]).expect("one region")
}

/// Fail unless the region overlaps the file's data (its declared bounds, or its coordinates).
pub fn check_coverage(osm: &OsmData, proj: &Projection, region: &Region) -> Result<()> {
    let wanted = region_geobox(proj, region);
    match osm.extent() {
        Some(extent) if extent.intersects(&wanted) => Ok(()),
        Some(extent) => Err(Error::RegionOutsideData {
            path: osm.path.clone(),
            msg: format!("the region {region} ({wanted}) lies outside the data ({extent})"),
        }),
        None => Err(Error::RegionOutsideData { path: osm.path.clone(), msg: "the file has no drawable data".into() }),
    }
}

/// Render `region` (metres in `proj`'s frame) of already-read OSM data.
pub fn render_data(
    osm: &OsmData,
    proj: &Projection,
    region: &Region,
    areas: Areas,
    progress: &Progress,
) -> Result<(Mosaic, MapData)> {
    check_coverage(osm, proj, region)?;
    let map = MapData::build(osm, proj, region.rect(), areas)?;
    let mosaic = Mosaic::render(&map, region, progress);
    Ok((mosaic, map))
}

/// Read `path` and render `region` of it.
pub fn render_file(
    path: &Path,
    proj: &Projection,
    region: &Region,
    areas: Areas,
    progress: &Progress,
) -> Result<(Mosaic, RenderStats)> {
    region.check_memory()?;
    let t0 = Instant::now();
    let osm = osm::read_regions(path, &read_regions_of(proj, region))?;
    let read_time = t0.elapsed();
    let t1 = Instant::now();
    let (mosaic, map) = render_data(&osm, proj, region, areas, progress)?;
    let stats = RenderStats {
        read: osm.counts,
        map: map.stats,
        areas: map.areas.len(),
        lines: map.lines.len(),
        nodes: map.nodes.len(),
        tiles: region.tiles_x() * region.tiles_y(),
        read_time,
        render_time: t1.elapsed(),
    };
    Ok((mosaic, stats))
}
