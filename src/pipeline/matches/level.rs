//! Levelling before the upright matcher. A panorama levelled to within a
//! degree or two is not level enough for the upright machinery (the yaw
//! scan, the upright twins, the dense refits that turn about the vertical
//! only): on a photoreal home with 1 to 2 degrees of tilt, the median pose
//! error of its verified pairs went from 0.5 degrees untilted to 4.5. So
//! every pair is first matched without the upright prior; the rotations of
//! the pairs that verify give each panorama's down (`sfm::levelling`); and
//! the upright matcher then runs on panoramas turned level, its results
//! turned back into the panoramas' own frames.

use super::features::{cache_mode, device_key};
use super::pairs::match_batches;
use super::pairs::Pair;
use super::Options;
use crate::pipeline::Context;
use crate::raster::Raster;
use crate::scene::capture::Capture;
use crate::sfm::features::Features;
use crate::sfm::levelling::{self, Constraint, Levelling};
use crate::sfm::matcher::PairResult;
use crate::sfm::pair_cache::PairCache;
use anyhow::Result;
use serde::Serialize;

/// A capture whose every tilt is below this is matched as it is, degrees:
/// the dense matcher's half-degree threshold does not see it.
pub const MIN_TILT_DEG: f64 = 0.3;
/// A pair keeps its matching turned level only with this multiple of the
/// support it has as it is. On the level `tiny`, wrongly levelled (free
/// fits 1 to 2 degrees off) pairs won by 3 to 11%; on the tilted `h3501`
/// rightly levelled ones won by 25 to 115%, and the pairs of its sparsely
/// linked rooms, whose levelling rests on one pair each, by -5 to 7%.
pub const MARGIN: f64 = 1.15;
/// A pair verified as it is keeps that pose unless its levelled one is
/// within this of it, degrees (`Pose::relative_pose_difference_deg`): on
/// the development set levelling moved tilted pairs by up to 34 degrees,
/// all towards the truth (36.1 to 2.7 degrees off), while on the level
/// `apartment` a wrongly levelled room pair traded its true pose (0.3
/// degrees off) for the half-turn mirror (179.5) on 1.15 times its support.
pub const AGREE_DEG: f64 = 45.0;
/// A capture's levelling stands when at least this share of its pairs
/// verified both ways is clearly better turned level: 11 of 14 on the
/// tilted `h3501`, none of `tiny`'s 8 and `apartment`'s 31.
pub const CONFIRM_SHARE: f64 = 0.5;
/// A verified pair whose rotation turns the vertical further than this is
/// not trusted for levelling, degrees: two panoramas levelled to within 2
/// degrees each turn it by 4 at most; more is a wrong pose.
pub const MAX_PAIR_TILT_DEG: f64 = 6.0;

/// What levelling found, for the report.
#[derive(Clone, Debug, Default, Serialize)]
pub struct LevelReport {
    /// Verified pairs of the free pass whose rotations gave the downs.
    pub pairs: usize,
    /// Each panorama's down and tilt, in the capture's order.
    pub images: Vec<LevelledImage>,
    /// Whether the panoramas were matched turned level too.
    pub levelled: bool,
    /// Whether the levelled matching was clearly better for enough pairs
    /// (`CONFIRM_SHARE`) to stand; when not, every pair keeps its matching as it is.
    pub stands: bool,
    /// Pairs that kept the matching turned level (the others kept the one as they are).
    pub pairs_levelled: usize,
    pub seconds: f64,
}

/// One panorama's levelling.
#[derive(Clone, Debug, Default, Serialize)]
pub struct LevelledImage {
    pub name: String,
    /// Its down in its own frame (+y when the capture was matched as it is).
    pub down: [f64; 3],
    /// Degrees (0 when the capture was matched as it is).
    pub tilt_deg: f64,
    /// The down its own vertical edges give (`sfm::vertical`), and on how many edge pixels.
    pub vertical: Option<crate::sfm::vertical::Vertical>,
}

