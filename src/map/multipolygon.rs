//! Areas as OSM defines them (`--areas osmium`, after libosmium's area assembler), beside the
//! reference's multipolygon parser that stays the default:
//! - a member way with an empty role is an outer ring;
//! - the roles do not decide which ring is a hole: the geometry does. A ring inside an odd number
//!   of the relation's other rings is a hole, inside an even number (none included) it is filled;
//!   so a relation of inner members only still makes an area, and an island in a hole is land;
//! - an old-style multipolygon (a `type=multipolygon` relation with no area tags of its own) takes
//!   its class from its outer ways, which are then not drawn again as areas of their own;
//! - a way listed twice, or two member ways of the same ring, make one ring, not two that cancel;
//! - the rings are filled as a polygon with holes ([`crate::map::raster::fill_nested`]): no 1-px
//!   rim of fill inside a hole.
//!
//! As in the reference, chains of member ways that do not close are closed by the fill (an
//! extract clipped at its edge still draws its areas); libosmium drops such areas.

use crate::map::classes::Class;
use crate::map::osm::{Multipolygon, Role, Way};
use geo::Coord;
use rustc_hash::{FxHashMap as HashMap, FxHashSet as HashSet};

/// How multipolygon relations become areas.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Areas {
    /// The reference's parser: members with role `outer` or `inner` only, outer rings where
    /// the roles say, every ring of a relation filled together by even-odd.
    #[default]
    Reference,
    /// OSM's rules, as libosmium assembles areas (see the module documentation).
    Osmium,
}

/// The member ways that make the rings of `rel`'s area (roles outer, inner and empty), each once.
pub fn ring_members(rel: &Multipolygon) -> Vec<i64> {
    let mut seen = HashSet::default();
    rel.members.iter().map(|m| m.0).filter(|id| seen.insert(*id)).collect()
}

/// The class of an old-style multipolygon (`rel.class` is `None`): the area class of its first
/// outer (or empty-role) member way that has one, and the member ways of that class, which the
/// relation's area replaces. `None` where no outer way has an area class.
pub fn old_style_class(rel: &Multipolygon, ways: &HashMap<i64, &Way>) -> Option<(Class, Vec<i64>)> {
    let outers: Vec<&Way> = rel
        .members
        .iter()
        .filter(|m| m.1 != Role::Inner)
        .filter_map(|m| ways.get(&m.0).copied())
        .filter(|w| w.classes.area_eligible)
        .collect();
    let class = outers.iter().find_map(|w| w.classes.area)?;
    let replaced = outers.iter().filter(|w| w.classes.area == Some(class)).map(|w| w.id).collect();
    Some((class, replaced))
}

/// Drop rings that repeat another (the same nodes, from any start, in either direction).
pub fn distinct_rings(rings: Vec<Vec<i64>>) -> Vec<Vec<i64>> {
    let mut seen = HashSet::default();
    rings
        .into_iter()
        .filter(|r| {
            let mut key: Vec<i64> = r.clone();
            if key.len() > 1 && key.first() == key.last() {
                key.pop();
            }
            key.sort_unstable();
            key.dedup();
            seen.insert(key)
        })
        .collect()
}

/// Each ring's nesting depth: how many of the other rings contain it. A ring is inside another
/// when its first vertex that is not one of the other's vertices lies inside it (rings that
/// touch share vertices; a ring made only of the other's vertices is not inside it).
pub fn nesting(rings: &[Vec<Coord>]) -> Vec<u32> {
    let key = |c: &Coord| (c.x.to_bits(), c.y.to_bits());
    let vertex_sets: Vec<HashSet<(u64, u64)>> = rings.iter().map(|r| r.iter().map(key).collect()).collect();
    (0..rings.len())
        .map(|i| {
            (0..rings.len())
                .filter(|&j| j != i)
                .filter(|&j| {
                    rings[i].iter().find(|c| !vertex_sets[j].contains(&key(c))).is_some_and(|&c| inside(c, &rings[j]))
                })
                .count() as u32
        })
        .collect()
}

/// Whether `p` lies inside the closed ring (crossing number; the last vertex may repeat the first).
fn inside(p: Coord, ring: &[Coord]) -> bool {
    let Some(&last) = ring.last() else { return false };
    let mut prev = last;
    let mut odd = false;
    for &c in ring {
        if (c.y > p.y) != (prev.y > p.y) && p.x < prev.x + (p.y - prev.y) * (c.x - prev.x) / (c.y - prev.y) {
            odd = !odd;
        }
        prev = c;
    }
    odd
}

#[cfg(test)]
mod tests {
    use super::*;
    use geo::coord;

    fn square(x: f64, y: f64, s: f64) -> Vec<Coord> {
        [(x, y), (x + s, y), (x + s, y + s), (x, y + s), (x, y)].iter().map(|&(x, y)| coord! { x: x, y: y }).collect()
    }

    #[test]
    fn depth_counts_the_rings_around_a_ring() {
        // land, a lake in it, an island in the lake; and a second piece of land beside
        let rings =
            [square(0.0, 0.0, 100.0), square(10.0, 10.0, 80.0), square(40.0, 40.0, 10.0), square(200.0, 0.0, 5.0)];
        assert_eq!(nesting(&rings), vec![0, 1, 2, 0]);
    }

    #[test]
    fn a_ring_touching_its_outer_ring_is_inside_it() {
        // the courtyard shares the outer wall's corner (0, 0)
        let outer = square(0.0, 0.0, 20.0);
        let court = square(0.0, 0.0, 5.0);
        assert_eq!(nesting(&[outer, court]), vec![0, 1]);
    }

    #[test]
    fn repeated_rings_are_one() {
        let a = vec![1, 2, 3, 4, 1];
        let b = vec![3, 2, 1, 4, 3];
        let c = vec![5, 6, 7, 5];
        assert_eq!(distinct_rings(vec![a.clone(), b, c.clone()]), vec![a, c]);
    }
}
