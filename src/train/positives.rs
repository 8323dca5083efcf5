//! The scans training takes and where each one's positive tile comes from: its own training tile
//! (a `pairs` set), or a tile of a road database within a radius of it (an `eval` set), drawn
//! anew every epoch, as the test draws its tiles: on the road centre lines every metre, never at
//! the car's pose.

use super::config::TrainConfig;
use crate::error::{Error, Result};
use crate::geo::projection::Projection;
use crate::net::augment::Pair;
use crate::shards::{Set, SetKind, ShardSet, TileLoc};
use crate::util::rng::Rng;

/// Stream of the positives' draws (apart from the shuffles' and the augmentations').
const POSITIVE_STREAM: u64 = 0x706f_7369_7469_7665;

/// One scan of a training set.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainScan {
    /// Index of its set.
    pub set: usize,
    pub frame: i32,
    /// East/north in a projection of its set, m (where the shards know the scan's position).
    pub xy: Option<[f64; 2]>,
    /// Road-database tiles that may be its positive, nearest first; empty for a `pairs` set.
    pub road: Vec<TileLoc>,
}

impl TrainScan {
    /// The scan and its positive tile in `epoch` (a road tile drawn from the seed, the epoch and
    /// the scan's index `index` among the training scans).
    pub fn load(&self, shards: &ShardSet, sets: &[Set], seed: u64, epoch: usize, index: usize) -> Result<Pair> {
        let set = &sets[self.set];
        let scan = shards.scan(&set.seq, self.frame)?;
        let (raster, first_ring) = if self.road.is_empty() {
            shards.train_tile(&set.tiles, &set.seq, self.frame)?
        } else {
            let mut rng = Rng::derive(seed ^ POSITIVE_STREAM, ((epoch as u64) << 32) | index as u64);
            shards.tile_at(&self.road[rng.below(self.road.len() as u64) as usize])?
        };
        Ok(Pair { scan, raster, first_ring })
    }
}

/// A uniform grid of points for radius queries.
pub struct Nearby<'a> {
    points: &'a [[f64; 2]],
    cell: f64,
    cells: rustc_hash::FxHashMap<(i64, i64), Vec<usize>>,
}

impl<'a> Nearby<'a> {
    /// `points` in cells of `cell` metres (the largest radius asked for).
    pub fn new(points: &'a [[f64; 2]], cell: f64) -> Nearby<'a> {
        let mut cells: rustc_hash::FxHashMap<(i64, i64), Vec<usize>> = Default::default();
        for (i, p) in points.iter().enumerate() {
            cells.entry(Self::key(*p, cell)).or_default().push(i);
        }
        Nearby { points, cell, cells }
    }

    fn key(p: [f64; 2], cell: f64) -> (i64, i64) {
        ((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64)
    }

    /// The points within `radius` (at most the cell size) of `q`, nearest first (ties by index).
    pub fn within(&self, q: [f64; 2], radius: f64) -> Vec<usize> {
        let (cx, cy) = Self::key(q, self.cell);
        let d = |i: usize| (self.points[i][0] - q[0]).hypot(self.points[i][1] - q[1]);
        let mut out: Vec<(f64, usize)> = (cx - 1..=cx + 1)
            .flat_map(|x| (cy - 1..=cy + 1).map(move |y| (x, y)))
            .filter_map(|k| self.cells.get(&k))
            .flatten()
            .map(|&i| (d(i), i))
            .filter(|(di, _)| *di <= radius)
            .collect();
        out.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        out.into_iter().map(|(_, i)| i).collect()
    }
}

/// What [`training_scans`] found.
pub struct Scans {
    pub scans: Vec<TrainScan>,
    /// Scans of road-database sets left out: no position, or no tile within the radius.
    pub without_positive: usize,
}

/// The scans of the training sets, each with its positions and, for an `eval` set, the road
/// tiles within `cfg.positive_radius_m`.
pub fn training_scans(shards: &ShardSet, sets: &[Set], cfg: &TrainConfig) -> Result<Scans> {
    let (mut scans, mut without_positive) = (Vec::new(), 0);
    for (i, set) in sets.iter().enumerate() {
        let positions = shards.scan_positions(&set.seq)?;
        let origin = positions.values().flatten().next().copied();
        let proj = origin.map(|o| Projection::new(o[0], o[1]));
        let xy_of = |ll: &[f64; 2]| proj.as_ref().map(|p| p.project_unchecked(ll[0], ll[1]));
        let frames = match set.kind {
            SetKind::Pairs => shards.pair_frames(set),
            SetKind::Eval => shards.frames(&set.seq),
        };
        if set.kind == SetKind::Pairs {
            scans.extend(frames.into_iter().map(|frame| TrainScan {
                set: i,
                frame,
                xy: positions.get(&frame).copied().flatten().and_then(|ll| xy_of(&ll)),
                road: Vec::new(),
            }));
            continue;
        }
        let places = shards.tile_places(&set.tiles)?;
        let (Some(_), false) = (&proj, places.is_empty()) else {
            return Err(Error::Invalid {
                path: shards.dir.join("manifest.json"),
                msg: format!(
                    "set {:?}: training on a road database needs scans with positions (shards built with \
                     --trajectory) and tiles ({} here)",
                    set.name,
                    places.len()
                ),
            });
        };
        let tile_xy: Vec<[f64; 2]> = places.iter().filter_map(|t| xy_of(&t.lat_lon)).collect();
        let grid = Nearby::new(&tile_xy, cfg.positive_radius_m);
        for frame in frames {
            let xy = positions.get(&frame).copied().flatten().and_then(|ll| xy_of(&ll));
            let road: Vec<TileLoc> = xy
                .map(|q| grid.within(q, cfg.positive_radius_m).into_iter().map(|t| places[t].loc.clone()).collect())
                .unwrap_or_default();
            if road.is_empty() {
                without_positive += 1;
            } else {
                scans.push(TrainScan { set: i, frame, xy, road });
            }
        }
    }
    Ok(Scans { scans, without_positive })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearby_finds_exactly_the_points_within_the_radius_nearest_first() {
        // a road centre line with a tile every metre, and points off it
        let mut pts: Vec<[f64; 2]> = (0..200).map(|i| [i as f64 - 100.0, 0.0]).collect();
        pts.extend([[0.0, 4.9], [0.3, -5.2], [-3.0, 3.0]]);
        let grid = Nearby::new(&pts, 5.0);
        for q in [[0.2, 1.5], [-99.7, -4.0], [37.5, 4.99], [250.0, 0.0]] {
            let got = grid.within(q, 5.0);
            let d = |i: usize| (pts[i][0] - q[0]).hypot(pts[i][1] - q[1]);
            let mut want: Vec<usize> = (0..pts.len()).filter(|&i| d(i) <= 5.0).collect();
            want.sort_by(|&a, &b| d(a).total_cmp(&d(b)));
            assert_eq!(got, want, "query {q:?}");
        }
        assert_eq!(grid.within([0.2, 1.5], 5.0)[0], 100, "the tile at x = 0 is nearest");
        assert!(grid.within([250.0, 0.0], 5.0).is_empty());
    }
}
