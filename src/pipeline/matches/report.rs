//! `match_report.json`: counts, the sub-stages' times, and (when the
//! capture has ground truth) every pair's matches and poses scored.

use super::files::PoseRecord;
use super::level::LevelReport;
use super::pairs::Pair;
use super::{stem, Options};
use crate::eval::matches::{covisibility, quartiles, MatchScore, PairTruth};
use crate::scene::camera::Erp;
use crate::scene::capture::{gt::GroundTruth, Capture};
use crate::scene::matches::PairMatches;
use crate::sfm::pairs::{self, Shard};
use crate::sfm::tracks::TrackStats;
use crate::timing::Table;
use anyhow::Result;
use serde::Serialize;
use std::collections::BTreeSet;
use std::fmt;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// `--pairs auto`'s recall and precision, against ground truth.
    pub retrieval: Option<RetrievalScores>,
    pub images: usize,
    pub features_per_image: Vec<usize>,
    /// Images without a feature: left out of matching.
    pub featureless: Vec<String>,
    /// What was taken from the caches rather than computed.
    pub reused: Reused,
    pub pairs: usize,
    pub verified_pairs: usize,
    pub verified_on_second_try: usize,
    /// Pairs verified with a pose search's candidate (chosen by loops of pairs).
    pub verified_from_search: usize,
    /// Pairs verified with turned cube faces (`--turned-views`).
    pub verified_with_turned_views: usize,
    pub matched_pairs: usize,
    pub tracks: usize,
    pub mean_track_length: f64,
    pub track_conflicts: usize,
    pub seconds: f64,
    /// Sub-stages by wall time; nested ones overlap (`dense` holds `dense.round_0`).
    pub timings: Table,
    pub gt: Option<TruthScores>,
    /// Each panorama's tilt, from a matching without the upright prior
    /// (none under `--no-level`, `--no-upright`, `--no-dense`, or imported matches).
    pub levelling: Option<LevelReport>,
    #[serde(skip)]
    pub output: PathBuf,
}

/// What a run took from `feature_cache/` and `pair_cache/` (an earlier
/// run's, a stopped run's, or shards').
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Reused {
    /// Images whose features were in the cache.
    pub features: usize,
    /// Pairs whose matching was in the cache.
    pub pairs: usize,
}

/// A shard's pairs, matched into the pair cache.
#[derive(Clone, Debug, Serialize)]
pub struct ShardReport {
    pub shard: Shard,
    pub matched: usize,
    /// Pairs of the whole run.
    pub pairs: usize,
    /// Of `matched`, those that were in the cache already.
    pub reused: usize,
    pub cache: PathBuf,
    pub seconds: f64,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct RetrievalScores {
    pub candidates: usize,
    pub verified: usize,
    /// Against the capture's own pairs.txt (the paper's protocol), when it has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub protocol_pairs: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub protocol_recall_candidates: Option<Option<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub protocol_recall_verified: Option<Option<f64>>,
    /// Against true covisibility (depth maps: at least 5% of one image's
    /// points seen by the other), when every image has a depth map.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub covisible_pairs: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub covisible_recall_candidates: Option<Option<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub covisible_recall_verified: Option<Option<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub precision_candidates: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub precision_verified: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct TruthScores {
    pub sparse: Summary,
    pub ransac_inliers: Summary,
    pub dense: Summary,
    pub imported: Summary,
    pub per_pair: Vec<PairRow>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Distribution {
    pub min: f64,
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    pub max: f64,
}

/// Matches of a kind over the pairs, against ground truth.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub pairs: usize,
    pub raw: usize,
    pub consistent: usize,
    pub inlier_ratio: f64,
    pub true_matches: Option<usize>,
    pub per_pair_raw: Distribution,
    pub per_pair_consistent: Distribution,
    pub per_pair_inlier_ratio: Distribution,
    #[serde(skip)]
    scores: Vec<MatchScore>,
}

#[derive(Clone, Debug, Serialize)]
#[serde(untagged)]
pub enum PairRow {
    Matched(Box<MatchedPair>),
    Imported { a: String, b: String, imported: MatchScore },
}

/// One matched pair against ground truth.
#[derive(Clone, Debug, Serialize)]
pub struct MatchedPair {
    pub a: String,
    pub b: String,
    pub sparse: MatchScore,
    pub verified: bool,
    pub dense_rejected: bool,
    pub planar: bool,
    pub pure_rotation: bool,
    pub second_try: bool,
    /// Verified with a pose search's candidate.
    pub pose_search: bool,
    /// Verified with turned cube faces (`--turned-views`).
    pub turned_views: bool,
    pub ransac_inliers: MatchScore,
    pub dense: MatchScore,
    pub sparse_pose_error_deg: Option<f64>,
    pub pose_error_deg: Option<f64>,
    pub rotation_error_deg: Option<f64>,
    pub baseline_m: f64,
    pub sparse_pose: Option<PoseRecord>,
    pub pose: Option<PoseRecord>,
    pub gt_pose: PoseRecord,
    /// Every candidate pose dense matching saw, against the truth: what
    /// loops of pairs chose among.
    pub candidates: Vec<CandidateRow>,
}

/// One candidate of a pair against ground truth.
#[derive(Clone, Debug, Serialize)]
pub struct CandidateRow {
    /// Its pose after dense matching, else its start pose.
    pub pose_error_deg: f64,
    /// Loops of pairs' evidence of the pair alone (`CandidateOutcome::support`).
    pub support: f64,
    pub dense_support: f64,
    pub sparse_inliers: usize,
    pub dense_accepted: bool,
    pub stopped: bool,
    pub from_search: bool,
    pub chosen: bool,
}

/// Ground truth of the capture's pairs: gt.json, and depth/ for true-match counts.
pub struct Truth {
    gt: GroundTruth,
    depth: Vec<Option<Vec<f32>>>,
}

impl Truth {
    pub(super) fn load(cap: &Capture, size: (u32, u32)) -> Result<Option<Self>> {
        let p = cap.root.join("gt.json");
        if !p.is_file() {
            return Ok(None);
        }
        let gt = GroundTruth::load(&p)?;
        let mut depth = vec![];
        for k in 0..cap.names.len() {
            let d = cap.root.join("depth").join(format!("{}.exr", stem(cap, k)));
            depth.push(if d.is_file() {
                let (w, h, v) = crate::export::exr::read_channel(&d, "Z")?;
                ((w, h) == size).then_some(v)
            } else {
                None
            });
        }
        Ok(Some(Self { gt, depth }))
    }

