//! The match stage: features of every image, the pairs to match (a list,
//! every pair, or retrieval's), each pair verified by RANSAC and dense
//! matching along its epipolar geometry, triangles of pairs closed, thin
//! pairs tried again, and tracks. Writes into the output folder:
//! `features/`, `matches/` (one file per verified pair), `pairs_verified.txt`,
//! `tracks.txt`, `two_view.json` (the verified relative poses, which the
//! mapper reads), `match_report.json`, and the caches (`pair_cache/`,
//! `feature_cache/`, and levelling's `level_cache/` and
//! `pair_cache_level/`) that let a stopped run, or shards of one, resume.

mod features;
pub mod files;
pub mod level;
mod pairs;
mod refine;
pub mod report;

pub use report::Report;

use super::Context;
use crate::scene::capture::Capture;
use crate::sfm::dense::DenseOptions;
use crate::sfm::matcher::{MatcherOptions, ThinPairOptions};
use crate::sfm::ransac::RansacOptions;
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// Batches of pairs `--pair-batch` may ask for.
const PAIR_BATCHES: std::ops::RangeInclusive<i64> = 1..=64;
/// Sweep strides `--dense-stride` may ask for.
const STRIDES: std::ops::RangeInclusive<i64> = 1..=2;

#[derive(clap::Args, Clone, Debug, Serialize, Deserialize)]
// Stages flatten each other's options: no clap group per struct.
#[group(skip)]
#[serde(default, rename_all = "kebab-case")]
pub struct Options {
    /// FILE (nameA nameB per line), `exhaustive`, or `auto` [default: CAPTURE/pairs.txt if present, else exhaustive].
    #[arg(long)]
    pub pairs: Option<String>,
    /// Import matches from another matcher instead of computing them (see src/sfm/external.rs for the format).
    #[arg(long)]
    pub matches: Option<PathBuf>,
    /// Lowe's ratio test threshold on descriptor distances.
    #[arg(long, default_value_t = 0.8)]
    pub ratio: f32,
    /// Track quantisation grid in ERP pixels.
    #[arg(long, default_value_t = 2.0)]
    pub grid: f32,
    /// RANSAC inlier threshold on the angular epipolar error, degrees.
    #[arg(long, default_value_t = 0.5)]
    pub ransac_deg: f64,
    /// DoG contrast threshold of the feature detector (intensities in [0, 1]).
    #[arg(long, default_value_t = crate::sfm::features::detect::DetectOptions::default().contrast)]
    pub contrast: f32,
    /// No upsampled first octave: fewer, coarser features from about a
    /// quarter of the pixels (faster; fewer pairs verify).
    #[arg(long)]
    pub no_upsample: bool,
    /// Upright descriptors on the cube's side faces (one a keypoint, at
    /// angle 0, no rotation invariance) instead of SIFT's dominant
    /// orientations; for levelled captures (not with --no-upright)
    #[arg(long, conflicts_with = "no_upright")]
    pub upright_descriptors: bool,
    /// Fewest RANSAC inliers for a pair to count as verified.
    #[arg(long, default_value_t = 15)]
    pub min_inliers: usize,
    /// Seed of RANSAC's samples.
    #[arg(long, default_value_t = 0)]
    pub seed: u32,
    /// Sparse matches only: no dense matching along the verified epipolar geometry.
    #[arg(long)]
    pub no_dense: bool,
    /// Width of the panorama the dense matcher works on.
    #[arg(long, default_value_t = 512)]
    pub dense_width: u32,
    /// Dense query grid spacing, in pixels of the dense working width.
    #[arg(long, default_value_t = 4)]
    pub dense_grid: u32,
    /// Dense queries from the first image's grid only (the default also sweeps from the second's, which links pairs into longer tracks).
    #[arg(long)]
    pub dense_one_way: bool,
    /// Rounds of dense matching and pose re-estimation before the final dense pass.
    #[arg(long, default_value_t = 1)]
    pub dense_rounds: u32,
    /// `--pairs auto`: candidates per image from retrieval, before verification.
    #[arg(long, default_value_t = 10)]
    pub retrieval_k: usize,
    /// `--pairs auto`: visual words of the VLAD vocabulary.
    #[arg(long, default_value_t = 128)]
    pub vocabulary: usize,
    /// Inlier threshold of the first dense round's pose fit when none fits
    /// within 0.5 degrees (the first round's matches inherit the sparse
    /// start pose's error); 0: no fallback
    #[arg(long, default_value_t = DenseOptions::default().fallback_threshold_deg)]
    pub dense_fallback_deg: f64,
    /// Least NCC of a dense match.
    #[arg(long, default_value_t = 0.85)]
    pub dense_ncc: f32,
    /// A pair whose dense matches number fewer than this is not verified.
    #[arg(long, default_value_t = DenseOptions::default().min_matches)]
    pub dense_min_matches: usize,
    /// A pair whose dense matches agree with one pose less often than this is not verified.
    #[arg(long, default_value_t = DenseOptions::default().min_inlier_ratio)]
    pub dense_min_ratio: f64,
    /// Upright prior: the most a pair's relative pose may turn the vertical,
    /// degrees. Levelled panoramas (tripod, or a camera that levels its
    /// output) stay far below the default; it rejects the upside-down
    /// twisted-pair poses that corridors produce
    #[arg(long, default_value_t = 45.0, conflicts_with = "no_upright")]
    pub max_tilt_deg: f64,
    /// No upright prior: for captures that were not levelled (a hand-held camera tilted freely)
    #[arg(long)]
    pub no_upright: bool,
    /// Match the panoramas as they are, without first turning each level:
    /// levelling matches every pair once without the upright prior, takes
    /// each panorama's tilt from the rotations that verify, and is skipped
    /// when every tilt is under 0.3 degrees
    #[arg(long, conflicts_with = "no_upright")]
    pub no_level: bool,
    /// Search the pose of each failed pair that could close a triangle of
    /// pairs among the upright poses that pairs of its sparse matches make
    /// (else over a grid of yaw and direction of translation), scored by
    /// dense sweeps at low resolution; loops of pairs then choose among its
    /// peaks. About 9 s a pair on a 2-core CPU without a GPU; on the
    /// rendered homes of docs/sfm.md it verified a few pairs more, most of
    /// them right
    #[arg(long, conflicts_with = "no_upright")]
    pub pose_search: bool,
    /// Try each failed pair again with upright features on cube faces
    /// turned into line with the other panorama's (each panorama described
    /// at four yaws 22.5 degrees apart; the pair takes the turn with the
    /// most descriptor matches). Four more feature extractions per panorama.
    /// Experimental: on the synthetic `apartment` it verified a pair in its
    /// half-turn mirror pose and AUC@5 fell from 83.4 to 39.4 (docs/sfm.md)
    #[arg(long, conflicts_with = "no_upright")]
    pub turned_views: bool,
    /// At most this many peaks of the upright scan (yaw) become candidate poses
    #[arg(long, default_value_t = MatcherOptions::default().upright_peaks)]
    pub upright_peaks: usize,
    /// Parallax at which a dense match counts fully for its candidate pose,
    /// degrees (less counts in proportion; 0: every match counts as one)
    #[arg(long, default_value_t = MatcherOptions::default().full_parallax_deg)]
    pub full_parallax_deg: f64,
    /// Second try for a levelled pair that failed: the fewest sparse inliers
    /// of an upright peak (the first try asks for 10); 0: no second try
    #[arg(long, default_value_t = ThinPairOptions::default().scan_min_inliers)]
    pub thin_scan_min: usize,
    /// Second try: the dense inlier threshold, degrees (the first try uses 0.5)
    #[arg(long, default_value_t = ThinPairOptions::default().dense_threshold_deg)]
    pub thin_dense_deg: f64,
    /// Second try: the winning candidate's dense support must be at least
    /// this multiple of every other candidate's
    #[arg(long, default_value_t = ThinPairOptions::default().margin)]
    pub thin_margin: f64,
    /// Candidate poses whose first dense round explains less than this
    /// share of the best candidate's first round (matches counted by
    /// parallax) are stopped there instead of matched to the end; 0 matches
    /// every candidate to the end
    #[arg(long, default_value_t = MatcherOptions::default().triage_ratio)]
    pub dense_triage: f64,
    /// A dense round is skipped when the fit before it moved the pose by
    /// less than this, degrees (it would sweep nearly the same epipolar
    /// circles again); 0 runs every round
    #[arg(long, default_value_t = DenseOptions::default().skip_round_deg)]
    pub dense_skip_round_deg: f64,
    /// Dense sweeps score every step of an epipolar arc (1), or every other
    /// step and then the best one's two neighbours (2: about half the work)
    #[arg(long, default_value_t = DenseOptions::default().sweep_stride, value_parser = clap::value_parser!(u32).range(STRIDES))]
    pub dense_stride: u32,
    /// Match only the INDEX-th of COUNT deterministic slices of the pairs
    /// (0 <= INDEX < COUNT) into OUT/pair_cache, and stop: COUNT such jobs,
    /// on as many machines, share one OUT, then one run without --shard
    /// (`match`, `sfm` or `run`) takes every pair from the cache and writes
    /// what an unsharded run writes
    #[arg(long, value_name = "INDEX/COUNT")]
    pub shard: Option<crate::sfm::pairs::Shard>,
    /// Pairs whose dense rounds share one batch of GPU dispatches (each
    /// round of every candidate pose of every pair in the batch at once);
    /// the results do not depend on it, the GPU's load and memory do
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u32).range(PAIR_BATCHES))]
    pub pair_batch: u32,
    /// Match every pair again, rather than take the pairs OUT/pair_cache
    /// holds (each batch of pairs is stored there as it is matched, so a
    /// stopped run resumes at the next batch), and extract every image's features again
    /// rather than take OUT/feature_cache's
    #[arg(long)]
    pub fresh: bool,
}

