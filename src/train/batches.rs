//! The batches of an epoch. The other pairs of a batch are each pair's negatives; drawn at random
//! from many towns they are mostly easy (another town). With `neighbours` > 1 a batch is made of
//! neighbourhoods: scans of one drive a street apart (10-50 m by default), whose tiles are the
//! look-alikes the test has to tell apart, none so near that it shares the positive's view.
//! With `town_batches` every batch is one set's, so that all its negatives are the same town's;
//! with descriptors of the scans (`mine_batches`), every batch gathers look-alikes (`mining`).

use super::config::TrainConfig;
use super::mining::{alike_batches, fill_batches};
use super::positives::TrainScan;
use crate::net::retrieval::Descriptors;
use crate::util::rng::Rng;

/// The batches of `epoch`: indices into `scans`, each scan at most once. With one neighbour per
/// neighbourhood and no `alike` descriptors (one per scan), the reference's: a seeded shuffle cut
/// into batches.
pub(super) fn epoch_batches(
    scans: &[TrainScan],
    cfg: &TrainConfig,
    epoch: usize,
    alike: Option<&Descriptors>,
) -> Vec<Vec<usize>> {
    let mut rng = Rng::derive(cfg.seed, epoch as u64);
    let mut order: Vec<usize> = (0..scans.len()).collect();
    rng.shuffle(&mut order);
    let groups = if cfg.neighbours > 1 {
        neighbourhoods(scans, &order, cfg.neighbours, cfg.neighbour_range_m, &mut rng)
    } else {
        order.iter().map(|&i| vec![i]).collect()
    };
    // a whole batch, or with `drop_last` off a last one of at least two pairs
    let kept = |b: &[usize]| b.len() == cfg.batch_size || (!cfg.drop_last && b.len() >= 2);
    let cut = |order: &[usize]| -> Vec<Vec<usize>> {
        order.chunks(cfg.batch_size).filter(|c| kept(c)).map(<[usize]>::to_vec).collect()
    };
    if let Some(alike) = alike {
        let (whole, partial): (Vec<_>, Vec<_>) = groups.into_iter().partition(|g| g.len() == cfg.neighbours);
        let per_batch = cfg.batch_size / cfg.neighbours;
        let (mut batches, left) =
            alike_batches(scans, &whole, alike, per_batch, cfg.neighbour_range_m[0], cfg.town_batches);
        let rest = fill_batches(scans, &[left, partial.concat()].concat(), cfg.batch_size, cfg.neighbour_range_m[0]);
        batches.extend(rest.into_iter().filter(|b| kept(b)));
        return batches;
    }
    let order = groups.concat();
    if !cfg.town_batches {
        return cut(&order);
    }
    // each set's scans in `order`'s order (whole neighbourhoods stay whole), cut, then shuffled
    let mut sets: Vec<usize> = scans.iter().map(|s| s.set).collect();
    sets.sort_unstable();
    sets.dedup();
    let mut batches: Vec<Vec<usize>> = sets
        .iter()
        .flat_map(|&set| cut(&order.iter().copied().filter(|&i| scans[i].set == set).collect::<Vec<_>>()))
        .collect();
    rng.shuffle(&mut batches);
    batches
}

