//! After every pair is matched: poses re-chosen so that triangles of
//! pairs close, and a second try for the failed pairs that would join two
//! parts of the pair graph.

use super::pairs::Pair;
use super::stem;
use crate::gpu::GpuContext;
use crate::raster::Raster;
use crate::scene::camera::Erp;
use crate::scene::capture::Capture;
use crate::sfm::dense::DenseOptions;
use crate::sfm::matcher::{self, MatcherOptions};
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

/// The second try (`matcher::second_try`) for each failed pair whose images
/// lie in different components of the verified pairs' graph, in pair order;
/// a pair it verifies joins them before the next pair is judged. Results
/// are cached beside the first tries' (a failed second try too).
#[allow(clippy::too_many_arguments)]
pub(super) fn second_tries(
    ctx: &GpuContext,
    cap: &Capture,
    results: &mut [Pair],
    working: &[Option<Raster>],
    opts: &MatcherOptions,
    cache: &PairCache,
    identities: &[String],
    width: u32,
) -> Result<()> {
    if opts.thin.is_none() || opts.dense.is_none() {
        return Ok(());
    }
    let component = |results: &[Pair]| {
        let edges = results.iter().filter(|(_, _, r)| r.is_verified() && !r.pure_rotation).map(|(i, j, _)| (*i, *j));
        let mut label = vec![0; cap.names.len()];
        for (c, members) in crate::sfm::mapper::components_of(cap.names.len(), edges).iter().enumerate() {
            for &m in members {
                label[m] = c;
            }
        }
        label
    };
    let mut label = component(results);
    for k in 0..results.len() {
        let (i, j) = (results[k].0, results[k].1);
        let r = &results[k].2;
        if r.is_verified() || r.pure_rotation || label[i] == label[j] {
            continue;
        }
        let (sa, sb) = (stem(cap, i), stem(cap, j));
        let name_b = format!("{sb}--second-try");
        let ids = [identities[i].clone(), identities[j].clone()];
        let second = match cache.get(&sa, &name_b, &ids) {
            Some(s) => s,
            None => {
                log::debug!("second try: pair {} {}", cap.names[i], cap.names[j]);
                let s = matcher::second_try(ctx, r, width, working_pair(working, i, j), opts)?.unwrap_or_default();
                cache.put(&sa, &name_b, &ids, &s)?;
                s
            }
        };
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
