//! Reading only the regions a command works on. An element is kept for a region when its box
//! meets the region's: a tagged node inside it, a way whose nodes' box meets it, a multipolygon
//! whose member ways' nodes' box meets it (then with all its member ways). That is what drawing
//! the region from the whole file can touch, so both give the same pixels.
//!
//! Where a node lies against each region is its outcode (as in Cohen-Sutherland clipping: a bit
//! for west of, east of, south of and north of the box). The box of a set of nodes meets a
//! region exactly when the AND of their outcodes has no bit set for it, so a way's or a
//! relation's test needs one small code per node and per way, not their coordinates. Codes are
//! kept as runs of equal codes by ascending id ([`Runs`]), which sorted files give in order.

use super::{GeoBox, OsmData};
use rustc_hash::FxHashSet as HashSet;

/// Regions one read serves at most (4 bits of a `u64` each).
pub const MAX_REGIONS: usize = 16;

/// Metres around a rectangle of a local frame that its box in degrees adds: the deviation of
/// the frame's straight edges from parallels and meridians, for elements up to tens of
/// kilometres long (a box that is too big costs memory, one that is too small loses pixels).
pub const READ_MARGIN_M: f64 = 200.0;

/// The box in degrees holding `rect` (metres East/North in `proj`'s frame) and `margin_m`
/// around it ([`READ_MARGIN_M`] for reading).
pub fn geo_box(proj: &crate::geo::projection::Projection, rect: geo::Rect, margin_m: f64) -> GeoBox {
    let (min, max) = (rect.min(), rect.max());
    let (x0, y0, x1, y1) = (min.x - margin_m, min.y - margin_m, max.x + margin_m, max.y + margin_m);
    // the edges sampled: a straight edge of the frame is a slightly curved line in degrees
    const STEPS: usize = 16;
    let t = |k: usize| k as f64 / STEPS as f64;
    let edges = (0..=STEPS).flat_map(|k| {
        let (x, y) = (x0 + (x1 - x0) * t(k), y0 + (y1 - y0) * t(k));
        [(x, y0), (x, y1), (x0, y), (x1, y)]
    });
    GeoBox::around(edges.map(|(x, y)| proj.unproject(x, y))).expect("a rectangle has corners")
}

/// The boxes of one read.
#[derive(Debug, Clone, PartialEq)]
pub struct Regions {
    boxes: Vec<GeoBox>,
}

/// An outcode: 4 bits per region, `0` in a region's nibble for "inside it".
pub type Code = u64;

/// The AND identity: what an element without nodes contributes.
pub const ALL: Code = u64::MAX;

impl Regions {
    /// At most [`MAX_REGIONS`] boxes, at least one.
    pub fn new(boxes: Vec<GeoBox>) -> Option<Regions> {
        if boxes.is_empty() || boxes.len() > MAX_REGIONS {
            return None;
        }
        Some(Regions { boxes })
    }

    pub fn boxes(&self) -> &[GeoBox] {
        &self.boxes
    }

    /// Where a point lies against every region.
    pub fn code(&self, lat: f64, lon: f64) -> Code {
        let mut code = 0;
        for (i, b) in self.boxes.iter().enumerate() {
            let c = (lon < b.min_lon) as u64
                | ((lon > b.max_lon) as u64) << 1
                | ((lat < b.min_lat) as u64) << 2
                | ((lat > b.max_lat) as u64) << 3;
            code |= c << (4 * i);
        }
        code
    }

    /// Whether something whose outcodes AND to `code` meets a region.
    pub fn meets(&self, code: Code) -> bool {
        (0..self.boxes.len()).any(|i| (code >> (4 * i)) & 0b1111 == 0)
    }

    /// Whether a point is in a region.
    pub fn contains(&self, lat: f64, lon: f64) -> bool {
        self.meets(self.code(lat, lon))
    }
}

/// Codes by ascending id, as runs of equal codes: each run's first id and its code.
/// An id between two present ids reads the code of the run before it (an absent node or way:
/// it can only make a test keep more, never less, which costs memory, not correctness).
///
/// This is the one part of a region read that grows with the file rather than the region: on
/// the real 2013 Liechtenstein extract the nodes' codes for Vaduz change every 12 ids (5618 runs
/// of 65 733 nodes), so a run costs 5 bytes (the id as a 4-byte offset from its chunk's first
/// id, the code in as few bytes as the regions need: 1 for one or two).
#[derive(Debug, Clone)]
pub struct Runs {
    /// The first id of each chunk of runs and the index of its first run; a chunk starts where
    /// an id lies more than `u32::MAX` beyond the chunk's first id.
    chunks: Vec<(i64, usize)>,
    /// Each run's first id less its chunk's first id.
    offsets: Vec<u32>,
    /// Each run's code, `width` bytes little-endian.
    codes: Vec<u8>,
    width: usize,
    last: Option<(i64, Code)>,
}

