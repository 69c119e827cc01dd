use anyhow::{bail, Result};
use im360::eval::matches::{quartiles, MatchScore, PairTruth};
use im360::gpu::{GpuContext, GpuOptions};
use im360::raster::Raster;
use im360::scene::camera::Erp;
use im360::scene::capture::{gt::GroundTruth, Capture};
use im360::sfm::dense::DenseOptions;
use im360::sfm::external::{PairMatches, PixelMatch};
use im360::sfm::features::{self, FeatureOptions, Features};
use im360::sfm::matcher::{self, MatcherOptions, PairInput, PairResult, ThinPairOptions};
use im360::sfm::matching::Descriptors;
use im360::sfm::pair_cache::{file_identity, FeatureCache, Mode, PairCache};
use im360::sfm::ransac::RansacOptions;
use im360::sfm::upright::{self, UprightOptions};
use im360::sfm::{external, pairs, retrieval, tracks};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args, Clone, Debug)]
pub struct MatchArgs {
    /// A capture folder (images/, optional masks/, pairs.txt, gt.json).
    pub capture: PathBuf,
    /// Output folder.
    #[arg(short, long)]
    pub output: PathBuf,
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
    #[arg(long, default_value_t = im360::sfm::features::detect::DetectOptions::default().contrast)]
    pub contrast: f32,
    /// No upsampled first octave: fewer, coarser features from about a
    /// quarter of the pixels; fewer pairs verify (docs/performance.md).
    #[arg(long)]
    pub no_upsample: bool,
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
    #[arg(long, default_value_t = DenseOptions::default().sweep_stride, value_parser = clap::value_parser!(u32).range(1..=2))]
    pub dense_stride: u32,
    /// Match only the INDEX-th of COUNT deterministic slices of the pairs
    /// (0 <= INDEX < COUNT) into OUT/pair_cache, and stop: COUNT such jobs,
    /// on as many machines, share one OUT, then one run without --shard
    /// (`match`, `sfm` or `run`) takes every pair from the cache and writes
    /// what an unsharded run writes
    #[arg(long, value_name = "INDEX/COUNT")]
    pub shard: Option<im360::sfm::pairs::Shard>,
    /// Pairs whose dense rounds share one batch of GPU dispatches (each
    /// round of every candidate pose of every pair in the batch at once);
    /// the results do not depend on it, the GPU's load and memory do
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub pair_batch: u32,
    /// Match every pair again, rather than take the pairs OUT/pair_cache
    /// holds (each batch of pairs is stored there as it is matched, so a
    /// stopped run resumes at the next batch), and extract every image's features again
    /// rather than take OUT/feature_cache's
    #[arg(long)]
    pub fresh: bool,
}

/// Angles that must be finite and not negative (clap parses "nan").
fn check_angles(a: &MatchArgs) -> Result<()> {
    for (flag, v) in [
        ("--full-parallax-deg", a.full_parallax_deg),
        ("--dense-fallback-deg", a.dense_fallback_deg),
        ("--ransac-deg", a.ransac_deg),
        ("--thin-dense-deg", a.thin_dense_deg),
        ("--thin-margin", a.thin_margin),
        ("--dense-skip-round-deg", a.dense_skip_round_deg),
    ] {
        if !v.is_finite() || v < 0.0 {
            bail!("{flag} {v}: give a finite angle of 0 degrees or more");
        }
    }
    if !(0.0..=1.0).contains(&a.dense_triage) {
        bail!("--dense-triage {}: give a share between 0 (every candidate matched to the end) and 1", a.dense_triage);
    }
    Ok(())
}

/// What a pair's outcome depends on besides its two images: every option
/// but where the capture and the outputs are and which pairs are matched.
fn cache_key(a: &MatchArgs, ctx: &GpuContext) -> String {
    let mut k = options(a);
    k.pairs = None;
    format!("{k:?}\n{}", device_key(ctx))
}

/// `a` without what does not change a result: where the capture and the
/// outputs are, and `--fresh`.
fn options(a: &MatchArgs) -> MatchArgs {
    let mut k = a.clone();
    k.capture = PathBuf::new();
    k.output = PathBuf::new();
    k.fresh = false;
    k.shard = None;
    k.pair_batch = 1;
    k
}

