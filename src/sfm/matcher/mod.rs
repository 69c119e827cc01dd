//! Two-view matching of one pair, end to end: descriptor matches on the GPU
//! (`matching`), geometric verification by GPU RANSAC (`ransac`), then dense
//! matches along the verified epipolar geometry (`dense`).

mod batch;

use super::dense::{self, DenseOptions};
use super::features::Features;
use super::homography;
use super::matching::{self, Descriptors};
use super::ransac::{self, Backend, Problem, RansacOptions, TwoView};
use super::upright::{self, UprightOptions};
use crate::gpu::GpuContext;
use crate::raster::Raster;
use crate::scene::camera::{Erp, Pose};
use crate::scene::matches::PixelMatch;
use anyhow::Result;
use glam::DVec3;

#[derive(Clone, Debug)]
pub struct MatcherOptions {
    /// Lowe's ratio on descriptor distances.
    pub ratio: f32,
    pub ransac: RansacOptions,
    /// Dense matching after verification; `None` for sparse matches only.
    pub dense: Option<DenseOptions>,
    /// A pair is a pure rotation when one rotation explains more than this
    /// fraction of its sparse inliers (within the RANSAC threshold).
    pub pure_rotation_ratio: f64,
    /// Upright prior: a candidate relative pose may turn the vertical by at
    /// most this much, degrees (see `Pose::tilt`); `None` for captures that
    /// were not levelled.
    pub max_tilt_deg: Option<f64>,
    /// At most this many peaks of the upright scan become candidates. On
    /// the real ZInD pair the true yaw's peak ranks 8th on sparse support
    /// (20 inliers against 29 for mirror-image yaws), so 3 never offered it.
    pub upright_peaks: usize,
    /// A dense match counts fully towards its candidate only with at least
    /// this much parallax under it, degrees (less counts in proportion);
    /// 0 counts every match as one. On the ZInD pair the half-turn mirror
    /// pose has more dense matches than the truth (148 against 135) but at
    /// a median parallax of 6.5 degrees against 36: by parallax the truth
    /// wins, 125.6 to 105.3.
    pub full_parallax_deg: f64,
    /// A second try, with relaxed settings, for a levelled pair that failed
    /// (`ThinPairOptions`); `None` for none.
    pub thin: Option<ThinPairOptions>,
    /// Candidates whose first dense round explains less than this share of
    /// the best first round (by parallax support) are stopped there rather
    /// than matched to the end; 0: every candidate is matched to the end.
    pub triage_ratio: f64,
}

/// Relaxed settings for a levelled pair that failed verification.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThinPairOptions {
    /// Fewest sparse inliers of an upright peak (the first try asks for 10).
    pub scan_min_inliers: usize,
    /// Dense inlier threshold, degrees (the first try uses `DenseOptions::threshold_deg`).
    pub dense_threshold_deg: f64,
    /// The winner's dense support must be at least this multiple of every
    /// other candidate's.
    pub margin: f64,
}

impl Default for ThinPairOptions {
    fn default() -> Self {
        Self { scan_min_inliers: 8, dense_threshold_deg: 0.7, margin: 1.5 }
    }
}

impl Default for MatcherOptions {
    fn default() -> Self {
        Self {
            ratio: 0.8,
            ransac: RansacOptions::default(),
            dense: Some(DenseOptions::default()),
            pure_rotation_ratio: 0.9,
            max_tilt_deg: Some(45.0),
            upright_peaks: 8,
            full_parallax_deg: 10.0,
            thin: Some(ThinPairOptions::default()),
            // On `tiny` and `apartment` every stopped candidate was a loser
            // (outputs byte-identical to matching all to the end). Close
            // calls stay in: the real ZInD pair's half-turn mirror ends with
            // 0.84 of the truth's support.
            triage_ratio: 0.5,
        }
    }
}