impl Default for Runs {
    /// Runs of codes of any number of regions.
    fn default() -> Runs {
        Runs::new(MAX_REGIONS)
    }
}

impl Runs {
    /// Runs of codes of `regions` regions (at most [`MAX_REGIONS`]).
    pub fn new(regions: usize) -> Runs {
        let width = regions.clamp(1, MAX_REGIONS).div_ceil(2);
        Runs { chunks: Vec::new(), offsets: Vec::new(), codes: Vec::new(), width, last: None }
    }

    /// Append the code of `id`; `false` if `id` does not follow the last one (an unsorted file).
    pub fn push(&mut self, id: i64, code: Code) -> bool {
        if self.last.is_some_and(|(l, _)| id <= l) {
            return false;
        }
        let same = self.last.is_some_and(|(_, c)| c == code);
        self.last = Some((id, code));
        if same {
            return true;
        }
        let base = match self.chunks.last() {
            Some(&(base, _)) if id - base <= u32::MAX as i64 => base,
            _ => {
                self.chunks.push((id, self.offsets.len()));
                id
            }
        };
        self.offsets.push((id - base) as u32);
        self.codes.extend_from_slice(&code.to_le_bytes()[..self.width]);
        true
    }

    /// The code of `id`; [`ALL`] before the first id.
    pub fn get(&self, id: i64) -> Code {
        let c = self.chunks.partition_point(|&(base, _)| base <= id);
        if c == 0 {
            return ALL;
        }
        let (base, first) = self.chunks[c - 1];
        let end = self.chunks.get(c).map_or(self.offsets.len(), |next| next.1);
        let k = match u32::try_from(id - base) {
            Ok(off) => first + self.offsets[first..end].partition_point(|&o| o <= off),
            Err(_) => end,
        };
        let mut bytes = [0u8; 8];
        bytes[..self.width].copy_from_slice(&self.codes[(k - 1) * self.width..k * self.width]);
        Code::from_le_bytes(bytes)
    }

    /// Runs held.
    pub fn len(&self) -> usize {
        self.offsets.len()
    }

    pub fn is_empty(&self) -> bool {
        self.offsets.is_empty()
    }

    /// The AND of the codes of `ids`.
    pub fn and(&self, ids: impl IntoIterator<Item = i64>) -> Code {
        ids.into_iter().fold(ALL, |c, id| c & self.get(id))
    }
}

/// The kept ways of a sorted file as the whole-file readers order them: the drawable ways,
/// then the other member ways of `relations`, each by id (file order in a sorted file); ways
/// that are neither are dropped.
pub(super) fn in_reading_order(kept: Vec<super::Way>, relations: &[super::Multipolygon]) -> Vec<super::Way> {
    let members: HashSet<i64> = relations.iter().flat_map(|r| r.members.iter().map(|m| m.0)).collect();
    let (mut ways, mut others): (Vec<super::Way>, Vec<super::Way>) = kept
        .into_iter()
        .filter(|w| w.classes.drawable() || members.contains(&w.id))
        .partition(|w| w.classes.drawable());
    ways.sort_by_key(|w| w.id);
    others.sort_by_key(|w| w.id);
    ways.extend(others);
    ways
}