/// Each panorama's levelling, from a free (not upright) matching of
/// `list`; none under `--no-level`, `--no-upright` or `--no-dense`.
pub(super) fn estimate(
    ctx: &Context,
    cap: &Capture,
    o: &Options,
    list: &[(usize, usize)],
    feats: &[Features],
    working: &[Option<Raster>],
    identities: &[String],
) -> Result<(Levelling, Option<LevelReport>)> {
    if !o.levels() {
        return Ok((Levelling::default(), None));
    }
    let t0 = std::time::Instant::now();
    let _span = crate::timing::span("levelling");
    // The run's own features (upright descriptors or not), matched without the upright prior.
    let free = Options { no_upright: true, max_tilt_deg: Options::default().max_tilt_deg, ..o.clone() };
    let mut opts = free.matcher();
    opts.thin = None;
    let key = format!(
        "levelling\n{:?}\n{}",
        Options { pairs: None, pose_search: false, turned_views: false, ..free.result_options() },
        device_key(ctx.gpu()?)
    );
    let (cache, _) = PairCache::open(&ctx.out().join("level_cache"), &key, cache_mode(ctx, o))?;
    let (results, _) = match_batches(ctx, cap, o, &opts, list, feats, working, &cache, identities, "levelling")?;
    let pairs: Vec<Constraint> = results
        .iter()
        .filter_map(|(a, b, r)| Some((*a, *b, r.pose?, r)))
        .filter(|(_, _, pose, _)| pose.tilt().to_degrees() <= MAX_PAIR_TILT_DEG)
        .map(|(a, b, rel, r)| Constraint { a, b, rel, weight: r.dense.len().max(1) as f64 })
        .collect();
    let verticals = verticals(ctx, cap)?;
    let priors: Vec<levelling::Prior> = verticals.iter().map(|v| levelling::Prior::from_vertical(v.as_ref())).collect();
    let downs = levelling::downs_with(&priors, &pairs);
    let lev = Levelling::from_downs(&downs, MIN_TILT_DEG);
    let images = (0..cap.names.len())
        .map(|i| LevelledImage {
            name: cap.names[i].clone(),
            down: (lev.turn(i).transpose() * glam::DVec3::Y).to_array(),
            tilt_deg: lev.tilt_deg(i),
            vertical: verticals[i],
        })
        .collect();
    let report = LevelReport {
        pairs: pairs.len(),
        levelled: !lev.is_none(),
        stands: false,
        pairs_levelled: 0,
        images,
        seconds: t0.elapsed().as_secs_f64(),
    };
    log_tilts(&report);
    Ok((lev, Some(report)))
}

/// Panoramas are this wide for their vertical edges, and narrower ones
/// have none: at 512 pixels (1.4 pixels a degree) the estimates were 0.46
/// degrees off on `h3501` against 0.20 at 1024, and 2 to 5 degrees off on
/// `tiny`'s 512-pixel renders, enough to level them wrongly.
const VERTICAL_WIDTH: u32 = 1024;

/// Each panorama's down from its own vertical edges (`sfm::vertical`);
/// none for panoramas narrower than `VERTICAL_WIDTH`.
fn verticals(ctx: &Context, cap: &Capture) -> Result<Vec<Option<crate::sfm::vertical::Vertical>>> {
    let _span = crate::timing::span("levelling.verticals");
    let g = ctx.gpu()?;
    if cap.size()?.0 < VERTICAL_WIDTH {
        return Ok(vec![None; cap.names.len()]);
    }
    (0..cap.names.len())
        .map(|i| {
            let (img, masked) = cap.load(i)?;
            let img = crate::resample::erp_downsample::to_width(g, &img, masked, VERTICAL_WIDTH)?;
            Ok(crate::sfm::vertical::estimate(&img))
        })
        .collect()
}

