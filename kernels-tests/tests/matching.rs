//! match_descriptors against its CPU reference: exact equality (distances
//! are integers on both paths), for sizes that are not multiples of the
//! 64-wide tile, empty sets, and ties (duplicated descriptors).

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
    for (k, &(na, nb)) in [(1usize, 1usize), (5, 0), (65, 130), (200, 63), (64, 64), (300, 257)].iter().enumerate() {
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