/// How this run opens its caches: shards share them with each other.
fn cache_mode(a: &MatchArgs, gpu: &GpuOptions) -> Mode {
    if a.shard.is_some() {
        Mode::Shared
    } else {
        Mode::fresh(fresh(a, gpu))
    }
}

/// Options that a shard cannot honour, refused before any work.
fn check_shard(a: &MatchArgs, gpu: &GpuOptions) -> Result<()> {
    let Some(s) = a.shard else { return Ok(()) };
    let shard = format!("--shard {}/{}", s.index, s.count);
    if a.matches.is_some() {
        bail!("{shard}: with --matches DIR the matches are imported, so there is nothing to split; leave --shard out");
    }
    if a.fresh {
        bail!(
            "{shard} with --fresh would empty caches that other shards are writing: remove {} and {} once, before starting the shards",
            a.output.join("pair_cache").display(),
            a.output.join("feature_cache").display()
        );
    }
    if gpu.wgsl_dir.is_some() {
        bail!("{shard}: kernels from --wgsl-dir are never cached, so a shard's matches would be lost; leave one of them out");
    }
    Ok(())
}

/// The device, in cache keys: kernels' float results differ between devices.
fn device_key(ctx: &GpuContext) -> String {
    format!("device {} ({:?}, driver {} {})", ctx.info.name, ctx.info.backend, ctx.info.driver, ctx.info.driver_info)
}

/// Caches are not used under --wgsl-dir: a swapped kernel can change
/// without its path changing, and its results are what is being tried.
fn fresh(a: &MatchArgs, gpu: &GpuOptions) -> bool {
    a.fresh || gpu.wgsl_dir.is_some()
}

fn image_identity(cap: &Capture, k: usize) -> String {
    let mask = cap.masks[k].as_ref().map(|m| format!(", mask {}", file_identity(m))).unwrap_or_default();
    format!("{}{mask}", file_identity(&cap.images[k]))
}

fn write_pair(path: &std::path::Path, a: &str, b: &str, m: &[PixelMatch]) -> Result<()> {
    let mut s = format!("# im360-gpu matches: xA yA xB yB confidence (ERP pixels)\npair {a} {b}\n");
    for x in m {
        s.push_str(&format!("{} {} {} {} {}\n", x.a[0], x.a[1], x.b[0], x.b[1], x.confidence));
    }
    im360::io::write_atomic(path, s.as_bytes())
}

fn stem(cap: &Capture, k: usize) -> String {
    cap.images[k].file_stem().unwrap().to_string_lossy().into_owned()
}

fn progress(len: usize, what: &str) -> indicatif::ProgressBar {
    indicatif::ProgressBar::new(len as u64).with_style(
        indicatif::ProgressStyle::with_template(&format!("{what} [{{bar:30}}] {{pos}}/{{len}} {{msg}}")).unwrap().progress_chars("=> "),
    )
}

/// Features of every image (written to OUT/features/; taken from
/// OUT/feature_cache where an entry of the same image and options is
/// there), and the dense working images.
fn extract_all(
    ctx: &GpuContext,
    cap: &Capture,
    a: &MatchArgs,
    mode: Mode,
    size: (u32, u32),
    needed: &[bool],
) -> Result<(Vec<Features>, Vec<Option<Raster>>)> {
    let mut fo = FeatureOptions::default();
    fo.detect.contrast = a.contrast;
    fo.upsample = !a.no_upsample;
    let (cache, _) = FeatureCache::open(&a.output.join("feature_cache"), &format!("{fo:?}\n{}", device_key(ctx)), mode)?;
    let bar = progress(needed.iter().filter(|n| **n).count(), "features");
    let mut feats = vec![];
    let mut working = vec![];
    let mut reused = 0;
    for (i, &need) in needed.iter().enumerate() {
        if !need {
            feats.push(Features::default());
            working.push(None);
            continue;
        }
        bar.set_message(cap.names[i].clone());
        let (img, masked) = cap.load(i)?;
        if (img.width, img.height) != size {
            bail!(
                "{}: is {}x{}, but {} is {}x{}; all panoramas of a capture must have one size",
                cap.images[i].display(),
                img.width,
                img.height,
                cap.names[0],
                size.0,
                size.1
            );
        }
        let (name, identity) = (stem(cap, i), image_identity(cap, i));
        let f = match cache.get(&name, &identity) {
            Some(f) => {
                reused += 1;
                f
            }
            None => {
                let f = im360::timing::time("features", || features::extract_gpu(ctx, &img, masked, &fo))?;
                cache.put(&name, &identity, &f)?;
                f
            }
        };
        if f.features.is_empty() {
            log::warn!("{}: no features found; it is left out of matching", cap.names[i]);
        }
        let mut txt = String::from("# x y scale angle face octave (ERP pixels, radians)\n");
        for k in &f.features {
            txt.push_str(&format!("{} {} {} {} {} {}\n", k.x, k.y, k.scale, k.angle, k.face, k.octave));
        }
        im360::io::write_atomic(&a.output.join("features").join(format!("{name}.txt")), txt.as_bytes())?;
        feats.push(f);
        let _w = im360::timing::span("working_images");
        working.push(if a.no_dense { None } else { Some(im360::resample::erp_downsample::to_width(ctx, &img, masked, a.dense_width)?) });
        bar.inc(1);
    }
    bar.finish_and_clear();
    if reused > 0 {
        log::info!("features of {reused} of {} images from {}", cap.names.len(), a.output.join("feature_cache").display());
    }
    Ok((feats, working))
}