impl Default for Options {
    fn default() -> Self {
        super::options::defaults()
    }
}

impl Options {
    /// Numbers the flags' parsers let through that would fail later.
    pub fn validate(&self) -> Result<()> {
        // clap parses "nan".
        for (flag, v) in [
            ("--full-parallax-deg", self.full_parallax_deg),
            ("--dense-fallback-deg", self.dense_fallback_deg),
            ("--ransac-deg", self.ransac_deg),
            ("--thin-dense-deg", self.thin_dense_deg),
            ("--thin-margin", self.thin_margin),
            ("--dense-skip-round-deg", self.dense_skip_round_deg),
        ] {
            if !v.is_finite() || v < 0.0 {
                bail!("{flag} {v}: give a finite angle of 0 degrees or more");
            }
        }
        if !(0.0..=1.0).contains(&self.dense_triage) {
            bail!("--dense-triage {}: give a share between 0 (every candidate matched to the end) and 1", self.dense_triage);
        }
        if !PAIR_BATCHES.contains(&(self.pair_batch as i64)) {
            bail!("--pair-batch {}: give {} to {} pairs", self.pair_batch, PAIR_BATCHES.start(), PAIR_BATCHES.end());
        }
        // What the flags' parser refuses as a pair, for config tables too.
        if self.no_upright && self.upright_descriptors {
            bail!("--upright-descriptors with --no-upright: upright descriptors need a levelled capture; give one of them");
        }
        for (on, flag) in [(self.turned_views, "--turned-views"), (self.pose_search, "--pose-search")] {
            if self.no_upright && on {
                bail!("{flag} with --no-upright: it searches upright poses, which need a levelled capture; give one of them");
            }
        }
        if self.no_upright && self.max_tilt_deg != Options::default().max_tilt_deg {
            bail!("--max-tilt-deg {} with --no-upright: there is no upright prior to bound; give one of them", self.max_tilt_deg);
        }
        if !STRIDES.contains(&(self.dense_stride as i64)) {
            bail!("--dense-stride {}: give 1 or 2", self.dense_stride);
        }
        use super::options::in_range;
        in_range("--dense-width", self.dense_width, 64..=8192, "pixels")?;
        in_range("--dense-grid", self.dense_grid, 1..=64, "pixels")?;
        in_range("--retrieval-k", self.retrieval_k, 1..=1000, "candidates per image")?;
        in_range("--vocabulary", self.vocabulary, 1..=65536, "words")?;
        if !(self.grid.is_finite() && self.grid > 0.0) {
            bail!("--grid {}: give a positive grid spacing in ERP pixels", self.grid);
        }
        Ok(())
    }