fn log_tilts(r: &LevelReport) {
    if !r.levelled {
        log::info!("levelling: every panorama within {MIN_TILT_DEG} degrees of level (from {} pairs); matched as it is", r.pairs);
        return;
    }
    let mut t: Vec<f64> = r.images.iter().map(|i| i.tilt_deg).collect();
    t.sort_by(f64::total_cmp);
    let median = t.get(t.len() / 2).copied().unwrap_or(0.0);
    let max = t.last().copied().unwrap_or(0.0);
    log::info!("levelling: tilts median {median:.2}, max {max:.2} degrees, from {} pairs; matching turned level too", r.pairs);
}

/// The features and working panoramas turned level.
pub(super) fn apply(
    ctx: &Context,
    cap: &Capture,
    lev: &Levelling,
    feats: &[Features],
    working: &[Option<Raster>],
) -> Result<(Vec<Features>, Vec<Option<Raster>>)> {
    let g = ctx.gpu()?;
    let feats = feats.iter().enumerate().map(|(i, f)| lev.features(i, f)).collect();
    let working = working
        .iter()
        .enumerate()
        .map(|(i, w)| {
            w.as_ref().map(|w| crate::resample::erp_rotate::gpu(g, w, lev.turn(i).transpose(), cap.masks[i].is_some())).transpose()
        })
        .collect::<Result<_>>()?;
    Ok((feats, working))
}

/// Each pair's matching as the panoramas are (`raw`) or turned level
/// (`levelled`, in the panoramas' frames again).
///
/// First the capture: levelling stands only when, of the pairs verified
/// both ways, at least `CONFIRM_SHARE` are clearly better turned level
/// (`better`); otherwise every pair keeps its matching as it is. On a
/// level capture the free pass's errors (a degree or two now and then)
/// level panoramas wrongly, and there the upright matcher verified corridor
/// pairs in their half-turn mirror that it had rejected as they are: 10 of
/// `office`'s 13 pairs verified only turned level were flips.
///
/// Then each pair of a capture whose levelling stands: the levelled
/// matching where it is `better`, or where only it verified.
pub(super) fn choose(
    raw: Vec<Pair>,
    levelled: Vec<Pair>,
    report: Option<&mut LevelReport>,
    width: u32,
    full_parallax_deg: f64,
) -> Vec<Pair> {
    let verdicts: Vec<Verdict> = raw
        .iter()
        .zip(&levelled)
        .map(|(r, l)| {
            debug_assert_eq!((r.0, r.1), (l.0, l.1));
            let v = verdict(&r.2, &l.2, width, full_parallax_deg);
            log::debug!("levelling: pair {} {}: {v:?}", r.0, r.1);
            v
        })
        .collect();
    let both = verdicts.iter().filter(|v| matches!(v, Verdict::Better | Verdict::NotBetter)).count();
    let better = verdicts.iter().filter(|v| matches!(v, Verdict::Better)).count();
    let stands = both > 0 && better as f64 >= CONFIRM_SHARE * both as f64;
    let mut taken = 0;
    let out = raw
        .into_iter()
        .zip(levelled)
        .zip(&verdicts)
        .map(|((r, l), v)| {
            if stands && matches!(v, Verdict::Better | Verdict::OnlyLevelled) {
                taken += 1;
                l
            } else {
                r
            }
        })
        .collect();
    if let Some(rep) = report {
        (rep.pairs_levelled, rep.stands) = (taken, stands);
    }
    if stands {
        log::info!(
            "levelling: {better} of {both} pairs verified both ways match clearly better turned level; {taken} pairs keep that matching"
        );
    } else {
        log::info!(
            "levelling: only {better} of {both} pairs verified both ways match clearly better turned level; the capture is taken as level"
        );
    }
    out
}

/// How a pair's two matchings compare.
#[derive(Clone, Copy, Debug)]
enum Verdict {
    /// Verified both ways; turned level with `MARGIN` times the support
    /// and a pose within `AGREE_DEG`.
    Better,
    /// Verified both ways, and not `Better`.
    NotBetter,
    OnlyLevelled,
    /// Verified only as it is, or neither way.
    NotLevelled,
}

