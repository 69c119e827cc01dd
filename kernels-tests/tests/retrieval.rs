//! vlad_aggregate against its CPU reference (src/sfm/retrieval.rs).
//! Residual sums are exact integers on both paths; the square roots and
//! normalisation are f32 on the GPU, so the tolerance is 2e-6 absolute per
//! element of the unit-norm blocks. Also: sizes that are not multiples of
//! anything, empty words, one descriptor, and the whole retrieval chain
//! picking a planted near-duplicate image.

use im360::sfm::matching::{Descriptors, DESC_BYTES};
use im360::sfm::retrieval;
use kernels_tests::{ctx, rng};
use rand::Rng;

fn random(n: usize, seed: u64) -> Descriptors {
    let mut r = rng(seed);
    Descriptors { bytes: (0..n * DESC_BYTES).map(|_| r.random::<u8>()).collect() }
}

#[test]
fn vlad_aggregate_matches_cpu() {
    let ctx = ctx();
    for (k, &(n, words)) in [(1usize, 1usize), (37, 5), (1000, 64), (513, 3)].iter().enumerate() {
        let d = random(n, 100 + k as u64);
        let c = random(words, 200 + k as u64);
        let assign = retrieval::assign_gpu(&ctx, &d, &c).unwrap();
        let g = retrieval::vlad_gpu(&ctx, &d, &assign, &c).unwrap();
        let r = retrieval::vlad_cpu(&d, &assign, &c).unwrap();
        assert_eq!(g.len(), words * 128);
        let worst = g.iter().zip(&r).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 2e-6, "n={n} words={words}: worst {worst}");
        // Words nobody chose stay zero.
        for w in 0..words {
            if !assign.contains(&(w as u32)) {
                assert!(g[w * 128..(w + 1) * 128].iter().all(|&x| x == 0.0));
            }
        }
    }
    let c = random(4, 1);
    assert!(retrieval::vlad_gpu(&ctx, &random(3, 2), &[0, 1], &c).is_err());
}

#[test]
fn retrieval_ranks_a_near_duplicate_first() {
    let ctx = ctx();
    let sets: Vec<Descriptors> = (0..6).map(|i| random(300, 10 + i)).collect();
    // Image 6 is image 2 with small noise on every byte.
    let mut r = rng(5);
    let dup = Descriptors { bytes: sets[2].bytes.iter().map(|&b| b.saturating_add(r.random_range(0..4))).collect() };
    let mut all: Vec<&Descriptors> = sets.iter().collect();
    all.push(&dup);
    let vocab = retrieval::vocabulary(&ctx, &all, 16, 5, 0).unwrap();
    let global = retrieval::global_descriptors(&ctx, &all, &vocab).unwrap();
    let c = retrieval::candidates(&global, 1);
    assert!(c.iter().any(|&(i, j, _)| (i, j) == (2, 6)), "{c:?}");
    let top = c.iter().filter(|p| p.0 == 2 || p.1 == 2).map(|p| p.2).fold(f64::MIN, f64::max);
    assert!(top > 0.9, "duplicate similarity {top}");
    // Deterministic: the same seed gives the same vocabulary.
    assert_eq!(retrieval::vocabulary(&ctx, &all, 16, 5, 0).unwrap(), vocab);
}