/// Ground truth of a pair, when the capture has gt.json (and depth/ for true-match counts).
struct Truth {
    gt: GroundTruth,
    depth: Vec<Option<Vec<f32>>>,
}

impl Truth {
    fn load(cap: &Capture, size: (u32, u32)) -> Result<Option<Self>> {
        let p = cap.root.join("gt.json");
        if !p.is_file() {
            return Ok(None);
        }
        let gt = GroundTruth::load(&p)?;
        let mut depth = vec![];
        for k in 0..cap.names.len() {
            let d = cap.root.join("depth").join(format!("{}.exr", stem(cap, k)));
            depth.push(if d.is_file() {
                let (w, h, v) = im360::export::exr::read_channel(&d, "Z")?;
                ((w, h) == size).then_some(v)
            } else {
                None
            });
        }
        Ok(Some(Self { gt, depth }))
    }

    fn pair<'a>(&'a self, cap: &Capture, i: usize, j: usize, size: (u32, u32)) -> Option<PairTruth<'a>> {
        let pose = |n: &str| self.gt.images.iter().chain(&self.gt.test).find(|g| g.name == n).map(|g| g.pose());
        Some(PairTruth {
            erp: Erp::new(size.0, size.1),
            a: pose(&cap.names[i])?,
            b: pose(&cap.names[j])?,
            depth_a: self.depth[i].as_deref(),
        })
    }
}

/// Recall and precision of `--pairs auto`: against the paper's protocol
/// (CAPTURE/pairs.txt, when present) and against ground-truth covisibility
/// (depth maps: at least 5% of one image's points seen by the other).
fn retrieval_scores(
    cap: &Capture,
    tr: &Truth,
    candidates: &[(usize, usize)],
    verified: &[PairMatches],
    size: (u32, u32),
) -> Result<serde_json::Value> {
    use std::collections::BTreeSet;
    let cand: BTreeSet<(usize, usize)> = candidates.iter().map(|&(i, j)| (i.min(j), i.max(j))).collect();
    let ver: BTreeSet<(usize, usize)> = verified.iter().map(|p| (p.a.min(p.b), p.a.max(p.b))).collect();
    let mut out = json!({"candidates": cand.len(), "verified": ver.len()});
    let recall = |truth: &BTreeSet<(usize, usize)>, got: &BTreeSet<(usize, usize)>| {
        if truth.is_empty() {
            serde_json::Value::Null
        } else {
            json!(truth.intersection(got).count() as f64 / truth.len() as f64)
        }
    };
    let protocol = cap.root.join("pairs.txt");
    if protocol.is_file() {
        let p: BTreeSet<(usize, usize)> =
            pairs::load(&protocol, &cap.names, &cap.left_out())?.into_iter().map(|(i, j)| (i.min(j), i.max(j))).collect();
        out["protocol_pairs"] = json!(p.len());
        out["protocol_recall_candidates"] = recall(&p, &cand);
        out["protocol_recall_verified"] = recall(&p, &ver);
    }
    let n = cap.names.len();
    if tr.depth.iter().all(|d| d.is_some()) {
        let erp = Erp::new(size.0, size.1);
        let pose = |k: usize| tr.gt.images.iter().chain(&tr.gt.test).find(|g| g.name == cap.names[k]).map(|g| g.pose());
        let mut covisible = BTreeSet::new();
        for i in 0..n {
            for j in i + 1..n {
                let (Some(pi), Some(pj)) = (pose(i), pose(j)) else { continue };
                let (di, dj) = (tr.depth[i].as_deref().unwrap(), tr.depth[j].as_deref().unwrap());
                let f = im360::eval::matches::covisibility(&erp, &pi, di, &pj, dj, 8)
                    .max(im360::eval::matches::covisibility(&erp, &pj, dj, &pi, di, 8));
                if f >= 0.05 {
                    covisible.insert((i, j));
                }
            }
        }
        let precision = |got: &BTreeSet<(usize, usize)>| {
            if got.is_empty() {
                0.0
            } else {
                got.intersection(&covisible).count() as f64 / got.len() as f64
            }
        };
        out["covisible_pairs"] = json!(covisible.len());
        out["covisible_recall_candidates"] = recall(&covisible, &cand);
        out["covisible_recall_verified"] = recall(&covisible, &ver);
        out["precision_candidates"] = json!(precision(&cand));
        out["precision_verified"] = json!(precision(&ver));
    }
    Ok(out)
}