/// What one pair produced.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct PairResult {
    /// Mutual, distinctive descriptor matches.
    pub sparse: Vec<PixelMatch>,
    /// The relative pose from the sparse matches, and which of them support it.
    pub geometry: Option<TwoView>,
    /// Dense matches that agree with `pose`.
    pub dense: Vec<PixelMatch>,
    /// The verified `b_from_a` (unit translation): re-estimated from the
    /// dense matches when dense matching is on, else the sparse one. `None`
    /// when the pair failed verification.
    pub pose: Option<Pose>,
    /// Dense matching found that the sparse pose was not supported.
    pub dense_rejected: bool,
    /// Which sparse matches agree with `pose` (within the RANSAC threshold):
    /// the verified sparse matches, which need not be RANSAC's inliers
    /// when dense matching chose another candidate.
    pub sparse_verified: Vec<bool>,
    /// The sparse inliers fit one homography: the pose from them alone is
    /// ambiguous, and dense matching chose between the candidates.
    pub planar: bool,
    /// One rotation explains most sparse inliers: the cameras turned without
    /// moving (or moved too little), so the translation direction is noise.
    /// The pair keeps its matches but gives the mapper no relative pose.
    pub pure_rotation: bool,
    /// Every candidate pose that went to dense matching, for `loops` to
    /// choose among with other pairs; empty without a dense pass.
    pub candidates: Vec<CandidateOutcome>,
    /// The candidate that `pose` and `dense` come from.
    pub chosen: Option<usize>,
    /// Verified by the second, relaxed try (`ThinPairOptions`).
    pub thin: bool,
    /// Candidates from a pose search were added (`search_candidates`).
    #[serde(default)]
    pub searched: bool,
    /// Verified with features on turned cube faces (`sfm::features::turned`).
    #[serde(default)]
    pub turned: bool,
}

/// One candidate relative pose of a pair and what it explains.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct CandidateOutcome {
    /// The candidate from the sparse stage (`b_from_a`, unit translation).
    pub start: Pose,
    /// Sparse matches it explains within the RANSAC threshold.
    pub sparse_inliers: usize,
    /// Its dense matches and re-estimated pose; `None` when dense matching rejected it.
    pub dense: Option<dense::DensePair>,
    /// Its dense matches weighted by parallax (`MatcherOptions::full_parallax_deg`);
    /// for a candidate `stopped` after its first round, that round's.
    pub dense_support: f64,
    /// Stopped after its first dense round, which explained far less than
    /// the best candidate's (`MatcherOptions::triage_ratio`).
    pub stopped: bool,
    /// From a pose search (`search_candidates`), not from sparse matches.
    #[serde(default)]
    pub from_search: bool,
}

impl CandidateOutcome {
    /// Evidence of the pair alone, for `loops`: dense matches when they
    /// accepted the pose, else half as much per sparse inlier (log scale).
    pub fn support(&self) -> f64 {
        match (&self.dense, self.stopped) {
            (Some(_), _) | (None, true) => (1.0 + self.dense_support).ln(),
            (None, false) => 0.5 * (1.0 + self.sparse_inliers as f64).ln(),
        }
    }
}

impl PairResult {
    /// Sparse inliers of the sparse geometry.
    pub fn sparse_inliers(&self) -> Vec<PixelMatch> {
        match &self.geometry {
            Some(g) => self.sparse.iter().zip(&g.inliers).filter(|(_, &k)| k).map(|(m, _)| *m).collect(),
            None => vec![],
        }
    }

    /// Make candidate `k` (or none) the pair's verdict. A candidate without
    /// dense matches gets its start pose and only its sparse matches;
    /// `dense::match_fixed` can add dense ones afterwards.
    pub fn choose(&mut self, k: Option<usize>, u1: &[DVec3], u2: &[DVec3], threshold_deg: f64) {
        self.chosen = k;
        let Some(c) = k.and_then(|k| self.candidates.get(k)) else {
            (self.pose, self.dense, self.dense_rejected) = (None, vec![], true);
            self.sparse_verified = vec![false; self.sparse.len()];
            return;
        };
        let pose = c.dense.as_ref().map_or(c.start, |d| d.pose);
        self.dense = c.dense.as_ref().map_or(vec![], |d| d.matches.clone());
        self.dense_rejected = false;
        self.set_pose(pose, u1, u2, threshold_deg);
    }

