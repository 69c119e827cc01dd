//! Dense verification of many pairs at once. Every candidate pose of every
//! pair in a batch gets its first dense round in one batch of dispatches;
//! candidates whose first round explains far less than their pair's best
//! are stopped there (triage), and the rest are matched to the end in
//! lockstep, each round of all of them again in one batch. Queries are
//! independent and RANSAC is seeded per fit, so a pair's outcome does not
//! depend on the batch it was matched in.

use super::{agreeing, CandidateOutcome, MatcherOptions, PairResult};
use crate::gpu::GpuContext;
use crate::raster::Raster;
use crate::resample::lum_quads;
use crate::scene::camera::Pose;
use crate::sfm::dense::{self, DenseOptions, DensePair, Progress};
use anyhow::{bail, Result};
use glam::DVec3;

/// A pair whose candidate poses wait for dense matching.
pub(super) struct Pending<'a> {
    /// The result so far: sparse matches and geometry, no verdict yet.
    pub partial: PairResult,
    pub candidates: Vec<Pose>,
    /// The two panoramas at the dense working size.
    pub working: (&'a Raster, &'a Raster),
    /// Width of the feature images (dense matches are given in its pixels).
    pub width: u32,
    pub u1: &'a [DVec3],
    pub u2: &'a [DVec3],
}

/// The panoramas of a batch, each once, and each pair's two layers.
fn layers<'a>(pending: &[Pending<'a>]) -> (Vec<&'a Raster>, Vec<(u32, u32)>) {
    let mut panoramas: Vec<&Raster> = vec![];
    let mut layer = |r: &'a Raster| match panoramas.iter().position(|p| std::ptr::eq(*p, r)) {
        Some(k) => k as u32,
        None => {
            panoramas.push(r);
            panoramas.len() as u32 - 1
        }
    };
    let pairs = pending.iter().map(|p| (layer(p.working.0), layer(p.working.1))).collect();
    (panoramas, pairs)
}

/// A candidate after its first round: whether the round accepted it,
/// that round's support, and whether triage stopped it there.
struct First {
    accepted: bool,
    support: f64,
    stopped: bool,
}

impl First {
    /// Matched to the end: accepted by its first round and not stopped.
    fn goes_on(&self) -> bool {
        self.accepted && !self.stopped
    }
}

/// Every pending pair's verdict, in order: in batches whose panoramas fit
/// one texture on this GPU (a pair's verdict does not depend on its batch).
pub(super) fn dense_verify(ctx: &GpuContext, pending: Vec<Pending>, o: &MatcherOptions, d: &DenseOptions) -> Result<Vec<PairResult>> {
    let Some(&(first, _)) = pending.first().map(|p| &p.working) else { return Ok(vec![]) };
    let room = (lum_quads::max_images(ctx, first.width, first.height) as usize).max(2);
    let ends = batch_ends(&layers(&pending).1, room);
    let mut rest = pending.into_iter();
    let mut out = vec![];
    let mut start = 0;
    for end in ends {
        out.extend(verify_batch(ctx, (&mut rest).take(end - start).collect(), o, d)?);
        start = end;
    }
    Ok(out)
}

/// Where to cut a run of pairs (two panorama ids each) into consecutive
/// batches of at most `room` distinct panoramas (at least one pair each):
/// each batch's end.
fn batch_ends(pairs: &[(u32, u32)], room: usize) -> Vec<usize> {
    let mut ends = vec![];
    let mut seen: Vec<u32> = vec![];
    for (k, &(a, b)) in pairs.iter().enumerate() {
        let new = [a, b].iter().filter(|x| !seen.contains(x)).count() - (a == b && !seen.contains(&a)) as usize;
        if !seen.is_empty() && seen.len() + new > room {
            ends.push(k);
            seen.clear();
        }
        for x in [a, b] {
            if !seen.contains(&x) {
                seen.push(x);
            }
        }
    }
    if !pairs.is_empty() {
        ends.push(pairs.len());
    }
    ends
}

/// `dense_verify` of pairs whose panoramas fit one texture.
fn verify_batch(ctx: &GpuContext, pending: Vec<Pending>, o: &MatcherOptions, d: &DenseOptions) -> Result<Vec<PairResult>> {
    let Some(width) = pending.first().map(|p| p.width) else { return Ok(vec![]) };
    if pending.iter().any(|p| p.width != width) {
        bail!("dense matching: a batch of pairs mixes feature images of different widths");
    }
    let gpu_calls = || (crate::timing::counted("gpu.submits"), crate::timing::counted("gpu.readbacks"));
    let before = gpu_calls();
    let (panoramas, pair_layers) = layers(&pending);
    let w = dense::Working::new(ctx, &panoramas, d)?;
    let starts: Vec<(Pose, (u32, u32))> =
        pending.iter().zip(&pair_layers).flat_map(|(p, l)| p.candidates.iter().map(move |c| (*c, *l))).collect();
    let mut started = crate::timing::time("dense", || dense::start(&w, &starts, d))?.into_iter();
    let mut survivors = vec![];
    let firsts: Vec<Vec<First>> = pending
        .iter()
        .map(|p| {
            let (fs, goes_on) = triage((&mut started).take(p.candidates.len()).collect(), o, d);
            survivors.extend(goes_on);
            fs
        })
        .collect();
    let mut completed = crate::timing::time("dense", || dense::complete(&w, survivors, d, width))?.into_iter();
    // What the dense stage costs the host in round trips (a readback is a submit too).
    let after = gpu_calls();
    crate::timing::count("dense.submits", after.0 - before.0);
    crate::timing::count("dense.readbacks", after.1 - before.1);
    crate::timing::count("dense.pairs", pending.len() as u64);
    Ok(pending
        .into_iter()
        .zip(firsts)
        .map(|(p, fs)| {
            let dense: Vec<Option<DensePair>> = fs.iter().map(|f| if f.goes_on() { completed.next().flatten() } else { None }).collect();
            settle(p, &fs, dense, o)
        })
        .collect())
}

