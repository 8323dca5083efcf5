//! The tiled region and its rasters (`maploc/osm/tiling.py`, spec §4): 100 m tiles rendered
//! independently into 200 x 200 x 3 class rasters, the north-up mosaic they form, and crops
//! (`TileManager.query`) centred anywhere in it.

use crate::consts::{CHANNELS, MAX_EXTENT_M, PPM, REGION_MARGIN_M, TILE_BYTES, TILE_PX, TILE_SIZE_M};
use crate::error::{Error, Result};
use crate::map::classes::{Channel, Class};
use crate::map::mapdata::{bounding, MapData};
use crate::map::raster::{fill_nested, fill_poly, polyline, Plane};
use crate::util::progress::Progress;
use geo::{coord, Coord, Intersects, Rect};
use rayon::prelude::*;

/// A rectangular region in metres East/North of the projection origin, whose sides are whole
/// multiples of the tile size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    pub xmin: f64,
    pub ymin: f64,
    pub xmax: f64,
    pub ymax: f64,
}

impl Region {
    /// Validate a region: finite, non-empty, sides multiples of 100 m, inside the ±25 km domain.
    pub fn new(xmin: f64, ymin: f64, xmax: f64, ymax: f64) -> Result<Region> {
        let r = Region { xmin, ymin, xmax, ymax };
        if ![xmin, ymin, xmax, ymax].iter().all(|v| v.is_finite()) || xmin >= xmax || ymin >= ymax {
            return Err(Error::Region(format!("{r}: need XMIN < XMAX and YMIN < YMAX")));
        }
        for size in [xmax - xmin, ymax - ymin] {
            if (size / TILE_SIZE_M).fract() != 0.0 {
                return Err(Error::Region(format!("{r}: its size {size} m is not a multiple of {TILE_SIZE_M} m")));
            }
        }
        if [xmin, ymin, xmax, ymax].iter().any(|v| v.abs() > MAX_EXTENT_M) {
            return Err(Error::Region(format!(
                "{r}: it reaches more than {} km from the origin; choose an origin inside the region",
                MAX_EXTENT_M / 1000.0
            )));
        }
        Ok(r)
    }

    /// The reference's region of a set of positions (spec §4.3): floor/ceil the extent to
    /// 100 m, then grow every side by 100 m. `None` for no points.
    pub fn around(points: &[[f64; 2]]) -> Option<Result<Region>> {
        let b = crate::geo::bbox::bounds_xy(points.iter().copied())?;
        let down = |v: f64| (v / TILE_SIZE_M).floor() * TILE_SIZE_M - REGION_MARGIN_M;
        let up = |v: f64| (v / TILE_SIZE_M).ceil() * TILE_SIZE_M + REGION_MARGIN_M;
        Some(Region::new(down(b.min().x), down(b.min().y), up(b.max().x), up(b.max().y)))
    }

    /// Refuse a region whose mosaic would not fit in memory ([`crate::util::memory`]): the
    /// 3-channel mosaic and, at its peak, two pictures of its size (the PNG's pixel order, the
    /// preview), before anything is read or allocated.
    pub fn check_memory(&self) -> Result<()> {
        let bytes = 3 * (CHANNELS * self.width_px() * self.height_px()) as u64;
        crate::util::memory::check(
            &format!("the region {self} ({} x {} px)", self.width_px(), self.height_px()),
            bytes,
            "render it in pieces: several smaller regions (each a multiple of 100 m), one database each",
        )
    }

    /// Tiles along East (`i`).
    pub fn tiles_x(&self) -> usize {
        ((self.xmax - self.xmin) / TILE_SIZE_M) as usize
    }

    /// Tiles along North (`j`).
    pub fn tiles_y(&self) -> usize {
        ((self.ymax - self.ymin) / TILE_SIZE_M) as usize
    }

    pub fn width_px(&self) -> usize {
        self.tiles_x() * TILE_PX
    }

    pub fn height_px(&self) -> usize {
        self.tiles_y() * TILE_PX
    }

    pub fn rect(&self) -> Rect {
        Rect::new(coord! { x: self.xmin, y: self.ymin }, coord! { x: self.xmax, y: self.ymax })
    }

    /// Tile `(i, j)` (i along East, j along North) covers
    /// `[xmin + 100 i, xmin + 100 (i+1)] x [ymin + 100 j, ymin + 100 (j+1)]`.
    pub fn tile(&self, i: usize, j: usize) -> Region {
        let x0 = self.xmin + TILE_SIZE_M * i as f64;
        let y0 = self.ymin + TILE_SIZE_M * j as f64;
        Region { xmin: x0, ymin: y0, xmax: x0 + TILE_SIZE_M, ymax: y0 + TILE_SIZE_M }
    }
}