    /// Options that a shard cannot honour, refused before any work.
    fn check_shard(&self, ctx: &Context) -> Result<()> {
        let Some(s) = self.shard else { return Ok(()) };
        let shard = format!("--shard {}/{}", s.index, s.count);
        if self.matches.is_some() {
            bail!("{shard}: with --matches DIR the matches are imported, so there is nothing to split; leave --shard out");
        }
        if self.fresh {
            bail!(
                "{shard} with --fresh would empty caches that other shards are writing: remove {}, {}, {} and {} once, before starting the shards",
                ctx.out().join("pair_cache").display(),
                ctx.out().join("pair_cache_level").display(),
                ctx.out().join("level_cache").display(),
                ctx.out().join("feature_cache").display()
            );
        }
        if ctx.gpu_options().wgsl_dir.is_some() {
            bail!("{shard}: kernels from --wgsl-dir are never cached, so a shard's matches would be lost; leave one of them out");
        }
        Ok(())
    }

    /// These options without what does not change a result: the shard,
    /// the batch size and `fresh`.
    fn result_options(&self) -> Options {
        // `--no-level` decides whether the levelled pass runs, not what
        // either pass gives.
        Options { fresh: false, shard: None, pair_batch: 1, no_level: false, ..self.clone() }
    }

    /// Whether the stage levels the panoramas first (`level`): only for
    /// levelled captures, matched densely, unless `--no-level`.
    fn levels(&self) -> bool {
        !(self.no_level || self.no_upright || self.no_dense || self.matches.is_some())
    }

