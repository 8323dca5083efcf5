//! Batches of look-alikes: the network of the epoch's start describes every training scan, and
//! each batch gathers the neighbourhoods it finds most alike, so that a scan's negatives are the
//! places it confuses (issue 29's hard negatives), not the easy ones a random batch holds. Scans of
//! one set in a batch stay at least `neighbour_range_m[0]` apart, so that no negative shares the
//! positive's view.

use super::positives::TrainScan;
use crate::error::Result;
use crate::net::model::Opal;
use crate::net::retrieval::{self, Descriptors};
use crate::shards::{Set, ShardSet};
use burn::prelude::*;
use rayon::prelude::*;

/// Descriptors of all `scans` (in order) by `model` (inference mode, no augmentation).
pub(super) fn describe(
    model: &Opal,
    shards: &ShardSet,
    sets: &[Set],
    scans: &[TrainScan],
    device: &Device,
) -> Result<Descriptors> {
    let mut d = Descriptors::new();
    for (b, chunk) in scans.chunks(retrieval::TILES_PER_BATCH).enumerate() {
        let records = chunk.par_iter().map(|s| shards.scan(&sets[s.set].seq, s.frame)).collect::<Result<Vec<_>>>()?;
        d.append(retrieval::scan_descriptors(model, &records, b as u64, device));
    }
    Ok(d)
}

/// `groups` (neighbourhoods, in a seeded order) laid into batches of `per_batch` groups: each
/// batch the first group not yet taken with the `per_batch - 1` others most alike to it (the
/// cosine of their members' mean descriptors) among those that keep every two scans of one set
/// `min_m` apart (and, with `one_set`, are of its set). Also the scans of the groups left without
/// enough partners, in order.
pub(super) fn alike_batches(
    scans: &[TrainScan],
    groups: &[Vec<usize>],
    alike: &Descriptors,
    per_batch: usize,
    min_m: f64,
    one_set: bool,
) -> (Vec<Vec<usize>>, Vec<usize>) {
    let means: Vec<Vec<f32>> = groups.iter().map(|g| mean_direction(g.iter().map(|&i| alike.row(i)))).collect();
    let far_enough = |a: &[usize], b: &[usize]| far_apart(scans, a, b, min_m);
    let mut taken = vec![false; groups.len()];
    let mut batches = Vec::new();
    let mut leftover = Vec::new();
    for seed in 0..groups.len() {
        if taken[seed] {
            continue;
        }
        taken[seed] = true;
        let mut sims: Vec<(f32, usize)> = (0..groups.len())
            .filter(|&c| !taken[c] && (!one_set || scans[groups[c][0]].set == scans[groups[seed][0]].set))
            .map(|c| (dot(&means[seed], &means[c]), c))
            .collect();
        sims.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let mut batch = groups[seed].clone();
        let mut members = vec![seed];
        for &(_, c) in &sims {
            if members.len() == per_batch {
                break;
            }
            if far_enough(&batch, &groups[c]) {
                batch.extend_from_slice(&groups[c]);
                members.push(c);
            }
        }
        if members.len() == per_batch {
            members.iter().for_each(|&m| taken[m] = true);
            batches.push(batch);
        } else {
            leftover.push(seed);
        }
    }
    (batches, leftover.iter().flat_map(|&g| groups[g].iter().copied()).collect())
}

/// Whether every scan of `a` is at least `min_m` from every scan of `b` of its set.
fn far_apart(scans: &[TrainScan], a: &[usize], b: &[usize], min_m: f64) -> bool {
    a.iter().all(|&i| {
        b.iter().all(|&j| {
            scans[i].set != scans[j].set
                || match (scans[i].xy, scans[j].xy) {
                    (Some(p), Some(q)) => (p[0] - q[0]).hypot(p[1] - q[1]) >= min_m,
                    _ => true,
                }
        })
    })
}

/// `order` laid into batches of `size`: each scan into the first open batch that it keeps
/// `min_m` from every scan of its set, or a new one; the full batches, then the others.
pub(super) fn fill_batches(scans: &[TrainScan], order: &[usize], size: usize, min_m: f64) -> Vec<Vec<usize>> {
    let (mut full, mut open): (Vec<Vec<usize>>, Vec<Vec<usize>>) = (Vec::new(), Vec::new());
    for &i in order {
        match open.iter().position(|b| far_apart(scans, b, &[i], min_m)) {
            Some(k) => open[k].push(i),
            None => {
                open.push(vec![i]);
            }
        }
        if let Some(k) = open.iter().position(|b| b.len() == size) {
            full.push(open.remove(k));
        }
    }
    full.extend(open);
    full
}

/// The unit vector along the sum of `rows`.
fn mean_direction<'a>(rows: impl Iterator<Item = &'a [f32]>) -> Vec<f32> {
    let mut sum: Vec<f32> = Vec::new();
    for r in rows {
        if sum.is_empty() {
            sum = vec![0.0; r.len()];
        }
        sum.iter_mut().zip(r).for_each(|(s, x)| *s += x);
    }
    let norm = dot(&sum, &sum).sqrt().max(f32::MIN_POSITIVE);
    sum.iter().map(|x| x / norm).collect()
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan(set: usize, x: f64) -> TrainScan {
        TrainScan { set, frame: x as i32, xy: Some([x, 0.0]), road: Vec::new() }
    }

    #[test]
    fn a_batch_gathers_the_most_alike_groups_that_are_far_enough_apart() {
        // eight single-scan groups; descriptors in 2-D: four point east, four north
        let scans: Vec<TrainScan> = (0..8).map(|i| scan(i % 2, 100.0 * i as f64)).collect();
        let east = [0, 2, 5, 7];
        let values = (0..8).flat_map(|i| if east.contains(&i) { [1.0, 0.05 * i as f32] } else { [0.0, 1.0] }).collect();
        let alike = Descriptors { dim: 2, values };
        let groups: Vec<Vec<usize>> = (0..8).map(|i| vec![i]).collect();
        let (b, left) = alike_batches(&scans, &groups, &alike, 4, 10.0, false);
        let sorted = |v: &Vec<usize>| {
            let mut v = v.clone();
            v.sort();
            v
        };
        assert_eq!(sorted(&b[0]), vec![0, 2, 5, 7], "the east-pointing scans together");
        assert_eq!(sorted(&b[1]), vec![1, 3, 4, 6]);
        assert_eq!(b.len(), 2);
        assert!(left.is_empty(), "nothing left over: {left:?}");

        // scan 2 now lies 5 m from scan 0 (same set): it may not be its negative
        let mut near = scans.clone();
        near[2].xy = Some([5.0, 0.0]);
        let (b, left) = alike_batches(&near, &groups, &alike, 4, 10.0, false);
        assert!(b.iter().all(|b| !(b.contains(&0) && b.contains(&2))), "{b:?}");
        let mut all = [b.concat(), left].concat();
        all.sort();
        assert_eq!(all, (0..8).collect::<Vec<_>>(), "every scan once");

        // one set per batch: set 0 holds 0, 2, 4, 6
        let (b, _) = alike_batches(&scans, &groups, &alike, 4, 10.0, true);
        assert_eq!(sorted(&b[0]), vec![0, 2, 4, 6]);
        assert_eq!(sorted(&b[1]), vec![1, 3, 5, 7]);
    }
}