fn verdict(raw: &PairResult, levelled: &PairResult, width: u32, full_parallax_deg: f64) -> Verdict {
    let (sr, sl) = (support(raw, width, full_parallax_deg), support(levelled, width, full_parallax_deg));
    match (raw.pose, levelled.pose) {
        (Some(a), Some(b)) if sl > MARGIN * sr && a.relative_pose_difference_deg(&b) <= AGREE_DEG => Verdict::Better,
        (Some(_), Some(_)) => Verdict::NotBetter,
        (None, Some(_)) => Verdict::OnlyLevelled,
        _ => Verdict::NotLevelled,
    }
}

/// A verified pair's dense matches counted by parallax under its pose, as
/// candidates compete (`MatcherOptions::full_parallax_deg`), from its
/// final matches whichever step chose them; -1 for a pair that did not
/// verify. `width` is the feature images'.
fn support(r: &PairResult, width: u32, full_parallax_deg: f64) -> f64 {
    r.pose.map_or(-1.0, |pose| crate::sfm::dense::parallax_support(&pose, &r.dense, width, full_parallax_deg))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::camera::Pose;
    use crate::scene::matches::PixelMatch;

    /// A pair verified on `n` dense matches, or not verified (`None`).
    fn result(n: Option<usize>) -> PairResult {
        let m = PixelMatch { a: [0.0; 2], b: [0.0; 2], confidence: 1.0 };
        PairResult { pose: n.map(|_| Pose::IDENTITY), dense: vec![m; n.unwrap_or(0)], ..Default::default() }
    }

    /// `result(Some(n))` with its pose turned half a turn about the vertical: a mirror pose.
    fn mirrored(n: usize) -> PairResult {
        let half = glam::DMat3::from_rotation_y(std::f64::consts::PI);
        PairResult { pose: Some(Pose::new(half, glam::DVec3::Z)), ..result(Some(n)) }
    }

    #[test]
    fn levelling_stands_only_when_enough_pairs_match_clearly_better_and_then_each_pair_chooses() {
        let raw = vec![
            (0, 1, result(Some(100))),
            (0, 2, result(Some(100))),
            (0, 3, result(Some(100))),
            (1, 2, result(None)),
            (1, 3, result(Some(50))),
            (2, 3, result(Some(40))),
        ];
        let levelled = vec![
            (0, 1, result(Some(110))),
            (0, 2, result(Some(120))),
            (0, 3, result(Some(130))),
            (1, 2, result(Some(30))),
            (1, 3, result(None)),
            (2, 3, mirrored(90)),
        ];
        let mut report = LevelReport::default();
        // Parallax 0: every match counts as one.
        let out = choose(raw.clone(), levelled.clone(), Some(&mut report), 64, 0.0);
        let kept: Vec<usize> = out.iter().map(|(_, _, r)| r.dense.len()).collect();
        // Of the 4 pairs verified both ways, 2 are clearly better turned
        // level (120 and 130 against 100): the levelling stands. 110 is
        // within the margin of 100; a pair verified only turned level keeps
        // that; one verified only as it is, that; a levelled mirror of a
        // verified pose does not replace it, however well supported.
        assert_eq!(kept, [100, 120, 130, 30, 50, 40]);
        assert!(report.stands);
        assert_eq!(report.pairs_levelled, 3);
        assert_eq!(out.iter().map(|p| (p.0, p.1)).collect::<Vec<_>>(), [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]);
        // With 1 of 4 clearly better it does not, and every pair keeps its
        // matching as it is, the one verified only turned level too.
        let mut fewer = levelled;
        fewer[2] = (0, 3, result(Some(100)));
        let out = choose(raw, fewer, Some(&mut report), 64, 0.0);
        assert_eq!(out.iter().map(|(_, _, r)| r.dense.len()).collect::<Vec<_>>(), [100, 100, 100, 0, 50, 40]);
        assert!(!report.stands);
        assert_eq!(report.pairs_levelled, 0);
    }
}