    /// Take `pose`; the verified sparse matches become those that agree with it.
    pub fn set_pose(&mut self, pose: Pose, u1: &[DVec3], u2: &[DVec3], threshold_deg: f64) {
        self.sparse_verified = agreeing(&pose, u1, u2, threshold_deg);
        self.pose = Some(pose);
    }

    /// Match candidate `k` to the end when triage stopped it after its
    /// first round (`MatcherOptions::triage_ratio`), so that a caller that
    /// chooses it (loops of pairs) gets what an untriaged run gives. `width`
    /// is the feature images' width.
    pub fn finish_stopped(
        &mut self,
        ctx: &GpuContext,
        k: usize,
        (wa, wb): (&Raster, &Raster),
        d: &DenseOptions,
        full_parallax_deg: f64,
        width: u32,
    ) -> Result<()> {
        let Some(c) = self.candidates.get_mut(k).filter(|c| c.stopped) else { return Ok(()) };
        let dp = crate::timing::time("dense", || dense::match_pair(ctx, wa, wb, &c.start, d, width))?;
        c.dense_support = dp.as_ref().map_or(0.0, |p| p.parallax_support(width, full_parallax_deg));
        (c.dense, c.stopped) = (dp, false);
        Ok(())
    }

    pub fn is_verified(&self) -> bool {
        self.pose.is_some()
    }

    /// Verified with a candidate from a pose search.
    pub fn verified_from_search(&self) -> bool {
        self.chosen.and_then(|k| self.candidates.get(k)).is_some_and(|c| c.from_search)
    }

    /// Verified sparse matches followed by the dense ones (empty for a pair that failed verification).
    pub fn verified(&self) -> Vec<PixelMatch> {
        if !self.is_verified() {
            return vec![];
        }
        let mut v: Vec<PixelMatch> = self.sparse.iter().zip(&self.sparse_verified).filter(|(_, &k)| k).map(|(m, _)| *m).collect();
        v.extend_from_slice(&self.dense);
        v
    }
}

/// Match one pair. `working` holds the two panoramas at the dense working
/// size when dense matching is on.
pub fn match_pair(
    ctx: &GpuContext,
    fa: &Features,
    fb: &Features,
    working: Option<(&Raster, &Raster)>,
    o: &MatcherOptions,
) -> Result<PairResult> {
    Ok(match_pairs(ctx, &[PairInput { fa, fb, working }], o)?.remove(0))
}

/// One pair of a batch: both panoramas' features, and their working
/// images when dense matching is on.
#[derive(Clone, Copy)]
pub struct PairInput<'a> {
    pub fa: &'a Features,
    pub fb: &'a Features,
    pub working: Option<(&'a Raster, &'a Raster)>,
}

/// Match a batch of pairs: every pair's descriptor searches in one
/// submission, RANSAC and the upright scan of each, then the dense rounds
/// of every pair's candidate poses together, each round of all of them in
/// one batch of dispatches (so that a large GPU gets work the size of the
/// batch, not of one candidate). Each pair's result is the one
/// `match_pair` gives it alone, bit for bit.
pub fn match_pairs(ctx: &GpuContext, pairs: &[PairInput], o: &MatcherOptions) -> Result<Vec<PairResult>> {
    let (sets, set_pairs) = descriptor_sets(pairs);
    let found = crate::timing::time("descriptor_matching", || matching::match_batch(ctx, &sets, &set_pairs, o.ratio))?;
    let mut stages: Vec<Option<Sparse>> =
        pairs.iter().zip(found).map(|(p, m)| sparse_stage(ctx, p.fa, p.fb, &m, o)).collect::<Result<_>>()?;
    let _verify = crate::timing::span("verification");
    let mut out: Vec<Option<PairResult>> = vec![None; pairs.len()];
    let mut pending = vec![];
    for (k, (p, st)) in pairs.iter().zip(stages.iter_mut()).enumerate() {
        let Some(Sparse { sparse, u1, u2, geometry }) = st else {
            out[k] = Some(PairResult::default());
            continue;
        };
        let pair = Pair { ctx, width: p.fa.width, u1, u2, working: p.working };
        match pair.plan(std::mem::take(sparse), geometry.take(), o, o.dense.as_ref())? {
            Plan::Done(r) => out[k] = Some(r),
            Plan::Dense(d) => pending.push((k, d)),
        }
    }
    if let Some(d) = &o.dense {
        let (slots, plans): (Vec<usize>, Vec<batch::Pending>) = pending.into_iter().unzip();
        for (k, r) in slots.into_iter().zip(batch::dense_verify(ctx, plans, o, d)?) {
            out[k] = Some(r);
        }
    }
    Ok(out.into_iter().map(|r| r.expect("every pair has a result")).collect())
}