    fn pose(&self, cap: &Capture, k: usize) -> Option<crate::scene::camera::Pose> {
        self.gt.images.iter().chain(&self.gt.test).find(|g| g.name == cap.names[k]).map(|g| g.pose())
    }

    fn pair<'a>(&'a self, cap: &Capture, i: usize, j: usize, size: (u32, u32)) -> Option<PairTruth<'a>> {
        Some(PairTruth { erp: Erp::new(size.0, size.1), a: self.pose(cap, i)?, b: self.pose(cap, j)?, depth_a: self.depth[i].as_deref() })
    }
}

/// What the report is made from.
pub(super) struct Inputs<'a> {
    pub cap: &'a Capture,
    pub o: &'a Options,
    pub size: (u32, u32),
    /// The pairs matched (retrieval's, under `--pairs auto`).
    pub pairs: &'a [(usize, usize)],
    /// Empty when the matches were imported.
    pub results: &'a [Pair],
    pub verified: &'a [PairMatches],
    pub truth: Option<&'a Truth>,
    pub levelling: Option<LevelReport>,
}

impl Report {
    pub(super) fn new(
        x: &Inputs,
        features_per_image: Vec<usize>,
        reused: Reused,
        stats: &TrackStats,
        seconds: f64,
        timings: Table,
        out: &Path,
    ) -> Result<Self> {
        let retrieval = match x.truth {
            Some(tr) if x.o.auto_pairs() => Some(retrieval_scores(x, tr)?),
            _ => None,
        };
        Ok(Report {
            retrieval,
            images: x.cap.names.len(),
            featureless: features_per_image.iter().zip(&x.cap.names).filter(|(n, _)| **n == 0).map(|(_, name)| name.clone()).collect(),
            features_per_image,
            reused,
            pairs: x.pairs.len(),
            verified_pairs: x.results.iter().filter(|(_, _, r)| r.is_verified()).count(),
            verified_on_second_try: x.results.iter().filter(|(_, _, r)| r.thin).count(),
            verified_from_search: x.results.iter().filter(|(_, _, r)| r.verified_from_search()).count(),
            verified_with_turned_views: x.results.iter().filter(|(_, _, r)| r.turned && r.is_verified()).count(),
            matched_pairs: x.verified.len(),
            tracks: stats.tracks,
            mean_track_length: stats.mean_length,
            track_conflicts: stats.conflicts,
            seconds,
            timings,
            gt: x.truth.map(|tr| truth_scores(x, tr)),
            levelling: x.levelling.clone(),
            output: out.to_path_buf(),
        })
    }
}

