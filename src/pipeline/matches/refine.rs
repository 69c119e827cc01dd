//! After every pair is matched: candidates from a pose search for the
//! failed pairs that could close a triangle, poses re-chosen so that
//! triangles of pairs close, and a second try for the failed pairs that
//! would join two parts of the pair graph.

use super::pairs::Pair;
use super::stem;
use crate::gpu::GpuContext;
use crate::raster::Raster;
use crate::scene::camera::Erp;
use crate::scene::capture::Capture;
use crate::sfm::dense::DenseOptions;
use crate::sfm::features::Features;
use crate::sfm::matcher::{self, MatcherOptions, PairResult};
use crate::sfm::pair_cache::PairCache;
use crate::sfm::upright::{self, UprightOptions};
use anyhow::Result;

/// Re-choose the pairs' poses so that triangles of pairs close (see
/// `crate::sfm::loops`); a pair that takes a pose dense matching had
/// rejected gets the dense matches that agree with it.
pub(super) fn close_loops(
    ctx: &GpuContext,
    cap: &Capture,
    results: &mut [Pair],
    working: &[Option<Raster>],
    d: &DenseOptions,
    opts: &MatcherOptions,
    size: (u32, u32),
) -> Result<()> {
    use crate::sfm::loops::{self, Candidate, LoopOptions, PairChoice};
    let mut choices: Vec<PairChoice> = results
        .iter()
        .map(|(i, j, r)| PairChoice {
            a: *i,
            b: *j,
            // A pure rotation has no translation to close a triangle with.
            candidates: if r.pure_rotation {
                vec![]
            } else {
                r.candidates
                    .iter()
                    .map(|c| Candidate { pose: c.dense.as_ref().map_or(c.start, |x| x.pose), support: c.support() })
                    .collect()
            },
            chosen: r.chosen,
        })
        .collect();
    if loops::choose(&mut choices, &LoopOptions::default()) == 0 {
        return Ok(());
    }
    let erp = Erp::new(size.0, size.1);
    for ((i, j, r), c) in results.iter_mut().zip(&choices) {
        if c.chosen == r.chosen {
            continue;
        }
        let (u1, u2) = matcher::bearings(&r.sparse, &erp);
        let was = r.pose;
        if let (Some(k), Some(w)) = (c.chosen, working_pair(working, *i, *j)) {
            r.finish_stopped(ctx, k, w, d, opts.full_parallax_deg, size.0)?;
        }
        r.choose(c.chosen, &u1, &u2, opts.ransac.threshold_deg);
        match (r.pose, &working[*i], &working[*j]) {
            (Some(p), Some(wa), Some(wb)) => {
                if r.candidates[c.chosen.unwrap_or(0)].dense.is_none() {
                    // The sparse start pose is rough: refine it on what agrees with it.
                    r.dense = crate::sfm::dense::match_fixed(ctx, wa, wb, &p, d, size.0)?.matches;
                    let (mut b1, mut b2) = matcher::bearings(&r.dense, &erp);
                    b1.extend(u1.iter().zip(&r.sparse_verified).filter(|(_, k)| **k).map(|(u, _)| *u));
                    b2.extend(u2.iter().zip(&r.sparse_verified).filter(|(_, k)| **k).map(|(u, _)| *u));
                    let refined = match d.levelled {
                        true => {
                            let uo = UprightOptions { threshold_deg: opts.ransac.threshold_deg, min_inliers: 5, ..Default::default() };
                            upright::fit_levelled(&b1, &b2, upright::yaw_of(&p.rotation), 5.0, &uo).map_or(p, |f| f.0)
                        }
                        false => crate::sfm::relative_pose::refine(&p, &b1, &b2, opts.ransac.threshold_deg),
                    };
                    r.set_pose(refined, &u1, &u2, opts.ransac.threshold_deg);
                }
                log::info!(
                    "{} - {}: {} the pose that closes its triangles of pairs ({} sparse and {} dense matches agree)",
                    cap.names[*i],
                    cap.names[*j],
                    if was.is_some() { "takes" } else { "is verified by" },
                    r.sparse_verified.iter().filter(|k| **k).count(),
                    r.dense.len()
                );
            }
            _ => log::warn!("{} - {}: no candidate pose closes its triangles of pairs; the pair is not used", cap.names[*i], cap.names[*j]),
        }
    }
    Ok(())
}