/// A pair's sparse matches, their bearings, and the sparse geometry.
struct Sparse {
    sparse: Vec<PixelMatch>,
    u1: Vec<DVec3>,
    u2: Vec<DVec3>,
    geometry: Option<TwoView>,
}

/// The batch's descriptor sets, each once, and each pair's two indices.
fn descriptor_sets<'a>(pairs: &[PairInput<'a>]) -> (Vec<&'a Descriptors>, Vec<(usize, usize)>) {
    let mut sets: Vec<&Descriptors> = vec![];
    let mut index = |d: &'a Descriptors| match sets.iter().position(|s| std::ptr::eq(*s, d)) {
        Some(k) => k,
        None => {
            sets.push(d);
            sets.len() - 1
        }
    };
    let pairs = pairs.iter().map(|p| (index(&p.fa.descriptors), index(&p.fb.descriptors))).collect();
    (sets, pairs)
}

/// RANSAC and the upright scan of one pair's descriptor matches `m`;
/// `None` when either panorama has no features.
fn sparse_stage(ctx: &GpuContext, fa: &Features, fb: &Features, m: &[matching::Match], o: &MatcherOptions) -> Result<Option<Sparse>> {
    if fa.features.is_empty() || fb.features.is_empty() {
        return Ok(None);
    }
    let bearing = |f: &super::features::Feature| DVec3::new(f.bearing[0] as f64, f.bearing[1] as f64, f.bearing[2] as f64);
    let mut sparse = Vec::with_capacity(m.len());
    let (mut u1, mut u2) = (vec![], vec![]);
    for x in m {
        let (ka, kb) = (&fa.features[x.a as usize], &fb.features[x.b as usize]);
        sparse.push(PixelMatch { a: [ka.x, ka.y], b: [kb.x, kb.y], confidence: 1.0 - x.ratio });
        u1.push(bearing(ka));
        u2.push(bearing(kb));
    }
    let geometry = crate::timing::time("ransac", || ransac::estimate(Backend::Gpu(ctx), &Problem::new(u1.clone(), u2.clone()), &o.ransac))?;
    // Levelled panoramas: the three-parameter upright scan finds poses that
    // 8-point samples miss (few inliers) or get wrong (inliers on one door
    // frame); its peaks join the candidates, or stand in for RANSAC's.
    let peaks = match o.max_tilt_deg {
        Some(_) => crate::timing::time("upright_scan", || upright_peaks(&u1, &u2, o, UprightOptions::default().min_inliers)),
        None => vec![],
    };
    for p in &peaks {
        log::debug!("upright peak: yaw {:.1} deg, {} inliers, t {:.2?}", p.yaw_deg, p.num_inliers, p.pose.translation.to_array());
    }
    let geometry = match geometry {
        Some(mut g) => {
            g.alternatives.extend(peaks.iter().map(|p| p.pose));
            Some(g)
        }
        None => from_peaks(&peaks),
    };
    Ok(Some(Sparse { sparse, u1, u2, geometry }))
}

/// The least dense support (by parallax) on which the second try verifies
/// a candidate that is the only one dense matching accepted.
pub const LONE_MIN_SUPPORT: f64 = 150.0;