impl std::fmt::Display for Region {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{},{},{},{}", self.xmin, self.ymin, self.xmax, self.ymax)
    }
}

/// `Canvas.to_uv`: continuous pixel coordinates (pixel centres are integers) of a point in a
/// tile, with the reference's floating-point operation order.
fn to_uv(tile: &Region, p: Coord) -> [f64; 2] {
    let s = TILE_SIZE_M * PPM;
    let nx = (p.x - tile.xmin) / (tile.xmax - tile.xmin);
    let ny = 1.0 - (p.y - tile.ymin) / (tile.ymax - tile.ymin);
    [nx * s - 0.5, ny * s - 0.5]
}

/// Vertices rounded as `uv.round().astype(np.int32)` (round half to even).
fn to_px(tile: &Region, pts: &[Coord]) -> Vec<[i64; 2]> {
    pts.iter()
        .map(|&p| {
            let [u, v] = to_uv(tile, p);
            [u.round_ties_even() as i64, v.round_ties_even() as i64]
        })
        .collect()
}

/// One element to draw, by index into the map data.
#[derive(Clone, Copy)]
enum Item {
    Node(usize),
    Line(usize),
    Area(usize),
}

/// Render one tile (`[3, 200, 200]`, C order) from the elements that touch it.
fn render_tile(map: &MapData, tile: &Region, items: &[Item]) -> Vec<u8> {
    let mut raster = vec![0u8; TILE_BYTES];
    let (a, rest) = raster.split_at_mut(TILE_PX * TILE_PX);
    let (w, n) = rest.split_at_mut(TILE_PX * TILE_PX);
    let mut planes =
        [Plane::new(a, TILE_PX, TILE_PX), Plane::new(w, TILE_PX, TILE_PX), Plane::new(n, TILE_PX, TILE_PX)];
    let plane = |c: Class| c.channel as usize;
    let mut scratch = Vec::new();
    for item in items {
        match *item {
            Item::Area(k) => {
                let area = &map.areas[k];
                let rings: Vec<Vec<[i64; 2]>> = area.rings.iter().map(|r| to_px(tile, r)).collect();
                let target = &mut planes[plane(area.class)];
                match &area.nesting {
                    None => fill_poly(target, &rings, area.class.index),
                    Some(depth) => fill_nested(target, &rings, depth, area.class.index, &mut scratch),
                }
                if area.class == Class::BUILDING {
                    for r in &rings {
                        polyline(&mut planes[Channel::Ways as usize], r, Class::BUILDING_OUTLINE.index);
                    }
                }
            }
            Item::Line(k) => {
                let line = &map.lines[k];
                polyline(&mut planes[plane(line.class)], &to_px(tile, &line.xy), line.class.index);
            }
            Item::Node(k) => {
                let node = &map.nodes[k];
                let p = node.xy;
                // `bbox.contains` is inclusive; a node on the max edge rounds to pixel 200,
                // which the reference crashes on and we skip.
                if p.x >= tile.xmin && p.x <= tile.xmax && p.y >= tile.ymin && p.y <= tile.ymax {
                    let [u, v] = to_uv(tile, p);
                    planes[plane(node.class)].point(
                        u.round_ties_even() as i64,
                        v.round_ties_even() as i64,
                        node.class.index,
                    );
                }
            }
        }
    }
    raster
}