/// Per pair and in distribution, against ground truth.
fn truth_scores(x: &Inputs, tr: &Truth) -> TruthScores {
    let (cap, size) = (x.cap, x.size);
    let mut per_pair = vec![];
    let (mut sparse, mut inliers, mut dense, mut imported) = (vec![], vec![], vec![], vec![]);
    for (i, j, r) in x.results {
        let Some(pt) = tr.pair(cap, *i, *j, size) else { continue };
        let row = MatchedPair {
            a: cap.names[*i].clone(),
            b: cap.names[*j].clone(),
            sparse: pt.score(&r.sparse),
            verified: r.is_verified(),
            dense_rejected: r.dense_rejected,
            planar: r.planar,
            pure_rotation: r.pure_rotation,
            second_try: r.thin,
            pose_search: r.verified_from_search(),
            turned_views: r.turned && r.is_verified(),
            ransac_inliers: pt.score(&r.sparse_inliers()),
            dense: pt.score(&r.dense),
            sparse_pose_error_deg: r.geometry.as_ref().map(|g| pt.pose_error_deg(&g.pose)),
            pose_error_deg: r.pose.as_ref().map(|p| pt.pose_error_deg(p)),
            rotation_error_deg: r.pose.as_ref().map(|p| pt.b.compose(&pt.a.inverse()).rotation_angle_to(p).to_degrees()),
            baseline_m: (pt.a.center() - pt.b.center()).length(),
            sparse_pose: r.geometry.as_ref().map(|g| (&g.pose).into()),
            pose: r.pose.as_ref().map(PoseRecord::from),
            gt_pose: (&pt.b.compose(&pt.a.inverse())).into(),
            candidates: r
                .candidates
                .iter()
                .enumerate()
                .map(|(k, c)| CandidateRow {
                    pose_error_deg: pt.pose_error_deg(&c.dense.as_ref().map_or(c.start, |d| d.pose)),
                    support: c.support(),
                    dense_support: c.dense_support,
                    sparse_inliers: c.sparse_inliers,
                    dense_accepted: c.dense.is_some(),
                    stopped: c.stopped,
                    from_search: c.from_search,
                    chosen: r.chosen == Some(k),
                })
                .collect(),
        };
        sparse.push(row.sparse);
        if r.geometry.is_some() {
            inliers.push(row.ransac_inliers);
        }
        if r.is_verified() && !x.o.no_dense {
            dense.push(row.dense);
        }
        per_pair.push(PairRow::Matched(Box::new(row)));
    }
    if x.o.matches.is_some() {
        for p in x.verified {
            if let Some(pt) = tr.pair(cap, p.a, p.b, size) {
                let sc = pt.score(&p.matches);
                per_pair.push(PairRow::Imported { a: cap.names[p.a].clone(), b: cap.names[p.b].clone(), imported: sc });
                imported.push(sc);
            }
        }
    }
    TruthScores { sparse: summary(sparse), ransac_inliers: summary(inliers), dense: summary(dense), imported: summary(imported), per_pair }
}

fn distribution(scores: &[MatchScore], f: impl Fn(&MatchScore) -> f64) -> Distribution {
    let q = quartiles(&scores.iter().map(f).collect::<Vec<_>>());
    Distribution { min: q[0], q1: q[1], median: q[2], q3: q[3], max: q[4] }
}

fn summary(scores: Vec<MatchScore>) -> Summary {
    let raw: usize = scores.iter().map(|s| s.raw).sum();
    let consistent: usize = scores.iter().map(|s| s.consistent).sum();
    Summary {
        pairs: scores.len(),
        raw,
        consistent,
        inlier_ratio: if raw > 0 { consistent as f64 / raw as f64 } else { 0.0 },
        true_matches: scores.iter().map(|s| s.true_matches).sum(),
        per_pair_raw: distribution(&scores, |s| s.raw as f64),
        per_pair_consistent: distribution(&scores, |s| s.consistent as f64),
        per_pair_inlier_ratio: distribution(&scores, |s| s.inlier_ratio),
        scores,
    }
}

type PairSet = BTreeSet<(usize, usize)>;

fn recall(truth: &PairSet, got: &PairSet) -> Option<f64> {
    (!truth.is_empty()).then(|| truth.intersection(got).count() as f64 / truth.len() as f64)
}