/// The first rounds of one pair's candidates, triaged: a candidate below
/// `triage_ratio` of the best first round is stopped there. The progress
/// of those that go on, in order.
fn triage(progress: Vec<Option<Progress>>, o: &MatcherOptions, d: &DenseOptions) -> (Vec<First>, Vec<Progress>) {
    let support: Vec<f64> = progress.iter().map(|p| p.as_ref().map_or(0.0, |p| p.support(d.threshold_deg, o.full_parallax_deg))).collect();
    let best = support.iter().copied().fold(0.0, f64::max);
    let mut goes_on = vec![];
    let firsts = progress
        .into_iter()
        .zip(support)
        .map(|(progress, support)| {
            let f = First { accepted: progress.is_some(), support, stopped: progress.is_some() && support < o.triage_ratio * best };
            if f.goes_on() {
                goes_on.extend(progress);
            }
            f
        })
        .collect();
    (firsts, goes_on)
}

/// A pair's verdict from its candidates' outcomes: the one that explains
/// the most of the images, counted by parallax, wins (the wrong planar
/// solution matches only the plane, a mirror pose only at low parallax).
fn settle(p: Pending, firsts: &[First], dense: Vec<Option<DensePair>>, o: &MatcherOptions) -> PairResult {
    let best_first = firsts.iter().map(|f| f.support).fold(0.0, f64::max);
    let th = o.ransac.threshold_deg;
    let outcomes = p
        .candidates
        .into_iter()
        .zip(firsts)
        .zip(dense)
        .map(|((start, f), dp)| {
            let sparse_inliers = agreeing(&start, p.u1, p.u2, th).iter().filter(|k| **k).count();
            let rotation_deg = start.rotation_angle_to(&Pose::IDENTITY).to_degrees();
            if f.stopped {
                log::debug!(
                    "candidate pose (rotation {rotation_deg:.1} deg): stopped after its first dense round (support {:.1}, the best's {best_first:.1})",
                    f.support
                );
                crate::timing::count("dense.candidates_stopped", 1);
                return CandidateOutcome { start, sparse_inliers, dense: None, dense_support: f.support, stopped: true, from_search: false };
            }
            log::debug!(
                "candidate pose (rotation {rotation_deg:.1} deg, t {:.2?}): {}",
                start.translation.to_array(),
                dp.as_ref().map_or("rejected by dense matching".to_string(), |d| format!("{} dense matches of {}", d.matches.len(), d.candidates))
            );
            let dense_support = dp.as_ref().map_or(0.0, |d| d.parallax_support(p.width, o.full_parallax_deg));
            if let Some(d) = &dp {
                log::debug!(
                    "candidate dense support {dense_support:.1} of {} matches (full at {} deg of parallax)",
                    d.matches.len(),
                    o.full_parallax_deg
                );
            }
            CandidateOutcome { start, sparse_inliers, dense: dp, dense_support, stopped: false, from_search: false }
        })
        .collect();
    let mut r = PairResult { candidates: outcomes, ..p.partial };
    let best = r
        .candidates
        .iter()
        .enumerate()
        .filter(|(_, c)| c.dense.is_some())
        .max_by(|(i, x), (j, y)| x.dense_support.total_cmp(&y.dense_support).then(j.cmp(i)));
    r.choose(best.map(|b| b.0), p.u1, p.u2, th);
    r
}

#[cfg(test)]
mod tests {
    use super::batch_ends;

    #[test]
    fn batches_hold_at_most_room_panoramas() {
        // Pairs of a chain 0-1-2-3-4 and a pair that repeats one.
        let pairs = [(0, 1), (1, 2), (2, 3), (0, 1), (3, 4), (4, 5)];
        assert_eq!(batch_ends(&pairs, 64), vec![6]);
        assert_eq!(batch_ends(&pairs, 3), vec![2, 3, 4, 6]);
        assert_eq!(batch_ends(&pairs, 2), vec![1, 2, 3, 4, 5, 6]);
        assert_eq!(batch_ends(&pairs, 4), vec![4, 6]);
        assert!(batch_ends(&[], 4).is_empty());
        // A batch takes at least one pair, whatever the room.
        assert_eq!(batch_ends(&[(0, 1), (2, 3)], 1), vec![1, 2]);
    }
}
