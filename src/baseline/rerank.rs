//! Re-ranking: the network's top candidates re-ranked by a geometric check, Building²'s shift
//! search (Cho et al.: the L1 distance of the building ranges at the best of 360 rotations) of
//! the scan's building points against each candidate's footprint rays. The two orders are fused
//! by the sum of their ranks, so that neither decides alone: the network's order where the
//! buildings cannot tell (a candidate without buildings, a scan without them), the buildings'
//! where the network sees look-alikes.

use super::building::{self, Query};
use super::Ranked;
use crate::net::retrieval::Descriptors;
use rayon::prelude::*;

/// `top` (each query's ranking, best first) with the first `candidates` of every ranking
/// re-ordered by the sum of their rank there and their rank by Building²'s shift distance among
/// them (`scans`: the queries' Building descriptors; `rays(row)`: a database row's building
/// rays). A candidate the shift search cannot match (no building on either side) takes
/// the last building rank; ties go to the network's order. The rest of each ranking, and the
/// similarities, are the network's.
pub fn rerank<'t>(
    top: &[Ranked],
    scans: &Descriptors,
    rays: impl Fn(usize) -> &'t [f32] + Sync,
    candidates: usize,
) -> Vec<Ranked> {
    assert_eq!(top.len(), scans.len(), "one Building descriptor per query");
    top.par_iter()
        .enumerate()
        .map(|(q, ranked)| {
            let head = ranked.len().min(candidates);
            let scan = scans.row(q);
            if head < 2 || scan.iter().all(|&v| v == building::EMPTY) {
                return ranked.clone();
            }
            let query = Query::new(scan);
            let distance: Vec<Option<f32>> = ranked[..head]
                .iter()
                .map(|&(row, _)| {
                    let rays = rays(row);
                    (!rays.iter().all(|&v| v == building::EMPTY)).then(|| query.shift_distance(rays).0)
                })
                .collect();
            let mut by_building: Vec<usize> = (0..head).filter(|&i| distance[i].is_some()).collect();
            by_building.sort_by(|&a, &b| distance[a].unwrap().total_cmp(&distance[b].unwrap()).then(a.cmp(&b)));
            let mut building_rank = vec![head; head];
            for (r, &i) in by_building.iter().enumerate() {
                building_rank[i] = r;
            }
            let mut order: Vec<usize> = (0..head).collect();
            order.sort_by_key(|&i| (i + building_rank[i], i));
            order.into_iter().map(|i| ranked[i]).chain(ranked[head..].iter().copied()).collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::consts::BUILDING_RAYS;

    /// Building rays: 60 bins of buildings at `range` m from `from`, the rest empty.
    fn rays(from: usize, range: f32) -> [f32; BUILDING_RAYS] {
        let mut r = [building::EMPTY; BUILDING_RAYS];
        for i in from..from + 60 {
            r[i % BUILDING_RAYS] = range;
        }
        r
    }

    #[test]
    fn the_rank_sum_of_network_and_buildings_orders_the_candidates() {
        // the scan sees 60 bins of buildings at 12 m
        let scan = rays(0, 12.0);
        // rows: 0 at 30 m, 1 without buildings, 2 the scan's turned by 90° (distance 0), 3 at 14 m
        let tiles = [rays(0, 30.0), [building::EMPTY; BUILDING_RAYS], rays(90, 12.0), rays(0, 14.0)];
        let of = |row: usize| &tiles[row][..];
        let scans = Descriptors { dim: BUILDING_RAYS, values: scan.to_vec() };
        let net: Ranked = vec![(0, 0.9), (1, 0.8), (2, 0.7), (3, 0.6)];
        // network ranks 0 1 2 3; building ranks: row 2 -> 0, row 3 -> 1, row 0 -> 2, row 1 -> 4
        // sums: row 0: 2, row 1: 5, row 2: 2, row 3: 4 -> 0 (tie with 2, network first), 2, 3, 1
        let got = rerank(std::slice::from_ref(&net), &scans, of, 4);
        assert_eq!(got[0], vec![(0, 0.9), (2, 0.7), (3, 0.6), (1, 0.8)]);
        // only the first `candidates` move; the rest keep the network's order
        let got = rerank(std::slice::from_ref(&net), &scans, of, 3);
        assert_eq!(got[0], vec![(0, 0.9), (2, 0.7), (1, 0.8), (3, 0.6)]);
        // a scan without buildings keeps the network's ranking
        let blind = Descriptors { dim: BUILDING_RAYS, values: vec![building::EMPTY; BUILDING_RAYS] };
        assert_eq!(rerank(std::slice::from_ref(&net), &blind, of, 4)[0], net);
    }
}
