//! The paper's hand-crafted baselines on the same shards and database as OPAL (issue 13, in
//! progress): the Building descriptor and its rotation-invariant match ([`building`]), Scan
//! Context in its cross-modal form ([`scan_context`]), and the two ways they rank a database:
//! every tile by the shift distance (Building¹), or candidates by a rotation-invariant key first
//! (Building², Scan Context).

pub mod building;
pub mod scan_context;

/// The database ranked for one query, best first, by `distance(tile)` (`None`: no match; such
/// tiles go last, in index order). Ties go to the lower index.
pub fn rank_all(n_db: usize, distance: impl Fn(usize) -> Option<f32>) -> Vec<(usize, f32)> {
    let mut r: Vec<(usize, f32)> = (0..n_db).map(|i| (i, distance(i).unwrap_or(f32::INFINITY))).collect();
    r.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    r
}

/// Two stages: the `n` tiles whose keys are nearest the query's (squared Euclidean distance,
/// exact), re-ranked by `distance(tile)`; best first.
pub fn rank_two_stage(
    query_key: &[f32],
    keys: &[Vec<f32>],
    n: usize,
    distance: impl Fn(usize) -> Option<f32>,
) -> Vec<(usize, f32)> {
    let d2 = |k: &[f32]| k.iter().zip(query_key).map(|(a, b)| (a - b) * (a - b)).sum::<f32>();
    let by_key = rank_all(keys.len(), |i| Some(d2(&keys[i])));
    let candidates: Vec<usize> = by_key.into_iter().take(n).map(|c| c.0).collect();
    let mut r: Vec<(usize, f32)> = candidates.iter().map(|&i| (i, distance(i).unwrap_or(f32::INFINITY))).collect();
    r.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranking_orders_by_distance_and_two_stages_rerank_the_key_candidates() {
        let dist = [Some(3.0), None, Some(1.0), Some(1.0), Some(0.5)];
        let all = rank_all(5, |i| dist[i]);
        assert_eq!(all.iter().map(|r| r.0).collect::<Vec<_>>(), vec![4, 2, 3, 0, 1]);
        // keys put tiles 0, 2 and 3 nearest; tile 4 (the best distance) is not a candidate
        let keys = vec![vec![0.0], vec![5.0], vec![0.1], vec![0.2], vec![9.0]];
        let two = rank_two_stage(&[0.0], &keys, 3, |i| dist[i]);
        assert_eq!(two.iter().map(|r| r.0).collect::<Vec<_>>(), vec![2, 3, 0]);
    }
}