/// A second try, with relaxed settings (`MatcherOptions::thin`), for a
/// levelled pair whose first try (`match_pair`, giving `first`) failed: the
/// verified pair, or `None`. `width` is the feature images' width.
///
/// Thin pairs: a doorway that shows each camera a sliver of the other's
/// room. `office_w4`'s only link (pano_011-029) has 8 true sparse matches
/// of 44, so its true yaw peaks under the scan's usual 10 inliers, and its
/// true pose's dense matches fit within 0.7 degrees but not 0.5 (they crowd
/// the door frame). Relaxed for every pair, both settings offered wrong
/// candidates elsewhere, and on `tiny` they verified two rough pairs that
/// the first try had rightly left out (AUC@3 fell from 81.6 to 46.9), so
/// the caller tries only pairs that would join two otherwise separate
/// parts of the pair graph, and the winner must clearly beat the other
/// candidates.
pub fn second_try(
    ctx: &GpuContext,
    first: &PairResult,
    width: u32,
    working: Option<(&Raster, &Raster)>,
    o: &MatcherOptions,
) -> Result<Option<PairResult>> {
    let (Some(thin), Some(d), Some(_), true) = (&o.thin, &o.dense, working, o.max_tilt_deg.is_some()) else {
        return Ok(None);
    };
    if first.is_verified() || first.pure_rotation || first.sparse.is_empty() {
        return Ok(None);
    }
    let (u1, u2) = bearings(&first.sparse, &Erp::new(width, width / 2));
    let peaks = upright_peaks(&u1, &u2, o, thin.scan_min_inliers);
    if peaks.is_empty() {
        log::debug!("second try: no upright peak with {} inliers", thin.scan_min_inliers);
        return Ok(None);
    }
    log::debug!(
        "second try: {} upright peaks with at least {} inliers; dense threshold {} deg",
        peaks.len(),
        thin.scan_min_inliers,
        thin.dense_threshold_deg
    );
    let td = DenseOptions { threshold_deg: thin.dense_threshold_deg, ..*d };
    let pair = Pair { ctx, width, u1: &u1, u2: &u2, working };
    let mut t = pair.verify(first.sparse.clone(), from_peaks(&peaks), o, Some(&td))?;
    let Some(chosen) = t.chosen else { return Ok(None) };
    let best = t.candidates[chosen].dense_support;
    let runner_up = t.candidates.iter().enumerate().filter(|(k, _)| *k != chosen).map(|(_, c)| c.dense_support).fold(0.0, f64::max);
    // A margin over nothing is no margin: on the rendered homes of
    // docs/sfm.md every lone survivor the second try verified (five pairs,
    // with 69 to 114 of dense support) was 35 to 145 degrees off, while
    // office_w4's true doorway pose won by 2.0 times its runner-up. On
    // `tiny` at 256 pixels the lone survivors were right, with 199 to 383.
    if runner_up <= 0.0 && best < LONE_MIN_SUPPORT {
        log::debug!("second try: only one candidate pose survived dense matching, with {best:.1} of support (under {LONE_MIN_SUPPORT})");
        return Ok(None);
    }
    if best < thin.margin * runner_up {
        log::debug!("second try: the best dense support, {best:.1}, is not {}x the next, {runner_up:.1}", thin.margin);
        return Ok(None);
    }
    log::debug!("second try verified the pair: dense support {best:.1} against {runner_up:.1}");
    t.thin = true;
    Ok(Some(t))
}