/// The class raster of a whole region, north-up: `[3, H, W]` C order, row 0 = north edge,
/// column 0 = west edge.
#[derive(Debug, Clone, PartialEq)]
pub struct Mosaic {
    pub region: Region,
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

/// A crop of the mosaic: a 200 x 200 x 3 tile raster.
#[derive(Debug, Clone, PartialEq)]
pub struct Crop {
    /// `[3, 200, 200]` C order, zeros outside the region.
    pub raster: Vec<u8>,
    /// Mosaic row and column of the crop's pixel (0, 0) (may be negative or beyond the mosaic).
    pub row0: i64,
    pub col0: i64,
}

impl Mosaic {
    /// Render every tile of the region (in parallel) and assemble them.
    pub fn render(map: &MapData, region: &Region, progress: &Progress) -> Mosaic {
        let (nx, ny) = (region.tiles_x(), region.tiles_y());
        // Bucket elements by the tiles their bounding boxes touch (the reference's rtree query).
        let mut buckets: Vec<Vec<Item>> = vec![Vec::new(); nx * ny];
        let mut bucket = |bbox: Option<Rect>, item: Item| {
            let Some(b) = bbox else { return };
            let (lo, hi) = (b.min(), b.max());
            let i0 = ((lo.x - region.xmin) / TILE_SIZE_M).floor().max(0.0) as usize;
            let j0 = ((lo.y - region.ymin) / TILE_SIZE_M).floor().max(0.0) as usize;
            let i1 = (((hi.x - region.xmin) / TILE_SIZE_M).floor().max(0.0) as usize).min(nx - 1);
            let j1 = (((hi.y - region.ymin) / TILE_SIZE_M).floor().max(0.0) as usize).min(ny - 1);
            // a box touching a tile border also belongs to the tile before it
            for j in j0.saturating_sub(1)..=j1 {
                for i in i0.saturating_sub(1)..=i1 {
                    if i < nx && j < ny && region.tile(i, j).rect().intersects(&b) {
                        buckets[j * nx + i].push(item);
                    }
                }
            }
        };
        for (k, a) in map.areas.iter().enumerate() {
            let pts: Vec<Coord> = a.rings.iter().flatten().copied().collect();
            bucket(bounding(&pts), Item::Area(k));
        }
        for (k, l) in map.lines.iter().enumerate() {
            bucket(bounding(&l.xy), Item::Line(k));
        }
        for (k, n) in map.nodes.iter().enumerate() {
            bucket(bounding(&[n.xy]), Item::Node(k));
        }
        let (width, height) = (region.width_px(), region.height_px());
        let mut data = vec![0u8; CHANNELS * width * height];
        // One band per row of tiles (j from north to south); each band owns its rows of the
        // three planes, so bands render in parallel straight into the mosaic.
        let band = TILE_PX * width;
        let (areas, rest) = data.split_at_mut(width * height);
        let (ways, nodes) = rest.split_at_mut(width * height);
        let bands: Vec<[&mut [u8]; 3]> = areas
            .chunks_mut(band)
            .zip(ways.chunks_mut(band))
            .zip(nodes.chunks_mut(band))
            .map(|((a, w), n)| [a, w, n])
            .collect();
        bands.into_par_iter().enumerate().for_each(|(b, mut planes)| {
            let j = ny - 1 - b;
            for i in 0..nx {
                let raster = render_tile(map, &region.tile(i, j), &buckets[j * nx + i]);
                for (c, plane) in planes.iter_mut().enumerate() {
                    for r in 0..TILE_PX {
                        let src = &raster[(c * TILE_PX + r) * TILE_PX..][..TILE_PX];
                        plane[r * width + i * TILE_PX..][..TILE_PX].copy_from_slice(src);
                    }
                }
                progress.inc(1);
            }
        });
        Mosaic { region: *region, width, height, data }
    }

    /// Mosaic row and column of pixel (0, 0) of the crop centred at `centre` (east, north):
    /// `TileManager.query(BoundaryBox(xy - 50, xy + 50))` snaps the crop to the 0.5 m grid of the
    /// region, numpy round half to even, with the reference's operation order.
    pub fn crop_origin(&self, centre: [f64; 2]) -> (i64, i64) {
        let half = TILE_SIZE_M / 2.0;
        let r = &self.region;
        let kx = (((centre[0] - half) + -r.xmin) * PPM).round_ties_even() as i64;
        let ky = (((centre[1] + half) + -r.ymin) * PPM).round_ties_even() as i64;
        (self.height as i64 - ky, kx)
    }

    /// Write the crop centred at `centre` into `out` (`[3, 200, 200]`), zero outside the region.
    pub fn crop_into(&self, centre: [f64; 2], out: &mut [u8]) {
        assert_eq!(out.len(), TILE_BYTES, "crop buffer size");
        let (row0, col0) = self.crop_origin(centre);
        let (c_lo, c_hi) = (col0.max(0), (col0 + TILE_PX as i64).min(self.width as i64));
        let (r_lo, r_hi) = (row0.max(0), (row0 + TILE_PX as i64).min(self.height as i64));
        if c_lo >= c_hi || r_lo >= r_hi {
            out.fill(0);
            return;
        }
        let inside = c_lo == col0 && c_hi == col0 + TILE_PX as i64 && r_lo == row0 && r_hi == row0 + TILE_PX as i64;
        if !inside {
            out.fill(0);
        }
        let (dc0, dc1) = ((c_lo - col0) as usize, (c_hi - col0) as usize);
        for c in 0..CHANNELS {
            for src_row in r_lo..r_hi {
                let src = (c * self.height + src_row as usize) * self.width;
                let dst = (c * TILE_PX + (src_row - row0) as usize) * TILE_PX;
                out[dst + dc0..dst + dc1].copy_from_slice(&self.data[src + c_lo as usize..src + c_hi as usize]);
            }
        }
    }