    fn auto_pairs(&self) -> bool {
        self.pairs.as_deref() == Some("auto")
    }

    /// The matcher's options from the flags.
    fn matcher(&self) -> MatcherOptions {
        MatcherOptions {
            ratio: self.ratio,
            ransac: RansacOptions { threshold_deg: self.ransac_deg, min_inliers: self.min_inliers, seed: self.seed, ..Default::default() },
            dense: (!self.no_dense).then_some(DenseOptions {
                grid: self.dense_grid,
                min_ncc: self.dense_ncc,
                rounds: self.dense_rounds,
                working_width: self.dense_width,
                min_matches: self.dense_min_matches,
                min_inlier_ratio: self.dense_min_ratio,
                fallback_threshold_deg: self.dense_fallback_deg,
                levelled: !self.no_upright,
                skip_round_deg: self.dense_skip_round_deg,
                sweep_stride: self.dense_stride,
                ..Default::default()
            }),
            triage_ratio: self.dense_triage,
            max_tilt_deg: (!self.no_upright).then_some(self.max_tilt_deg),
            upright_peaks: self.upright_peaks,
            full_parallax_deg: self.full_parallax_deg,
            thin: (self.thin_scan_min > 0).then_some(ThinPairOptions {
                scan_min_inliers: self.thin_scan_min,
                dense_threshold_deg: self.thin_dense_deg,
                margin: self.thin_margin,
            }),
            ..Default::default()
        }
    }
}

/// What a run of the stage made.
pub enum Outcome {
    /// Every pair matched: the stage's outputs are written.
    Matched(Box<Report>),
    /// One shard's pairs are in the pair cache; nothing else is written.
    Shard(report::ShardReport),
}