/// Candidates for a levelled pair that failed, from a pose search
/// (`pose_search`) rather than from its RANSAC or upright scan: `first` with the
/// search's peaks, each matched densely, added to its candidates, and still
/// no verdict. A wide pair alone cannot tell the true pose from its mirror
/// image (`h3501`'s 3.85 m pair: the mirror 177 degrees off has 223 of
/// dense support, the true pose 113), so only loops of pairs may choose
/// one (`loops`), where it closes triangles with verified pairs. `None`
/// when the pair is verified, a pure rotation, not levelled or not matched
/// densely. `width` is the feature images' width.
pub fn search_candidates(
    ctx: &GpuContext,
    first: &PairResult,
    width: u32,
    (wa, wb): (&Raster, &Raster),
    o: &MatcherOptions,
    so: &super::pose_search::SearchOptions,
) -> Result<Option<PairResult>> {
    let (Some(d), Some(_)) = (&o.dense, o.max_tilt_deg) else { return Ok(None) };
    if first.is_verified() || first.pure_rotation {
        return Ok(None);
    }
    let (u1, u2) = bearings(&first.sparse, &Erp::new(width, width / 2));
    let mut peaks = super::pose_search::seeded_peaks(ctx, (wa, wb), &u1, &u2, d, so, o.full_parallax_deg)?;
    if peaks.is_empty() {
        log::debug!("pose search: no seeded hypothesis scored; the grid is searched");
        peaks = super::pose_search::search(ctx, wa, wb, d, so, o.full_parallax_deg)?;
    }
    if peaks.is_empty() {
        return Ok(None);
    }
    let partial = PairResult { candidates: vec![], chosen: None, ..first.clone() };
    let pending =
        batch::Pending { partial, candidates: peaks.iter().map(|p| p.pose).collect(), working: (wa, wb), width, u1: &u1, u2: &u2 };
    let searched = batch::dense_verify(ctx, vec![pending], o, d)?.remove(0);
    let mut r = first.clone();
    // Only what dense matching accepted (or stopped early) can be chosen.
    r.candidates.extend(
        searched.candidates.into_iter().filter(|c| c.dense.is_some() || c.stopped).map(|c| CandidateOutcome { from_search: true, ..c }),
    );
    log::debug!("pose search: {} peaks, {} accepted by dense matching", peaks.len(), r.candidates.iter().filter(|c| c.from_search).count());
    r.searched = true;
    Ok(Some(r))
}

/// The upright scan's peaks of at least `min_inliers` sparse inliers, with the matcher's threshold, seed and peak count.
fn upright_peaks(u1: &[DVec3], u2: &[DVec3], o: &MatcherOptions, min_inliers: usize) -> Vec<upright::UprightPose> {
    let uo = UprightOptions {
        threshold_deg: o.ransac.threshold_deg,
        seed: o.ransac.seed,
        max_peaks: o.upright_peaks,
        min_inliers,
        ..Default::default()
    };
    upright::estimate(u1, u2, &uo)
}

/// The sparse geometry the upright scan's peaks stand for, best first.
fn from_peaks(peaks: &[upright::UprightPose]) -> Option<TwoView> {
    peaks.first().map(|best| TwoView {
        e: crate::scene::camera::epipolar::essential(&best.pose),
        pose: best.pose,
        inliers: best.inliers.clone(),
        num_inliers: best.num_inliers,
        hypotheses: 0,
        alternatives: peaks[1..].iter().map(|p| p.pose).collect(),
    })
}

/// One pair's bearings and working images, for verification.
struct Pair<'a> {
    ctx: &'a GpuContext,
    /// Width of the feature images (dense matches are given in its pixels).
    width: u32,
    u1: &'a [DVec3],
    u2: &'a [DVec3],
    working: Option<(&'a Raster, &'a Raster)>,
}

impl<'a> Pair<'a> {
    /// Verify the sparse geometry's candidate poses (dense matching with
    /// `dense`, when on, chooses between them).
    fn verify(
        &self,
        sparse: Vec<PixelMatch>,
        geometry: Option<TwoView>,
        o: &MatcherOptions,
        dense: Option<&DenseOptions>,
    ) -> Result<PairResult> {
        match (self.plan(sparse, geometry, o, dense)?, dense) {
            (Plan::Dense(p), Some(d)) => Ok(batch::dense_verify(self.ctx, vec![p], o, d)?.remove(0)),
            (Plan::Done(r), _) => Ok(r),
            (Plan::Dense(_), None) => unreachable!("a plan needs dense matching only when it is on"),
        }
    }