/// Recall and precision of `--pairs auto`: against the paper's protocol
/// (CAPTURE/pairs.txt, when present) and against ground-truth covisibility.
fn retrieval_scores(x: &Inputs, tr: &Truth) -> Result<RetrievalScores> {
    let cap = x.cap;
    let cand: PairSet = x.pairs.iter().map(|&(i, j)| (i.min(j), i.max(j))).collect();
    let ver: PairSet = x.verified.iter().map(|p| (p.a.min(p.b), p.a.max(p.b))).collect();
    let mut out = RetrievalScores { candidates: cand.len(), verified: ver.len(), ..Default::default() };
    let protocol = cap.root.join("pairs.txt");
    if protocol.is_file() {
        let p: PairSet = pairs::load(&protocol, &cap.names, &cap.left_out())?.into_iter().map(|(i, j)| (i.min(j), i.max(j))).collect();
        out.protocol_pairs = Some(p.len());
        out.protocol_recall_candidates = Some(recall(&p, &cand));
        out.protocol_recall_verified = Some(recall(&p, &ver));
    }
    if tr.depth.iter().all(|d| d.is_some()) {
        let covisible = covisible_pairs(x, tr);
        let precision = |got: &PairSet| if got.is_empty() { 0.0 } else { got.intersection(&covisible).count() as f64 / got.len() as f64 };
        out.covisible_pairs = Some(covisible.len());
        out.covisible_recall_candidates = Some(recall(&covisible, &cand));
        out.covisible_recall_verified = Some(recall(&covisible, &ver));
        out.precision_candidates = Some(precision(&cand));
        out.precision_verified = Some(precision(&ver));
    }
    Ok(out)
}

/// Pairs of which at least 5% of one image's points are seen by the other.
fn covisible_pairs(x: &Inputs, tr: &Truth) -> PairSet {
    let erp = Erp::new(x.size.0, x.size.1);
    let n = x.cap.names.len();
    let mut covisible = BTreeSet::new();
    for i in 0..n {
        for j in i + 1..n {
            let (Some(pi), Some(pj)) = (tr.pose(x.cap, i), tr.pose(x.cap, j)) else { continue };
            let (di, dj) = (tr.depth[i].as_deref().unwrap(), tr.depth[j].as_deref().unwrap());
            let f = covisibility(&erp, &pi, di, &pj, dj, 8).max(covisibility(&erp, &pj, dj, &pi, di, 8));
            if f >= 0.05 {
                covisible.insert((i, j));
            }
        }
    }
    covisible
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        let mut second =
            if self.verified_on_second_try > 0 { format!(", {} on a second try", self.verified_on_second_try) } else { String::new() };
        if self.verified_from_search > 0 {
            second.push_str(&format!(", {} from a pose search", self.verified_from_search));
        }
        if self.verified_with_turned_views > 0 {
            second.push_str(&format!(", {} with turned views", self.verified_with_turned_views));
        }
        write!(
            f,
            "{} images, {} pairs ({} verified{second}): {} tracks (mean length {:.2}) in {:.1} s -> {}",
            self.images,
            self.pairs,
            self.verified_pairs,
            self.tracks,
            self.mean_track_length,
            self.seconds,
            self.output.display()
        )?;
        if let Some(r) = &self.retrieval {
            write!(f, "\n  retrieval: {}", serde_json::to_string(r).map_err(|_| fmt::Error)?)?;
        }
        if let Some(gt) = &self.gt {
            for (name, s) in
                [("sparse", &gt.sparse), ("ransac inliers", &gt.ransac_inliers), ("dense", &gt.dense), ("imported", &gt.imported)]
            {
                if !s.scores.is_empty() {
                    write!(f, "\n{}", summary_line(name, s))?;
                }
            }
        }
        Ok(())
    }
}

fn summary_line(name: &str, s: &Summary) -> String {
    let v = &s.scores;
    let q = |f: &dyn Fn(&MatchScore) -> f64| quartiles(&v.iter().map(f).collect::<Vec<_>>());
    let (raw, good) = (q(&|s| s.raw as f64), q(&|s| s.consistent as f64));
    format!(
        "  {name:<15} {:>4} pairs  raw median {:>6.0} (q1 {:.0}, q3 {:.0})  consistent median {:>6.0}  total {}/{} ({:.2}){}",
        v.len(),
        raw[2],
        raw[1],
        raw[3],
        good[2],
        s.consistent,
        s.raw,
        s.inlier_ratio,
        s.true_matches.map(|t| format!("  true within 1 deg: {t}")).unwrap_or_default()
    )
}

impl fmt::Display for ShardReport {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(
            f,
            "shard {}/{}: {} of {} pairs matched into {} ({} were there already) in {:.1} s; when every shard is done, \
             `match`, `sfm` or `run` without --shard on this output takes them from there",
            self.shard.index,
            self.shard.count,
            self.matched,
            self.pairs,
            self.cache.display(),
            self.reused,
            self.seconds
        )
    }
}