/// Keep what the regions need of a file read whole (the readers that cannot read a region
/// first: XML, an unsorted PBF), by the rules of the module.
pub fn retain(mut data: OsmData, regions: &Regions) -> OsmData {
    data.file_extent = data.extent();
    let code = |id: &i64| data.coords.get(id).map_or(ALL, |c| regions.code(c[0], c[1]));
    let way_code: rustc_hash::FxHashMap<i64, Code> =
        data.ways.iter().map(|w| (w.id, w.refs.iter().fold(ALL, |c, r| c & code(r)))).collect();
    data.relations.retain(|r| {
        regions.meets(r.members.iter().fold(ALL, |c, (id, _)| c & way_code.get(id).copied().unwrap_or(ALL)))
    });
    let members: HashSet<i64> = data.relations.iter().flat_map(|r| r.members.iter().map(|m| m.0)).collect();
    data.ways.retain(|w| members.contains(&w.id) || (w.classes.drawable() && regions.meets(way_code[&w.id])));
    let used: HashSet<i64> = data.ways.iter().flat_map(|w| w.refs.iter().copied()).collect();
    data.coords.retain(|id, _| used.contains(id));
    data.nodes.retain(|n| regions.contains(n.lat, n.lon));
    data.props.retain(|p| regions.contains(p.lat, p.lon));
    data
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(lat: f64, lon: f64, side: f64) -> GeoBox {
        GeoBox { min_lat: lat, min_lon: lon, max_lat: lat + side, max_lon: lon + side }
    }

    #[test]
    fn the_and_of_outcodes_meets_a_region_exactly_when_the_box_of_the_points_does() {
        let r = Regions::new(vec![square(0.0, 0.0, 1.0), square(10.0, 10.0, 1.0)]).unwrap();
        let and = |pts: &[(f64, f64)]| pts.iter().fold(ALL, |c, p| c & r.code(p.0, p.1));
        assert!(r.contains(0.5, 0.5) && r.contains(10.5, 10.0) && !r.contains(5.0, 5.0));
        // a segment across the first box with both ends outside it
        assert!(r.meets(and(&[(0.5, -1.0), (0.5, 2.0)])));
        // a ring around the first box, no node inside
        assert!(r.meets(and(&[(-1.0, -1.0), (-1.0, 2.0), (2.0, 2.0), (2.0, -1.0)])));
        // west of both, and north-east of the first only but south of the second
        assert!(!r.meets(and(&[(0.5, -3.0), (0.7, -2.0)])));
        assert!(!r.meets(and(&[(2.0, 2.0), (3.0, 5.0)])));
        // a box meeting the second region only
        assert!(r.meets(and(&[(9.0, 10.5), (12.0, 10.5)])));
        assert!(!r.meets(ALL), "nothing meets nothing");
        assert!(Regions::new(vec![]).is_none() && Regions::new(vec![square(0.0, 0.0, 1.0); 17]).is_none());
    }

    #[test]
    fn runs_hold_codes_by_ascending_id_and_refuse_an_unsorted_id() {
        let mut runs = Runs::default();
        for (id, code) in [(3, 5), (4, 5), (9, 0), (20, 5)] {
            assert!(runs.push(id, code));
        }
        assert_eq!(runs.len(), 3, "3 and 4 share a run");
        assert_eq!([1, 3, 4, 8, 9, 19, 20, 99].map(|id| runs.get(id)), [ALL, 5, 5, 5, 0, 0, 5, 5]);
        assert_eq!(runs.and([3, 20]), 5);
        assert_eq!(runs.and([3, 9]), 0);
        assert!(!runs.push(20, 1) && !runs.push(2, 1), "not after the last id");
    }

    #[test]
    fn runs_read_back_what_was_pushed_across_chunks_and_code_widths() {
        // ids with gaps beyond u32 (new chunks), codes of one region and of sixteen
        let mut state = 7u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            state >> 33
        };
        for regions in [1, 3, 16] {
            let mask = if regions == 16 { u64::MAX } else { (1u64 << (4 * regions)) - 1 };
            let mut runs = Runs::new(regions);
            let mut pushed = Vec::new();
            let mut id = -5_000_000_000i64;
            for _ in 0..3000 {
                id += 1 + if next() % 50 == 0 { 5_000_000_000 } else { (next() % 4) as i64 };
                let code = if next() % 3 == 0 { pushed.last().map_or(0, |p: &(i64, u64)| p.1) } else { next() & mask };
                assert!(runs.push(id, code));
                pushed.push((id, code));
            }
            assert!(runs.chunks.len() > 30 && runs.len() < pushed.len(), "{} chunks", runs.chunks.len());
            for w in pushed.windows(2) {
                let ((a, code), (b, _)) = (w[0], w[1]);
                for probe in [a, a + 1, (a + b) / 2, b - 1].into_iter().filter(|&p| p < b) {
                    assert_eq!(runs.get(probe), code, "{regions} regions, id {probe}");
                }
            }
            assert_eq!(runs.get(pushed[0].0 - 1), ALL);
            assert_eq!(runs.get(i64::MAX), pushed.last().unwrap().1);
        }
    }
}