    /// The crop centred at `centre` (see [`Mosaic::crop_into`]).
    pub fn crop(&self, centre: [f64; 2]) -> Crop {
        let mut raster = vec![0u8; TILE_BYTES];
        self.crop_into(centre, &mut raster);
        let (row0, col0) = self.crop_origin(centre);
        Crop { raster, row0, col0 }
    }

    /// Pixels per class value in each channel: `counts[c][v]`.
    pub fn histogram(&self) -> [Vec<u64>; 3] {
        let plane = self.width * self.height;
        let mut out: [Vec<u64>; 3] = Default::default();
        for (c, ch) in Channel::ALL.iter().enumerate() {
            let counts = self.data[c * plane..(c + 1) * plane]
                .par_chunks(1 << 20)
                .map(count_bytes)
                .reduce(|| [0; 256], |a, b| std::array::from_fn(|v| a[v] + b[v]));
            out[c] = counts[..=ch.table().len()].to_vec();
        }
        out
    }
}

/// How often each byte value occurs in `values`. Four tables, filled in turn, so that a run of
/// one value (most of a mosaic is 0) is not one long chain of increments of one counter: 5x
/// faster here than one table (the fresh `tiles --mosaic` process spent 25 ms in it at 2000 x
/// 2000 px).
fn count_bytes(values: &[u8]) -> [u64; 256] {
    let mut t = [[0u64; 256]; 4];
    let quads = values.chunks_exact(4);
    for &v in quads.remainder() {
        t[0][v as usize] += 1;
    }
    for q in quads {
        for k in 0..4 {
            t[k][q[k] as usize] += 1;
        }
    }
    std::array::from_fn(|v| t[0][v] + t[1][v] + t[2][v] + t[3][v])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn byte_counts_add_up_to_every_value() {
        let values: Vec<u8> = (0..1_000_003u32).map(|i| if i % 7 == 0 { (i % 251) as u8 } else { 0 }).collect();
        let mut naive = [0u64; 256];
        values.iter().for_each(|&v| naive[v as usize] += 1);
        assert_eq!(count_bytes(&values), naive);
        assert_eq!(count_bytes(&values[10..13]), count_bytes(&[0, 0, 0]));
    }

    #[test]
    fn region_validation() {
        assert!(Region::new(-400.0, -300.0, 400.0, 300.0).is_ok());
        assert!(Region::new(-400.0, -300.0, 450.0, 300.0).is_err());
        assert!(Region::new(0.0, 0.0, 0.0, 100.0).is_err());
        assert!(Region::new(24_900.0, 0.0, 25_100.0, 100.0).is_err());
        let r = Region::new(-400.0, -300.0, 400.0, 300.0).unwrap();
        assert_eq!((r.tiles_x(), r.tiles_y(), r.width_px(), r.height_px()), (8, 6, 1600, 1200));
        assert_eq!(r.tile(7, 5), Region { xmin: 300.0, ymin: 200.0, xmax: 400.0, ymax: 300.0 });
    }

    #[test]
    fn region_around_points() {
        let r = Region::around(&[[-224.02, -150.41], [224.0, 150.43]]).unwrap().unwrap();
        assert_eq!(r, Region { xmin: -400.0, ymin: -300.0, xmax: 400.0, ymax: 300.0 });
    }

    #[test]
    fn crop_snaps_half_pixel_ties_to_even() {
        let region = Region::new(-100.0, -100.0, 100.0, 100.0).unwrap();
        let mut data = vec![0u8; 3 * 400 * 400];
        for (i, v) in data.iter_mut().enumerate() {
            *v = (i % 251) as u8;
        }
        let m = Mosaic { region, width: 400, height: 400, data };
        // x - 50 - xmin = 50.25 -> 100.5 px -> 100 (even); y + 50 - ymin = 150.75 -> 301.5 -> 302
        let c = m.crop([0.25, 0.75]);
        assert_eq!((c.col0, c.row0), (100, 400 - 302));
        assert_eq!(c.raster[0], m.data[(c.row0 as usize) * 400 + 100]);
        // a crop at the corner is zero outside
        let c = m.crop([-100.0, -100.0]);
        assert_eq!((c.col0, c.row0), (-100, 300));
        assert_eq!(c.raster[0], 0);
        assert_eq!(c.raster[100], m.data[300 * 400]);
        assert_eq!(c.raster[100 * 200 + 100], 0);
    }
}