    /// The sparse geometry's candidate poses, and whether dense matching
    /// (with `dense`, when on) is to choose between them.
    fn plan(
        &self,
        sparse: Vec<PixelMatch>,
        geometry: Option<TwoView>,
        o: &MatcherOptions,
        dense: Option<&DenseOptions>,
    ) -> Result<Plan<'a>> {
        let (u1, u2, working) = (self.u1, self.u2, self.working);
        let Some(g) = &geometry else {
            return Ok(Plan::Done(PairResult { sparse, geometry, ..Default::default() }));
        };
        let (i1, i2): (Vec<DVec3>, Vec<DVec3>) = u1.iter().zip(u2).zip(&g.inliers).filter(|(_, k)| **k).map(|((a, b), _)| (*a, *b)).unzip();
        let rotation_ratio = super::degenerate::rotation_ratio(&i1, &i2, o.ransac.threshold_deg);
        let pure_rotation = rotation_ratio > o.pure_rotation_ratio;
        if pure_rotation {
            log::debug!("pure rotation: one rotation explains {:.0}% of the inliers", 100.0 * rotation_ratio);
        }
        let mut alternatives = planar_alternatives(u1, u2, g, o.ransac.threshold_deg);
        let planar = !alternatives.is_empty();
        alternatives.extend(g.alternatives.iter().copied());
        let candidates: Vec<Pose> = std::iter::once(g.pose).chain(alternatives).collect();
        let candidates = match o.max_tilt_deg {
            Some(max) => {
                // Levelled panoramas: each candidate starts dense matching from
                // its upright twin, so the epipolar circles swept are the true
                // ones when the candidate's error was its tilt.
                let uo = UprightOptions { threshold_deg: o.ransac.threshold_deg, min_inliers: 8, ..Default::default() };
                let upright_starts: Vec<Pose> = upright_candidates(&candidates, max.to_radians())
                    .iter()
                    .map(|c| upright::fit_levelled(u1, u2, upright::yaw_of(&c.rotation), 5.0, &uo).map_or(*c, |f| f.0))
                    .collect();
                upright_candidates(&upright_starts, max.to_radians())
            }
            None => candidates,
        };
        if candidates.is_empty() {
            log::debug!("no candidate pose is upright within {:?} degrees", o.max_tilt_deg);
            return Ok(Plan::Done(PairResult { sparse, geometry, dense_rejected: true, planar, pure_rotation, ..Default::default() }));
        }
        // Epipolar circles need a translation: a pure rotation gets no dense pass.
        let (Some(_), Some(working), false) = (dense, working, pure_rotation) else {
            let sparse_verified = agreeing(&candidates[0], u1, u2, o.ransac.threshold_deg);
            let pose = Some(candidates[0]);
            return Ok(Plan::Done(PairResult { sparse, geometry, pose, sparse_verified, planar, pure_rotation, ..Default::default() }));
        };
        if log::log_enabled!(log::Level::Debug) {
            for start in &candidates {
                log_sparse_support(start, u1, u2, &i1, &i2, o.ransac.threshold_deg);
            }
        }
        let partial = PairResult { sparse, geometry, planar, pure_rotation, ..Default::default() };
        Ok(Plan::Dense(batch::Pending { partial, candidates, working, width: self.width, u1, u2 }))
    }
}

/// What a pair's verification needs next.
enum Plan<'a> {
    /// Nothing: the result.
    Done(PairResult),
    /// Dense matching of its candidate poses.
    Dense(batch::Pending<'a>),
}

/// The debug line of a candidate's sparse support.
fn log_sparse_support(start: &Pose, u1: &[DVec3], u2: &[DVec3], i1: &[DVec3], i2: &[DVec3], threshold_deg: f64) {
    let e = crate::scene::camera::epipolar::essential(start);
    let th2 = crate::scene::camera::epipolar::sin2_threshold(threshold_deg);
    let mut errs: Vec<f64> =
        u1.iter().zip(u2).map(|(a, b)| crate::scene::camera::epipolar::sin2_error(&e, *a, *b)).filter(|&x| x < th2).collect();
    errs.sort_by(|a, b| a.total_cmp(b));
    let msac: f64 = errs.iter().sum::<f64>() + (u1.len() - errs.len()) as f64 * th2;
    let ep1 = -(start.rotation.transpose() * start.translation).normalize();
    let ep2 = start.translation.normalize();
    let far = u1
        .iter()
        .zip(u2)
        .filter(|(a, b)| crate::scene::camera::epipolar::sin2_error(&e, **a, **b) < th2)
        .filter(|(a, b)| a.dot(ep1).abs() < 15f64.to_radians().cos() && b.dot(ep2).abs() < 15f64.to_radians().cos())
        .count();
    let front = super::essential::count_in_front(start, i1, i2);
    log::debug!(
        "candidate sparse support: {} inliers ({far} over 15 deg from the epipoles, {front} of the RANSAC inliers in front), median error {:.3} deg, MSAC {:.1} thresholds",
        errs.len(),
        errs.get(errs.len() / 2).map_or(0.0, |x| x.sqrt().asin().to_degrees()),
        msac / th2
    );
}