/// The two images' dense working panoramas, when dense matching is on.
pub(super) fn working_pair(working: &[Option<Raster>], i: usize, j: usize) -> Option<(&Raster, &Raster)> {
    working[i].as_ref().zip(working[j].as_ref())
}

/// What a frame's further tries at its failed pairs read: the capture,
/// the working panoramas, the matcher's options, the pair cache with the
/// images' identities in it, and the feature images' width.
#[derive(Clone, Copy)]
pub(super) struct Retry<'a> {
    pub cap: &'a Capture,
    pub working: &'a [Option<Raster>],
    pub opts: &'a MatcherOptions,
    pub cache: &'a PairCache,
    pub identities: &'a [String],
    pub width: u32,
}

/// Candidates from a pose search (`matcher::search_candidates`) for each
/// failed pair that could close a triangle: one with a third image that
/// both of its images were verified with (two searched pairs with six
/// peaks each would close a triangle by chance).
/// The loops of pairs that follow choose among them. Results are cached
/// beside the first tries'.
pub(super) fn search_failed(ctx: &crate::pipeline::Context, frame: Retry, results: &mut [Pair]) -> Result<usize> {
    let Retry { cap, working, opts, cache, identities, width } = frame;
    if opts.dense.is_none() || opts.max_tilt_deg.is_none() {
        return Ok(0);
    }
    let g = ctx.gpu()?;
    let status: std::collections::BTreeMap<(usize, usize), bool> =
        results.iter().map(|(i, j, r)| ((*i.min(j), *i.max(j)), r.is_verified())).collect();
    let pair = |a: usize, b: usize| status.get(&(a.min(b), a.max(b))).copied();
    let closes = |i: usize, j: usize| {
        (0..cap.names.len()).filter(|&k| k != i && k != j).any(|k| pair(i, k) == Some(true) && pair(j, k) == Some(true))
    };
    let so = crate::sfm::pose_search::SearchOptions::default();
    // The entry's name carries the search's settings, which the cache's key does not.
    let what = format!("pose-search-{:016x}", crate::digest::fnv1a(format!("{so:?}").as_bytes()));
    let todo: Vec<usize> = (0..results.len())
        .filter(|&k| {
            let (i, j, r) = &results[k];
            working_pair(working, *i, *j).is_some() && !r.is_verified() && !r.pure_rotation && closes(*i, *j)
        })
        .collect();
    let bar = ctx.bar(todo.len(), "pose search [{bar:30}] {pos}/{len} {msg}");
    let mut searched = 0;
    for k in todo {
        let (i, j, r) = &mut results[k];
        let (i, j) = (*i, *j);
        let w = working_pair(working, i, j).expect("the pairs to search have working panoramas");
        bar.set_message(format!("{} {}", cap.names[i], cap.names[j]));
        let found = cached(cache, cap, identities, (i, j), &what, || {
            Ok(matcher::search_candidates(g, r, width, w, opts, &so)?.unwrap_or_else(|| r.clone()))
        })?;
        searched += found.searched as usize;
        *r = found;
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(searched)
}

/// A third try for each failed pair, with the upright features of cube
/// faces turned into line with each other (`sfm::features::turned`):
/// image `i`'s unturned set against whichever of `j`'s turned sets shares
/// the most descriptor matches with it, then the whole of matching as on
/// the first try. `turned[k]` is image `k`'s sets in this frame. Only
/// pairs inside one part of the verified pairs' graph are tried, where
/// loops of pairs can check them: on the rendered homes every link between
/// parts that it verified was wrong (7 to 92 degrees off). A pair it
/// verifies takes that result. Results are cached beside the first tries'
/// (a failed try too). A pair it verifies keeps no candidates from a pose
/// search. Returns how many pairs it verified.
pub(super) fn turned_tries(ctx: &GpuContext, frame: Retry, turned: &[Vec<Features>], results: &mut [Pair]) -> Result<usize> {
    let Retry { cap, working, opts, cache, identities, .. } = frame;
    let label = part_labels(cap.names.len(), results);
    let todo: Vec<usize> = (0..results.len())
        .filter(|&k| {
            let (i, j, r) = &results[k];
            !r.is_verified() && !r.pure_rotation && label[*i] == label[*j] && !turned[*i].is_empty() && !turned[*j].is_empty()
        })
        .collect();
    let mut verified = 0;
    for k in todo {
        let (i, j) = (results[k].0, results[k].1);
        let what = format!("turned-views-{}", crate::sfm::features::turned::TURNS);
        let r = cached(cache, cap, identities, (i, j), &what, || {
            let (fa, sets) = (&turned[i][0], &turned[j]);
            // One upload of each set and one round trip for all the turns.
            let descriptors: Vec<_> = std::iter::once(&fa.descriptors).chain(sets.iter().map(|f| &f.descriptors)).collect();
            let turns: Vec<(usize, usize)> = (1..descriptors.len()).map(|t| (0, t)).collect();
            let mut best = (0, 0);
            for (t, m) in crate::sfm::matching::match_batch(ctx, &descriptors, &turns, opts.ratio)?.iter().enumerate() {
                if m.len() > best.1 {
                    best = (t, m.len());
                }
            }
            let input = matcher::PairInput { fa, fb: &sets[best.0], working: working_pair(working, i, j) };
            let mut r = matcher::match_pairs(ctx, &[input], opts)?.remove(0);
            r.turned = r.is_verified();
            log::debug!("turned views: {} {} turn {} ({} descriptor matches)", cap.names[i], cap.names[j], best.0, best.1);
            Ok(r)
        })?;
        if r.is_verified() {
            log::info!(
                "{} - {}: verified with turned cube faces ({} sparse inliers, {} dense matches)",
                cap.names[i],
                cap.names[j],
                r.sparse_verified.iter().filter(|v| **v).count(),
                r.dense.len()
            );
            results[k].2 = r;
            verified += 1;
        }
    }
    Ok(verified)
}

/// Each image's part of the graph of verified pairs (a pure rotation joins none).
pub(super) fn part_labels(images: usize, results: &[Pair]) -> Vec<usize> {
    let edges = results.iter().filter(|(_, _, r)| r.is_verified() && !r.pure_rotation).map(|(i, j, _)| (*i, *j));
    let mut label = vec![0; images];
    for (c, members) in crate::sfm::mapper::components_of(images, edges).iter().enumerate() {
        for &m in members {
            label[m] = c;
        }
    }
    label
}

/// Pair `(i, j)`'s entry `what` in the cache beside its first try
/// (`a--b--what`), or `make`'s result, stored there.
fn cached(
    cache: &PairCache,
    cap: &Capture,
    identities: &[String],
    (i, j): (usize, usize),
    what: &str,
    make: impl FnOnce() -> Result<PairResult>,
) -> Result<PairResult> {
    let (sa, name_b) = (stem(cap, i), format!("{}--{what}", stem(cap, j)));
    let ids = [identities[i].clone(), identities[j].clone()];
    if let Some(r) = cache.get(&sa, &name_b, &ids) {
        return Ok(r);
    }
    log::debug!("{what}: pair {} {}", cap.names[i], cap.names[j]);
    let r = make()?;
    cache.put(&sa, &name_b, &ids, &r)?;
    Ok(r)
}

/// The second try (`matcher::second_try`) for each failed pair whose images
/// lie in different components of the verified pairs' graph, in pair order;
/// a pair it verifies joins them before the next pair is judged. Results
/// are cached beside the first tries' (a failed second try too).
pub(super) fn second_tries(ctx: &GpuContext, frame: Retry, results: &mut [Pair]) -> Result<()> {
    let Retry { cap, working, opts, cache, identities, width } = frame;
    if opts.thin.is_none() || opts.dense.is_none() {
        return Ok(());
    }
    let component = |results: &[Pair]| part_labels(cap.names.len(), results);
    let mut label = component(results);
    for k in 0..results.len() {
        let (i, j) = (results[k].0, results[k].1);
        let r = &results[k].2;
        if r.is_verified() || r.pure_rotation || label[i] == label[j] {
            continue;
        }
        let second = cached(cache, cap, identities, (i, j), "second-try", || {
            Ok(matcher::second_try(ctx, r, width, working_pair(working, i, j), opts)?.unwrap_or_default())
        })?;
        if second.is_verified() {
            log::info!(
                "{} - {}: verified on a second try (thin pair; {} dense matches); it joins two parts of the pair graph",
                cap.names[i],
                cap.names[j],
                second.dense.len()
            );
            results[k].2 = second;
            label = component(results);
        }
    }
    Ok(())
}