/// Matches `cap`'s pairs into the context's output folder.
pub fn run(ctx: &Context, cap: &Capture, o: &Options) -> Result<Outcome> {
    let t0 = Instant::now();
    crate::timing::take();
    o.validate()?;
    o.check_shard(ctx)?;
    if o.matches.is_some() && o.auto_pairs() {
        bail!("--pairs auto selects pairs by matching images; with --matches DIR the pairs are the files in DIR, so leave --pairs out");
    }
    let out = ctx.out();
    let size = cap.size()?;
    let truth = report::Truth::load(cap, size)?;
    let mut list = pairs::list(cap, o)?;
    // Every image decoded whole before the first feature.
    ctx.verify(cap)?;
    // The outputs about to change are marked incomplete until the stage ends.
    if o.shard.is_none() {
        files::fingerprint(ctx, o, cap)?.begin(&out.join(files::FINGERPRINT))?;
    }
    crate::io::create_dir(&out.join("matches"))?;
    crate::io::create_dir(&out.join("features"))?;
    let (pair_matches, results, feature_counts, reused, levelling) = match &o.matches {
        Some(dir) => (crate::sfm::external::load_dir(dir, &cap.names, size)?, vec![], vec![], Default::default(), None),
        None => match pairs::match_all(ctx, cap, o, size, &mut list, t0)? {
            pairs::Matched::Shard(r) => return Ok(Outcome::Shard(r)),
            pairs::Matched::All { results, feature_counts, reused, levelling } => {
                let verified = results.iter().filter(|(_, _, r)| r.is_verified()).map(|(i, j, r)| files::verified(*i, *j, r)).collect();
                (verified, results, feature_counts, reused, levelling)
            }
        },
    };
    let stats = files::write(out, cap, &pair_matches, &results, size, o.grid)?;
    let timings = crate::timing::take();
    for line in crate::timing::lines(&timings) {
        log::debug!("match time: {line}");
    }
    let inputs =
        report::Inputs { cap, o, size, pairs: &list, results: &results, verified: &pair_matches, truth: truth.as_ref(), levelling };
    let r = Report::new(&inputs, feature_counts, reused, &stats, t0.elapsed().as_secs_f64(), timings, out)?;
    crate::io::write_atomic(&out.join("match_report.json"), serde_json::to_string_pretty(&r)?.as_bytes())?;
    // Last, so that a stopped run leaves no key for outputs it did not finish.
    files::fingerprint(ctx, o, cap)?.write(&out.join(files::FINGERPRINT))?;
    Ok(Outcome::Matched(Box::new(r)))
}

/// The requests the stage reads from files (the pairs list, `gt.json`),
/// checked before any work.
pub fn check_inputs(cap: &Capture, o: &Options) -> Result<()> {
    if o.matches.is_none() {
        pairs::list(cap, o)?;
    }
    Ok(())
}

/// Whether the output folder holds the outputs of a finished match stage
/// with these options, pairs and images, or why not.
pub fn standing(ctx: &Context, cap: &Capture, o: &Options) -> Result<super::fingerprint::Standing> {
    Ok(super::fingerprint::standing(&ctx.out().join(files::FINGERPRINT), &files::fingerprint(ctx, o, cap)?))
}

/// The file stem of image `k`, which names its outputs.
fn stem(cap: &Capture, k: usize) -> String {
    cap.images[k].file_stem().unwrap().to_string_lossy().into_owned()
}

/// What a pair's cache entry depends on besides its two images.
fn image_identity(cap: &Capture, k: usize) -> String {
    use crate::sfm::pair_cache::file_identity;
    let mask = cap.masks[k].as_ref().map(|m| format!(", mask {}", file_identity(m))).unwrap_or_default();
    format!("{}{mask}", file_identity(&cap.images[k]))
}

/// The `pairs` option as a path, when it names a file.
fn pairs_file(o: &Options, cap: &Capture) -> Option<PathBuf> {
    match o.pairs.as_deref() {
        Some("auto") | Some("exhaustive") => None,
        Some(f) => Some(PathBuf::from(f)),
        None => Some(cap.root.join("pairs.txt")),
    }
}