fn pose_json(p: &im360::scene::camera::Pose) -> serde_json::Value {
    json!({"qvec_wxyz": p.quaternion_wxyz(), "t": p.translation.to_array()})
}

fn distribution(scores: &[&MatchScore], f: impl Fn(&MatchScore) -> f64) -> serde_json::Value {
    let q = quartiles(&scores.iter().map(|s| f(s)).collect::<Vec<_>>());
    json!({"min": q[0], "q1": q[1], "median": q[2], "q3": q[3], "max": q[4]})
}

fn summary(scores: &[MatchScore]) -> serde_json::Value {
    let scores: Vec<&MatchScore> = scores.iter().collect();
    let scores = scores.as_slice();
    let raw: usize = scores.iter().map(|s| s.raw).sum();
    let good: usize = scores.iter().map(|s| s.consistent).sum();
    let truth: Option<usize> = scores.iter().map(|s| s.true_matches).sum();
    json!({
        "pairs": scores.len(), "raw": raw, "consistent": good, "inlier_ratio": if raw > 0 { good as f64 / raw as f64 } else { 0.0 },
        "true_matches": truth,
        "per_pair_raw": distribution(scores, |s| s.raw as f64),
        "per_pair_consistent": distribution(scores, |s| s.consistent as f64),
        "per_pair_inlier_ratio": distribution(scores, |s| s.inlier_ratio),
    })
}