/// `order` grouped: each scan in turn (not yet taken) with up to `size - 1` others of its set,
/// in `order`'s order, each `range[0]..=range[1]` m from it and at least `range[0]` m from every
/// other member; the neighbourhoods shuffled, the whole ones first.
fn neighbourhoods(
    scans: &[TrainScan],
    order: &[usize],
    size: usize,
    range: [f64; 2],
    rng: &mut Rng,
) -> Vec<Vec<usize>> {
    let d = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let mut taken = vec![false; scans.len()];
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for &a in order {
        if taken[a] {
            continue;
        }
        taken[a] = true;
        let mut group = vec![a];
        if let Some(at) = scans[a].xy {
            for &b in order {
                if group.len() == size {
                    break;
                }
                let Some(bt) = scans[b].xy.filter(|_| !taken[b] && scans[b].set == scans[a].set) else { continue };
                let near = |g: &usize| scans[*g].xy.is_some_and(|x| d(x, bt) < range[0]);
                if (range[0]..=range[1]).contains(&d(at, bt)) && !group.iter().any(near) {
                    taken[b] = true;
                    group.push(b);
                }
            }
        }
        groups.push(group);
    }
    rng.shuffle(&mut groups);
    // whole neighbourhoods first, so that they do not straddle batches (`size` divides the batch)
    groups.sort_by_key(|g| std::cmp::Reverse(g.len()));
    groups
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::config::TrainConfig;

    /// Two straight drives of 201 scans, 4 m apart.
    fn drives() -> Vec<TrainScan> {
        (0..2)
            .flat_map(|set| {
                (0..201).map(move |i| TrainScan { set, frame: i, xy: Some([4.0 * i as f64, 0.0]), road: Vec::new() })
            })
            .collect()
    }

    #[test]
    fn one_neighbour_is_the_seeded_shuffle_cut_into_batches() {
        let scans = drives();
        let cfg = TrainConfig::new().with_seed(7);
        let b = epoch_batches(&scans, &cfg, 3, None);
        let mut want: Vec<usize> = (0..scans.len()).collect();
        Rng::derive(7, 3).shuffle(&mut want);
        assert_eq!(b.len(), scans.len() / 16);
        assert_eq!(b.concat(), want[..b.len() * 16]);
        assert_ne!(epoch_batches(&scans, &cfg, 4, None), b, "another epoch, another order");
    }

    #[test]
    fn neighbourhoods_are_one_drive_a_street_apart() {
        let scans = drives();
        let cfg = TrainConfig::new().with_seed(7).with_neighbours(4).with_drop_last(false);
        let batches = epoch_batches(&scans, &cfg, 1, None);
        let all = batches.concat();
        let mut seen = all.clone();
        seen.sort();
        seen.dedup();
        assert_eq!(seen.len(), all.len(), "each scan at most once");
        assert!(all.len() >= scans.len() - 1, "all but a last lone scan are used: {}", all.len());
        let d = |a: usize, b: usize| {
            let (p, q) = (scans[a].xy.unwrap(), scans[b].xy.unwrap());
            (p[0] - q[0]).hypot(p[1] - q[1])
        };
        let (mut full, mut groups) = (0, 0);
        for batch in &batches {
            for g in batch.chunks(4) {
                // a chunk of 4 is one neighbourhood where the groups before it were full
                if g.iter().all(|&x| scans[x].set == scans[g[0]].set)
                    && g.iter().skip(1).all(|&x| (10.0..=50.0).contains(&d(g[0], x)))
                {
                    full += 1;
                    for (i, &x) in g.iter().enumerate() {
                        assert!(g[i + 1..].iter().all(|&y| d(x, y) >= 10.0), "{g:?}: two members nearer than 10 m");
                    }
                }
                groups += 1;
            }
        }
        // a straight drive is the hardest case (its last scans have no free neighbours left): 88 %
        assert!(full * 100 >= groups * 85, "{full} of {groups} chunks are neighbourhoods");
    }

    #[test]
    fn town_batches_hold_one_set_each_and_mix_the_sets_across_the_epoch() {
        let scans = drives();
        let mixed = TrainConfig::new().with_seed(7).with_neighbours(4);
        let one_set = |b: &Vec<usize>| b.iter().all(|&x| scans[x].set == scans[b[0]].set);
        assert!(!epoch_batches(&scans, &mixed, 1, None).iter().all(one_set), "without the option the sets mix");
        let cfg = mixed.with_town_batches(true);
        let batches = epoch_batches(&scans, &cfg, 1, None);
        assert!(batches.iter().all(one_set), "every batch is one set's");
        assert!(batches.iter().all(|b| b.len() == 16));
        // each set loses at most one incomplete batch
        assert!(batches.len() >= 2 * (201 / 16) - 2, "{} batches", batches.len());
        let mut seen = batches.concat();
        seen.sort();
        let n = seen.len();
        seen.dedup();
        assert_eq!(seen.len(), n, "each scan at most once");
        let first: Vec<usize> = batches.iter().take(6).map(|b| scans[b[0]].set).collect();
        assert!(first.contains(&0) && first.contains(&1), "the sets' batches are shuffled together: {first:?}");
        // the neighbourhoods survive: most chunks of 4 are a street apart
        let d = |a: usize, b: usize| (scans[a].xy.unwrap()[0] - scans[b].xy.unwrap()[0]).abs();
        let chunks: Vec<&[usize]> = batches.iter().flat_map(|b| b.chunks(4)).collect();
        let street = chunks.iter().filter(|g| g.iter().skip(1).all(|&x| (10.0..=50.0).contains(&d(g[0], x)))).count();
        assert!(street * 100 >= chunks.len() * 85, "{street} of {} chunks are neighbourhoods", chunks.len());
    }

    #[test]
    fn mined_batches_are_whole_and_keep_the_scans_of_a_set_apart() {
        let scans = drives();
        // descriptors that find scans alike by where they are along their drive
        let values =
            scans.iter().flat_map(|s| [(s.frame as f32 / 30.0).cos(), (s.frame as f32 / 30.0).sin()]).collect();
        let alike = Descriptors { dim: 2, values };
        let cfg = TrainConfig::new().with_seed(7).with_neighbours(4).with_mine_batches(true);
        let batches = epoch_batches(&scans, &cfg, 1, Some(&alike));
        assert!(batches.iter().all(|b| b.len() == 16));
        let mut seen = batches.concat();
        seen.sort();
        let n = seen.len();
        seen.dedup();
        assert_eq!(seen.len(), n, "each scan at most once");
        assert!(n * 100 >= scans.len() * 80, "{n} of {} scans used", scans.len());
        for b in &batches {
            for (i, &x) in b.iter().enumerate() {
                for &y in &b[i + 1..] {
                    let d = (scans[x].xy.unwrap()[0] - scans[y].xy.unwrap()[0]).abs();
                    assert!(scans[x].set != scans[y].set || d >= 10.0, "{x} and {y}: {d} m apart in one batch");
                }
            }
        }
        // alike places share batches: both drives' same stretch (the same descriptors) meet
        let mixed = batches.iter().filter(|b| b.iter().any(|&x| scans[x].set != scans[b[0]].set)).count();
        assert!(mixed * 2 >= batches.len(), "{mixed} of {} batches mix the drives", batches.len());
    }
}