/// Which correspondences `pose` explains within `threshold_deg`.
fn agreeing(pose: &Pose, u1: &[DVec3], u2: &[DVec3], threshold_deg: f64) -> Vec<bool> {
    crate::scene::camera::epipolar::inliers(pose, u1, u2, crate::scene::camera::epipolar::sin2_threshold(threshold_deg))
}

/// The upright poses among `candidates`, duplicates (within 2 degrees)
/// dropped. A tilted candidate is dropped, not replaced by the upright
/// decomposition of its essential matrix: on `apartment` that twin of the
/// bath doorway's tilted pose was wrong as well (153 degrees off), and
/// dense matching accepted it.
fn upright_candidates(candidates: &[Pose], max_tilt: f64) -> Vec<Pose> {
    let mut out: Vec<Pose> = vec![];
    for c in candidates {
        let upright = c.tilt() <= max_tilt;
        log::debug!("candidate tilt {:.1} deg{}", c.tilt().to_degrees(), if upright { "" } else { ": dropped" });
        let differs = |q: &Pose| c.relative_pose_difference_deg(q) > 2.0;
        if upright && out.iter().all(differs) {
            out.push(*c);
        }
    }
    out
}

/// When the inliers of `g` fit one homography, the other poses it allows
/// (those more than 2 degrees from `g.pose`); empty otherwise.
fn planar_alternatives(u1: &[DVec3], u2: &[DVec3], g: &TwoView, threshold_deg: f64) -> Vec<Pose> {
    let (a, b): (Vec<DVec3>, Vec<DVec3>) = u1.iter().zip(u2).zip(&g.inliers).filter(|(_, k)| **k).map(|((a, b), _)| (*a, *b)).unzip();
    let Some(h) = homography::fit(&a, &b) else { return vec![] };
    let fit = a.iter().zip(&b).filter(|(x, y)| homography::transfer_error_deg(&h, **x, **y) < 2.0 * threshold_deg).count();
    log::debug!("planar test: {fit}/{} inliers fit one homography", a.len());
    if (fit as f64) < 0.8 * a.len() as f64 {
        return vec![];
    }
    homography::decompose(&h, &a).into_iter().filter(|p| p.relative_pose_difference_deg(&g.pose) > 2.0).collect()
}

/// Bearings of pixel matches in an ERP of `width`.
pub fn bearings(matches: &[PixelMatch], erp: &Erp) -> (Vec<DVec3>, Vec<DVec3>) {
    matches.iter().map(|m| (erp.pixel_to_bearing(m.a[0] as f64, m.a[1] as f64), erp.pixel_to_bearing(m.b[0] as f64, m.b[1] as f64))).unzip()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    #[test]
    fn tilted_and_repeated_candidates_are_dropped() {
        let upright = Pose::new(DMat3::from_rotation_y(1.8), DVec3::new(-0.7, 0.0, -0.7));
        let near_copy = Pose::new(DMat3::from_rotation_y(1.8 + 0.01), DVec3::new(-0.7, 0.0, -0.7));
        let tilted = Pose::new(DMat3::from_rotation_x(1.2) * DMat3::from_rotation_y(0.4), DVec3::X);
        let other = Pose::new(DMat3::from_rotation_y(1.34), DVec3::new(0.72, 0.0, 0.69));
        let kept = upright_candidates(&[upright, near_copy, tilted, other], 45f64.to_radians());
        assert_eq!(kept, vec![upright, other]);
        assert!(upright_candidates(&[tilted], 45f64.to_radians()).is_empty());
    }
}
