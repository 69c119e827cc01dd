//! match_descriptors against its CPU reference: exact equality (distances
//! are integers on both paths), for sizes that are not multiples of the
//! 64-wide tile, empty sets, searched sets of several uniform blocks
//! (`matching::BLOCK`) with a partial last one, and ties (duplicated
//! descriptors), within a block and across blocks. A batch of pairs in
//! one submission gives each pair exactly what it gets alone.

use im360::sfm::matching::{self, Descriptors, NONE};
use kernels_tests::{ctx, rng};
use rand::Rng;

fn random(n: usize, seed: u64) -> Descriptors {
    let mut r = rng(seed);
    Descriptors { bytes: (0..n * matching::DESC_BYTES).map(|_| r.random::<u8>()).collect() }
}

#[test]
fn match_descriptors_equals_cpu_on_random_sets() {
    let ctx = ctx();
    for (k, &(na, nb)) in
        [(1usize, 1usize), (5, 0), (65, 130), (200, 63), (64, 64), (300, 257), (70, 2 * matching::BLOCK + 77)].iter().enumerate()
    {
        let a = random(na, 10 + k as u64);
        let b = random(nb, 20 + k as u64);
        let g = matching::nearest_gpu(&ctx, &a, &b).unwrap();
        let c = matching::nearest_cpu(&a, &b);
        assert_eq!(g, c, "{na} x {nb}");
        if nb == 0 {
            assert!(g.iter().all(|n| n.best == NONE));
        }
    }
    assert!(matching::nearest_gpu(&ctx, &Descriptors::default(), &random(3, 1)).unwrap().is_empty());
}

#[test]
fn match_descriptors_breaks_ties_to_the_lowest_index_and_finds_planted_matches() {
    let ctx = ctx();
    let b = random(150, 30);
    // a = a few of b's descriptors, slightly perturbed, plus b[7] duplicated at 140.
    let mut bb = b.clone();
    bb.bytes[140 * 128..141 * 128].copy_from_slice(&b.bytes[7 * 128..8 * 128]);
    let picks = [7usize, 99, 3, 149];
    let mut a = Descriptors::default();
    for &p in &picks {
        let mut d = bb.get(p).to_vec();
        d[5] = d[5].wrapping_add(1);
        a.bytes.extend(d);
    }
    let g = matching::nearest_gpu(&ctx, &a, &bb).unwrap();
    assert_eq!(g, matching::nearest_cpu(&a, &bb));
    for (i, &p) in picks.iter().enumerate() {
        assert_eq!(g[i].best, p as u32, "planted match {i}");
    }
    // b[7] and b[140] are identical: the tie goes to 7 and the second distance equals the first.
    assert_eq!(g[0].d1, g[0].d2);
    let m = matching::match_gpu(&ctx, &a, &bb, 0.8).unwrap();
    assert!(m.iter().all(|x| x.a != 0), "a tie is not distinctive");
    assert!(m.iter().any(|x| x.a == 1 && x.b == 99));
}

/// The carry between blocks: a tie between the first block and the third
/// goes to the first, and a planted match in the last (partial) block wins
/// over everything before it.
#[test]
fn match_descriptors_carries_the_best_two_across_blocks() {
    let ctx = ctx();
    let n = 2 * matching::BLOCK + 40;
    let mut b = random(n, 31);
    let (early, late, last) = (5usize, 2 * matching::BLOCK + 3, n - 1);
    let copy = b.get(early).to_vec();
    b.bytes[late * 128..(late + 1) * 128].copy_from_slice(&copy);
    let mut a = Descriptors::default();
    a.bytes.extend(b.get(late).iter().copied());
    a.bytes.extend(b.get(last).iter().copied());
    let g = matching::nearest_gpu(&ctx, &a, &b).unwrap();
    assert_eq!(g, matching::nearest_cpu(&a, &b));
    assert_eq!((g[0].best, g[0].d1, g[0].d2), (early as u32, 0, 0), "tie across blocks");
    assert_eq!((g[1].best, g[1].d1), (last as u32, 0));
    assert!(g[1].d2 > 0);
}

/// Sets that share descriptors (so that mutual matches exist), an empty
/// set, and a set of several blocks; pairs in both orders, a repeated
/// pair and pairs with the empty set.
#[test]
fn a_batch_of_pairs_matches_each_pair_alone() {
    let ctx = ctx();
    let base = random(600, 40);
    let shared = |seed: u64, n: usize| {
        let mut d = random(n, seed);
        // Every third descriptor is one of base's, nudged.
        for i in (0..n).step_by(3) {
            let mut x = base.get((i * 7) % 600).to_vec();
            x[i % 128] = x[i % 128].wrapping_add(2);
            d.bytes[i * 128..(i + 1) * 128].copy_from_slice(&x);
        }
        d
    };
    let sets = [shared(41, 130), Descriptors::default(), shared(42, matching::BLOCK + 99), base.clone(), shared(43, 63)];
    let refs: Vec<&Descriptors> = sets.iter().collect();
    let pairs = [(0, 2), (2, 0), (3, 4), (0, 1), (1, 3), (4, 2), (0, 2), (3, 0)];
    let batch = matching::match_batch(&ctx, &refs, &pairs, 0.8).unwrap();
    assert_eq!(batch.len(), pairs.len());
    for (k, &(i, j)) in pairs.iter().enumerate() {
        let alone = matching::match_gpu(&ctx, &sets[i], &sets[j], 0.8).unwrap();
        let cpu = matching::filter_matches(&matching::nearest_cpu(&sets[i], &sets[j]), &matching::nearest_cpu(&sets[j], &sets[i]), 0.8);
        assert_eq!(batch[k], alone, "pair {k} ({i}, {j}) in a batch");
        assert_eq!(alone, cpu, "pair {k} ({i}, {j}) against the CPU");
        if i == 1 || j == 1 {
            assert!(batch[k].is_empty());
        } else {
            assert!(batch[k].len() > 10, "pair {k}: {} matches", batch[k].len());
        }
    }
    assert!(matching::match_batch(&ctx, &refs, &[], 0.8).unwrap().is_empty());
    let err = matching::match_batch(&ctx, &refs, &[(0, 5)], 0.8).unwrap_err().to_string();
    assert!(err.contains("pair (0, 5) of 5"), "{err}");
}
