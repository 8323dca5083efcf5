//! The test database's positions: samples every 1 m along road-class ways (spec §5.2, the
//! sampler section of `golden-raster/README.md`).
//!
//! The sampled ways are the renderer's `road` lines (the road regex on `highway:*`, with its
//! level/layer/underground filters; closed area ways are not lines), taken whole in file order.
//! Each way is projected to UTM (the zone of the region centre); every segment A->B of length
//! L > 0 emits `A + k (B - A) / L` for k = 0, 1, 2, ... < L, restarting at every node; the last
//! node of the way is emitted too. Nothing is de-duplicated, so nodes shared by ways repeat.
//! Node samples carry the exact OSM coordinates; the others come back through the inverse UTM.

use crate::geo::utm::{forward, inverse, Zone};
use crate::map::classes::Class;
use crate::map::mapdata::MapData;
use crate::map::osm::OsmData;

/// One sample of the road database.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadSample {
    /// The OSM way it lies on.
    pub way: i64,
    /// Segment index within the way (the last node has the index of the way's last node).
    pub segment: usize,
    /// Metres from the segment's first node, in UTM.
    pub k: f64,
    /// Whether the sample is an OSM node (exact coordinates).
    pub is_node: bool,
    pub lat: f64,
    pub lon: f64,
}

/// Sample the road lines of `map` every `step` metres in `zone`. `osm` supplies the exact node
/// coordinates.
pub fn sample_roads(osm: &OsmData, map: &MapData, zone: Zone, step: f64) -> Vec<RoadSample> {
    let mut out = Vec::new();
    for line in map.lines.iter().filter(|l| l.class == Class::ROAD) {
        let ll: Vec<[f64; 2]> = line.nodes.iter().map(|id| osm.coords[id]).collect();
        let utm: Vec<[f64; 2]> = ll.iter().map(|c| forward(zone, c[0], c[1])).collect();
        for (s, w) in utm.windows(2).enumerate() {
            let (a, b) = (w[0], w[1]);
            let d = [b[0] - a[0], b[1] - a[1]];
            let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
            if len <= 0.0 {
                continue;
            }
            let mut i = 0u64;
            loop {
                let k = i as f64 * step;
                if k >= len {
                    break;
                }
                let (lat, lon) = if i == 0 {
                    (ll[s][0], ll[s][1])
                } else {
                    inverse(zone, a[0] + k * d[0] / len, a[1] + k * d[1] / len)
                };
                out.push(RoadSample { way: line.id, segment: s, k, is_node: i == 0, lat, lon });
                i += 1;
            }
        }
        if let Some(last) = ll.last() {
            let segment = ll.len() - 1;
            out.push(RoadSample { way: line.id, segment, k: 0.0, is_node: true, lat: last[0], lon: last[1] });
        }
    }
    out
}