/// Re-choose the pairs' poses so that triangles of pairs close (see
/// `im360::sfm::loops`); a pair that takes a pose dense matching had
/// rejected gets the dense matches that agree with it.
fn close_loops(
    ctx: &GpuContext,
    cap: &Capture,
    results: &mut [(usize, usize, PairResult)],
    working: &[Option<Raster>],
    d: &DenseOptions,
    opts: &MatcherOptions,
    size: (u32, u32),
) -> Result<()> {
    use im360::sfm::loops::{self, Candidate, LoopOptions, PairChoice};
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
                    r.dense = im360::sfm::dense::match_fixed(ctx, wa, wb, &p, d, size.0)?.matches;
                    let (mut b1, mut b2) = matcher::bearings(&r.dense, &erp);
                    b1.extend(u1.iter().zip(&r.sparse_verified).filter(|(_, k)| **k).map(|(u, _)| *u));
                    b2.extend(u2.iter().zip(&r.sparse_verified).filter(|(_, k)| **k).map(|(u, _)| *u));
                    let refined = match d.levelled {
                        true => {
                            let uo = UprightOptions { threshold_deg: opts.ransac.threshold_deg, min_inliers: 5, ..Default::default() };
                            upright::fit_levelled(&b1, &b2, upright::yaw_of(&p.rotation), 5.0, &uo).map_or(p, |f| f.0)
                        }
                        false => im360::sfm::relative_pose::refine(&p, &b1, &b2, opts.ransac.threshold_deg),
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
fn working_pair(working: &[Option<Raster>], i: usize, j: usize) -> Option<(&Raster, &Raster)> {
    working[i].as_ref().zip(working[j].as_ref())
}

/// The second try (`matcher::second_try`) for each failed pair whose images
/// lie in different components of the verified pairs' graph, in pair order;
/// a pair it verifies joins them before the next pair is judged. Results
/// are cached beside the first tries' (a failed second try too).
#[allow(clippy::too_many_arguments)]
fn second_tries(
    ctx: &GpuContext,
    cap: &Capture,
    results: &mut [(usize, usize, PairResult)],
    working: &[Option<Raster>],
    opts: &MatcherOptions,
    cache: &PairCache,
    identities: &[String],
    width: u32,
) -> Result<()> {
    if opts.thin.is_none() || opts.dense.is_none() {
        return Ok(());
    }
    let component = |results: &[(usize, usize, PairResult)]| {
        let edges = results.iter().filter(|(_, _, r)| r.is_verified() && !r.pure_rotation).map(|(i, j, _)| (*i, *j));
        let mut label = vec![0; cap.names.len()];
        for (c, members) in im360::sfm::mapper::components_of(cap.names.len(), edges).iter().enumerate() {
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

pub fn run(gpu: &GpuOptions, a: MatchArgs) -> Result<()> {
    let t0 = std::time::Instant::now();
    im360::timing::take();
    check_angles(&a)?;
    check_shard(&a, gpu)?;
    let cap = Capture::open(&a.capture)?;
    let (first, _) = cap.load(0)?;
    let size = (first.width, first.height);
    im360::io::create_dir(&a.output.join("matches"))?;
    im360::io::create_dir(&a.output.join("features"))?;
    let truth = Truth::load(&cap, size)?;
    let explicit = |f: &str| pairs::load(&PathBuf::from(f), &cap.names, &cap.left_out());
    let mut pair_list = match a.pairs.as_deref() {
        Some("auto") => vec![],
        Some("exhaustive") => pairs::exhaustive(cap.names.len()),
        Some(f) => explicit(f)?,
        None if cap.root.join("pairs.txt").is_file() => pairs::load(&cap.root.join("pairs.txt"), &cap.names, &cap.left_out())?,
        None => pairs::exhaustive(cap.names.len()),
    };
    let mut feature_counts: Vec<usize> = vec![];
    let mut results: Vec<(usize, usize, PairResult)> = vec![];
    if a.matches.is_some() && a.pairs.as_deref() == Some("auto") {
        bail!("--pairs auto selects pairs by matching images; with --matches DIR the pairs are the files in DIR, so leave --pairs out");
    }
    let pair_matches: Vec<PairMatches> = if let Some(dir) = &a.matches {
        external::load_dir(dir, &cap.names, size)?
    } else {
        let ctx = GpuContext::new(gpu)?;
        // A shard of known pairs needs only its own images; retrieval needs all.
        let needed: Vec<bool> = match (a.shard, a.pairs.as_deref()) {
            (Some(s), p) if p != Some("auto") => {
                let mut n = vec![false; cap.names.len()];
                for (i, j) in s.take(&pair_list) {
                    (n[i], n[j]) = (true, true);
                }
                n
            }
            _ => vec![true; cap.names.len()],
        };
        let (feats, working) = extract_all(&ctx, &cap, &a, cache_mode(&a, gpu), size, &needed)?;
        feature_counts = feats.iter().map(|f| f.features.len()).collect();
        let opts = MatcherOptions {
            ratio: a.ratio,
            ransac: RansacOptions { threshold_deg: a.ransac_deg, min_inliers: a.min_inliers, seed: a.seed, ..Default::default() },
            dense: (!a.no_dense).then_some(DenseOptions {
                grid: a.dense_grid,
                min_ncc: a.dense_ncc,
                rounds: a.dense_rounds,
                working_width: a.dense_width,
                min_matches: a.dense_min_matches,
                min_inlier_ratio: a.dense_min_ratio,
                fallback_threshold_deg: a.dense_fallback_deg,
                levelled: !a.no_upright,
                skip_round_deg: a.dense_skip_round_deg,
                sweep_stride: a.dense_stride,
                ..Default::default()
            }),
            triage_ratio: a.dense_triage,
            max_tilt_deg: (!a.no_upright).then_some(a.max_tilt_deg),
            upright_peaks: a.upright_peaks,
            full_parallax_deg: a.full_parallax_deg,
            thin: (a.thin_scan_min > 0).then_some(ThinPairOptions {
                scan_min_inliers: a.thin_scan_min,
                dense_threshold_deg: a.thin_dense_deg,
                margin: a.thin_margin,
            }),
            ..Default::default()
        };
        if a.pairs.as_deref() == Some("auto") {
            let sets: Vec<&Descriptors> = feats.iter().map(|f| &f.descriptors).collect();
            let _retrieval = im360::timing::span("retrieval");
            let vocab = retrieval::vocabulary(&ctx, &sets, a.vocabulary, 8, a.seed)?;
            let global = retrieval::global_descriptors(&ctx, &sets, &vocab)?;
            let cands = retrieval::candidates(&global, a.retrieval_k);
            let mut txt = String::from("# candidate pairs from VLAD retrieval: nameA nameB similarity\n");
            for (i, j, v) in &cands {
                txt.push_str(&format!("{} {} {v:.4}\n", cap.names[*i], cap.names[*j]));
            }
            im360::io::write_atomic(&a.output.join("pairs_candidates.txt"), txt.as_bytes())?;
            pair_list = cands.iter().map(|c| (c.0, c.1)).collect();
        }
        let cache_dir = a.output.join("pair_cache");
        let (cache, _) = PairCache::open(&cache_dir, &cache_key(&a, &ctx), cache_mode(&a, gpu))?;
        let todo = a.shard.map_or_else(|| pair_list.clone(), |s| s.take(&pair_list));
        let bar = progress(todo.len(), "matching");
        let mut reused = 0;
        let identities: Vec<String> = (0..cap.names.len()).map(|k| image_identity(&cap, k)).collect();
        // Results in the order of `todo`, whether cached or matched now.
        let mut slots: Vec<Option<PairResult>> = vec![None; todo.len()];
        let mut batch: Vec<usize> = vec![];
        for (k, &(i, j)) in todo.iter().enumerate() {
            if let Some(r) = cache.get(&stem(&cap, i), &stem(&cap, j), &[identities[i].clone(), identities[j].clone()]) {
                reused += 1;
                slots[k] = Some(r);
                bar.inc(1);
            } else {
                batch.push(k);
            }
            if batch.len() == a.pair_batch as usize || (k + 1 == todo.len() && !batch.is_empty()) {
                let names: Vec<String> = batch.iter().map(|&k| format!("{} {}", cap.names[todo[k].0], cap.names[todo[k].1])).collect();
                bar.set_message(names.join(", "));
                // The debug lines that follow are these pairs' (the bar is not in a log).
                log::debug!("pairs {}", names.join(", "));
                let inputs: Vec<PairInput> = batch
                    .iter()
                    .map(|&k| todo[k])
                    .map(|(i, j)| PairInput { fa: &feats[i], fb: &feats[j], working: working_pair(&working, i, j) })
                    .collect();
                for (&k, r) in batch.iter().zip(matcher::match_pairs(&ctx, &inputs, &opts)?) {
                    let (i, j) = todo[k];
                    cache.put(&stem(&cap, i), &stem(&cap, j), &[identities[i].clone(), identities[j].clone()], &r)?;
                    slots[k] = Some(r);
                    bar.inc(1);
                }
                batch.clear();
            }
        }
        results.extend(todo.iter().zip(slots).map(|(&(i, j), r)| (i, j, r.expect("every pair matched or cached"))));
        bar.finish_and_clear();
        if reused > 0 {
            eprintln!(
                "matching: {reused} of {} pairs taken from {} (matched by an earlier run; --fresh matches them again)",
                todo.len(),
                cache_dir.display()
            );
        }
        if let Some(s) = a.shard {
            println!(
                "shard {}/{}: {} of {} pairs matched into {} ({reused} were there already) in {:.1} s; when every shard is done, \
                 `match`, `sfm` or `run` without --shard on this output takes them from there",
                s.index,
                s.count,
                todo.len(),
                pair_list.len(),
                cache_dir.display(),
                t0.elapsed().as_secs_f64()
            );
            return Ok(());
        }
        if let Some(d) = &opts.dense {
            im360::timing::time("loops", || close_loops(&ctx, &cap, &mut results, &working, d, &opts, size))?;
        }
        im360::timing::time("second_try", || second_tries(&ctx, &cap, &mut results, &working, &opts, &cache, &identities, size.0))?;
        results.iter().filter(|(_, _, r)| r.is_verified()).map(|(i, j, r)| PairMatches { a: *i, b: *j, matches: r.verified() }).collect()
    };
    // Files of an earlier run into OUT/matches would read as this run's.
    for e in std::fs::read_dir(a.output.join("matches"))?.flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        if n.ends_with(".txt") && n.contains("--") {
            std::fs::remove_file(e.path())?;
        }
    }
    let mut verified_txt = String::from("# verified pairs: nameA nameB matches\n");
    for p in &pair_matches {
        verified_txt.push_str(&format!("{} {} {}\n", cap.names[p.a], cap.names[p.b], p.matches.len()));
    }
    im360::io::write_atomic(&a.output.join("pairs_verified.txt"), verified_txt.as_bytes())?;
    for p in &pair_matches {
        write_pair(
            &a.output.join("matches").join(format!("{}--{}.txt", stem(&cap, p.a), stem(&cap, p.b))),
            &cap.names[p.a],
            &cap.names[p.b],
            &p.matches,
        )?;
    }
    let (trk, stats) = tracks::build(&pair_matches, size, a.grid);
    let mut t = String::from("# one track per line: (image_name x y)...\n");
    for tr in &trk {
        for (k, (img, p)) in tr.observations.iter().enumerate() {
            t.push_str(&format!("{}{} {} {}", if k > 0 { " " } else { "" }, cap.names[*img], p[0], p[1]));
        }
        t.push('\n');
    }
    im360::io::write_atomic(&a.output.join("tracks.txt"), t.as_bytes())?;
    // The verified relative poses, for the mapper (`sfm` resumes from these files).
    let two_view: Vec<serde_json::Value> = results
        .iter()
        .filter_map(|(i, j, r)| {
            let p = r.pose?;
            Some(json!({
                "a": cap.names[*i], "b": cap.names[*j], "b_from_a": pose_json(&p), "support": r.verified().len(),
                "pure_rotation": r.pure_rotation, "second_try": r.thin,
            }))
        })
        .collect();
    im360::io::write_atomic(&a.output.join("two_view.json"), serde_json::to_string_pretty(&two_view)?.as_bytes())?;

    // Per pair and in distribution, against ground truth when the capture has it.
    let mut per_pair = vec![];
    let (mut sparse_s, mut inlier_s, mut dense_s, mut imported_s) = (vec![], vec![], vec![], vec![]);
    if let Some(tr) = &truth {
        for (i, j, r) in &results {
            let Some(pt) = tr.pair(&cap, *i, *j, size) else { continue };
            let (sp, inl, de) = (pt.score(&r.sparse), pt.score(&r.sparse_inliers()), pt.score(&r.dense));
            per_pair.push(json!({
                "a": cap.names[*i], "b": cap.names[*j], "sparse": sp, "verified": r.is_verified(), "dense_rejected": r.dense_rejected, "planar": r.planar, "pure_rotation": r.pure_rotation,
                "second_try": r.thin, "ransac_inliers": inl, "dense": de,
                "sparse_pose_error_deg": r.geometry.as_ref().map(|g| pt.pose_error_deg(&g.pose)),
                "pose_error_deg": r.pose.as_ref().map(|p| pt.pose_error_deg(p)),
                "rotation_error_deg": r.pose.as_ref().map(|p| pt.b.compose(&pt.a.inverse()).rotation_angle_to(p).to_degrees()),
                "baseline_m": (pt.a.center() - pt.b.center()).length(),
                "sparse_pose": r.geometry.as_ref().map(|g| pose_json(&g.pose)),
                "pose": r.pose.as_ref().map(pose_json),
                "gt_pose": pose_json(&pt.b.compose(&pt.a.inverse())),
            }));
            sparse_s.push(sp);
            if r.geometry.is_some() {
                inlier_s.push(inl);
            }
            if r.is_verified() && !a.no_dense {
                dense_s.push(de);
            }
        }
        for p in &pair_matches {
            if a.matches.is_some() {
                if let Some(pt) = tr.pair(&cap, p.a, p.b, size) {
                    let sc = pt.score(&p.matches);
                    per_pair.push(json!({"a": cap.names[p.a], "b": cap.names[p.b], "imported": sc}));
                    imported_s.push(sc);
                }
            }
        }
    }
    let verified = results.iter().filter(|(_, _, r)| r.is_verified()).count();
    let second_try = results.iter().filter(|(_, _, r)| r.thin).count();
    let retrieval_report = match (&truth, a.pairs.as_deref()) {
        (Some(tr), Some("auto")) => Some(retrieval_scores(&cap, tr, &pair_list, &pair_matches, size)?),
        _ => None,
    };
    if let Some(r) = &retrieval_report {
        println!("  retrieval: {}", serde_json::to_string(r)?);
    }
    let timings = im360::timing::take();
    for line in im360::timing::lines(&timings) {
        log::debug!("match time: {line}");
    }
    let report = json!({
        "retrieval": retrieval_report,
        "images": cap.names.len(), "features_per_image": feature_counts, "pairs": pair_list.len(),
        "verified_pairs": verified, "verified_on_second_try": second_try, "matched_pairs": pair_matches.len(),
        "tracks": stats.tracks, "mean_track_length": stats.mean_length, "track_conflicts": stats.conflicts,
        "seconds": t0.elapsed().as_secs_f64(),
        // Sub-stages by wall time; nested ones overlap (`dense` holds `dense.round_0`).
        "timings": timings,
        "gt": if truth.is_none() { serde_json::Value::Null } else { json!({
            "sparse": summary(&sparse_s), "ransac_inliers": summary(&inlier_s), "dense": summary(&dense_s),
            "imported": summary(&imported_s), "per_pair": per_pair,
        }) },
    });
    im360::io::write_atomic(&a.output.join("match_report.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    println!(
        "{} images, {} pairs ({} verified{}): {} tracks (mean length {:.2}) in {:.1} s -> {}",
        cap.names.len(),
        pair_list.len(),
        verified,
        if second_try > 0 { format!(", {second_try} on a second try") } else { String::new() },
        stats.tracks,
        stats.mean_length,
        t0.elapsed().as_secs_f64(),
        a.output.display()
    );
    if truth.is_some() {
        let line = |name: &str, v: &Vec<MatchScore>| {
            if v.is_empty() {
                return;
            }
            let q = |f: &dyn Fn(&MatchScore) -> f64| quartiles(&v.iter().map(f).collect::<Vec<_>>());
            let (raw, good) = (q(&|s| s.raw as f64), q(&|s| s.consistent as f64));
            let tot_raw: usize = v.iter().map(|s| s.raw).sum();
            let tot_good: usize = v.iter().map(|s| s.consistent).sum();
            let tot_true: Option<usize> = v.iter().map(|s| s.true_matches).sum();
            println!(
                "  {name:<15} {:>4} pairs  raw median {:>6.0} (q1 {:.0}, q3 {:.0})  consistent median {:>6.0}  total {tot_good}/{tot_raw} ({:.2}){}",
                v.len(),
                raw[2],
                raw[1],
                raw[3],
                good[2],
                if tot_raw > 0 { tot_good as f64 / tot_raw as f64 } else { 0.0 },
                tot_true.map(|t| format!("  true within 1 deg: {t}")).unwrap_or_default()
            );
        };
        line("sparse", &sparse_s);
        line("ransac inliers", &inlier_s);
        line("dense", &dense_s);
        line("imported", &imported_s);
    }
    // Last, so that a stopped run leaves no key for outputs it did not finish.
    im360::io::write_atomic(&a.output.join(OUTPUTS_KEY), outputs_key(&a, &cap).as_bytes())?;
    Ok(())
}

/// The file in OUT that says what its matches were made from.
const OUTPUTS_KEY: &str = "match_key.txt";

/// What the outputs of `match` depend on: the options, the pairs asked for
/// (a pairs file by its identity) and the images' identities.
fn outputs_key(a: &MatchArgs, cap: &Capture) -> String {
    let k = options(a);
    let pairs_file = match a.pairs.as_deref() {
        Some("auto") | Some("exhaustive") => None,
        Some(f) => Some(PathBuf::from(f)),
        None => Some(cap.root.join("pairs.txt")),
    };
    let images: Vec<String> = (0..cap.names.len()).map(|i| image_identity(cap, i)).collect();
    format!("{k:?}\npairs file: {}\nimages: {}\n", pairs_file.map_or("none".into(), |p| file_identity(&p)), images.join(", "))
}

/// Whether OUT holds the outputs of a finished `match` with these options,
/// pairs and images.
pub fn outputs_current(a: &MatchArgs, cap: &Capture) -> bool {
    std::fs::read_to_string(a.output.join(OUTPUTS_KEY)).is_ok_and(|k| k == outputs_key(a, cap))
}
