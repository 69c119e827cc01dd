//! The stages called from Rust, as a library user calls them: options from
//! their defaults or a config table, typed reports, and errors as values.

use im360::pipeline::posed::Poses;
use im360::pipeline::{geometry, matches, options, run, scene, sfm, texture, Context};
use im360::scene::capture::Capture;
use std::path::{Path, PathBuf};

mod common;
use common::Scratch;

fn tmp(tag: &str) -> Scratch {
    common::tmp("pipeline", tag)
}

/// A preset's capture, generated into `dir`, with these views only (all when empty).
fn generate(dir: &Path, preset: &str, views: &[&str], width: Option<u32>) -> Capture {
    let o = scene::Options { views: views.iter().map(|v| v.to_string()).collect(), width, ..Default::default() };
    let r = scene::run(&Context::new(dir), &scene::Spec::Preset(preset), &o).unwrap();
    assert_eq!(r.capture, dir);
    Capture::open(dir).unwrap()
}

/// The clap long names of `T`'s flags.
fn flags<T: clap::Args>() -> Vec<String> {
    let cmd = T::augment_args(clap::Command::new("t"));
    let mut v: Vec<String> = cmd.get_arguments().filter_map(|a| a.get_long().map(String::from)).collect();
    v.sort();
    v
}

fn keys<T: serde::Serialize + Default>() -> Vec<String> {
    let mut v = options::keys::<T>();
    v.sort();
    v
}

#[test]
fn every_config_key_is_its_flag_and_every_default_is_the_flags() {
    // A config key is the stage's long flag without the dashes, for every option.
    assert_eq!(keys::<matches::Options>(), flags::<matches::Options>());
    assert_eq!(keys::<sfm::Options>(), flags::<sfm::Options>());
    assert_eq!(keys::<geometry::Options>(), flags::<geometry::Options>());
    assert_eq!(keys::<texture::Options>(), flags::<texture::Options>());
    assert_eq!(keys::<scene::Options>(), flags::<scene::Options>());
    // An empty table is the defaults, which are the flags' own.
    let empty = toml::Table::new();
    let g: geometry::Options = options::from_table(&empty).unwrap();
    assert_eq!(format!("{g:?}"), format!("{:?}", geometry::Options::default()));
    assert_eq!((g.iterations, g.rays, g.prior_settings.width), (1000, 1024, 384));
    let s: sfm::Options = options::from_table(&"pair-batch = 3\nratio = 0.7\nrematch = true".parse().unwrap()).unwrap();
    assert_eq!((s.matching.pair_batch, s.matching.ratio, s.rematch), (3, 0.7, true));
    // Integers where a float is wanted, and a shard as the flag spells it.
    let m: matches::Options = options::from_table(&"ransac-deg = 1\nshard = \"1/4\"".parse().unwrap()).unwrap();
    assert_eq!((m.ransac_deg, m.shard.map(|s| (s.index, s.count))), (1.0, Some((1, 4))));
    // The views of a scene as the flag gives them, or as a list.
    for t in ["views = \"pano_006, pano_017\"", "views = [\"pano_006\", \"pano_017\"]"] {
        let s: scene::Options = options::from_table(&t.parse().unwrap()).unwrap();
        assert_eq!(s.views, ["pano_006", "pano_017"], "{t}");
    }
}

#[test]
fn the_shipped_configs_load() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap().flatten().filter(|e| e.path().extension().is_some_and(|x| x == "toml")) {
        run::Config::load(&e.path()).unwrap_or_else(|err| panic!("{}: {err:#}", e.path().display()));
        n += 1;
    }
    assert!(n >= 2, "configs/ holds {n} files");
}

#[test]
fn a_config_is_checked_whole_before_any_stage() {
    let c = run::Config::parse("[geometry]\niterations = 150\nprior-width = 128\n[texture]\ndiffuse-only = true\n").unwrap();
    assert_eq!((c.geometry.iterations, c.geometry.prior_settings.width, c.texture.diffuse_only), (150, 128, true));
    assert_eq!(c.sfm.matching.pair_batch, sfm::Options::default().matching.pair_batch);
    for (text, says) in [
        ("[texture]\niteratons = 5\n", "unknown key `iteratons`"),
        ("[sfm]\nmin-inliers = \"many\"\n", "min-inliers"),
        ("[textures]\niterations = 5\n", "no stage"),
        ("[geometry]\ncapture = \"x\"\n", "sets this itself"),
        ("[geometry]\nshard = \"0/2\"\n", "unknown key `shard`"),
        ("[geometry\n", "not TOML"),
        ("geometry = 3\n", "must be a table"),
        ("[sfm]\nshard = \"2/2\"\n", "INDEX/COUNT"),
        ("[sfm]\nshard = \"0/2\"\n", "[sfm]: --shard 0/2: sharding is for `im360-gpu match`"),
        ("[texture]\nsupersample = 0\n", "[texture]: --supersample 0"),
        // Pairs the flags' parser refuses together.
        ("[texture]\nablation = true\ndiffuse-only = true\n", "give one of them"),
        ("[geometry]\noccupancy = true\nfocus-samples = 8\n", "give one of them"),
        ("[sfm]\nno-upright = true\nmax-tilt-deg = 30\n", "give one of them"),
        ("[sfm]\nno-upright = true\nupright-descriptors = true\n", "give one of them"),
    ] {
        let e = format!("{:#}", run::Config::parse(text).unwrap_err());
        assert!(e.contains(says), "{text:?}: {e}");
    }
    // Values a stage would refuse late are refused by its options' check.
    let g = geometry::Options { beta_end: -1.0, ..Default::default() };
    assert!(g.validate().unwrap_err().to_string().contains("--beta-end"));
    let m = matches::Options { pair_batch: 65, ..Default::default() };
    assert!(m.validate().unwrap_err().to_string().contains("1 to 64"));
    let t = texture::Options { supersample: 9, ..Default::default() };
    assert!(t.validate().unwrap_err().to_string().contains("--supersample 9"));
}

/// The rotation and translation-direction errors, degrees, of the one
/// verified pair in `out/two_view.json` against `capture/gt.json`.
fn only_pair_error(capture: &Path, out: &Path) -> (f64, f64) {
    let gt = im360::scene::capture::gt::GroundTruth::load(&capture.join("gt.json")).unwrap();
    let pose_of = |name: &str| gt.images.iter().find(|i| i.name == name).unwrap_or_else(|| panic!("{name} not in gt.json")).pose();
    let pairs: Vec<matches::files::TwoView> = serde_json::from_slice(&std::fs::read(out.join("two_view.json")).unwrap()).unwrap();
    assert_eq!(pairs.len(), 1, "{pairs:?}");
    let est = pairs[0].b_from_a.pose();
    let truth = im360::scene::camera::relative(&pose_of(&pairs[0].a), &pose_of(&pairs[0].b));
    (est.rotation_angle_to(&truth).to_degrees(), est.translation.angle_between(truth.translation).to_degrees())
}

/// The real ZInD pair of `../shared/data/real` (or `$IM360_REAL_DATA`):
/// two levelled photos of a home 5 m apart, mostly white walls, whose
/// half-turn mirror pose out-matches the truth on sparse and dense counts.
/// `sfm` must find the true relative pose within the data's own targets
/// (rotation 2 degrees, translation direction 5). Skipped where the data is
/// not there, unless `IM360_REQUIRE_REAL_DATA` is set.
#[test]
fn sfm_finds_the_true_relative_pose_of_the_real_zind_pair() {
    let data = std::env::var_os("IM360_REAL_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real"))
        .join("zind_pair");
    if !data.join("gt.json").is_file() {
        assert!(std::env::var_os("IM360_REQUIRE_REAL_DATA").is_none(), "IM360_REQUIRE_REAL_DATA is set but {} is missing", data.display());
        eprintln!("{}: not there, the real pair is not tested", data.display());
        return;
    }
    let out = tmp("zind");
    let r = sfm::run(&Context::new(&out.0), &Capture::open(&data).unwrap(), &sfm::Options::default()).unwrap();
    let (rotation, direction) = only_pair_error(&data, &out.0);
    assert!(rotation < 2.0 && direction < 5.0, "rotation off by {rotation:.2} deg, direction by {direction:.2} deg");
    // Both images end in one model.
    assert_eq!((r.registered, r.images, r.models.len()), (2, 2, 1), "{r:?}");
    assert_eq!(r.matching.as_ref().map(|m| m.verified_pairs), Some(1));
}

/// `office`'s doorway into office_w2 (pano_006 in the corridor, pano_017
/// inside; 9 sparse inliers): the sparse start pose is 0.9 degrees of
/// rotation and 5 of direction off, too far for the dense matches it sweeps
/// to fit one pose within 0.5 degrees, and without the pair the office is
/// a separate model. The dense matcher's 1.5-degree first-round fallback
/// verifies it; with the fallback off it is not verified. Its direction
/// stays 4.8 degrees off (the baseline's elevation: the door frames what
/// the two share), so the bound is 8 degrees, far from a mirror pose's.
#[test]
fn sfm_verifies_a_thin_doorway_pair_whose_sparse_pose_is_rough() {
    let d = tmp("doorway");
    let cap = generate(&d.0.join("cap"), "office", &["pano_006", "pano_017"], None);
    // The second try for thin pairs verifies this pair too; it is off here
    // so that the test is the fallback's.
    let mut off = sfm::Options::default();
    (off.matching.dense_fallback_deg, off.matching.thin_scan_min) = (0.0, 0);
    let e = sfm::run(&Context::new(d.0.join("off")), &cap, &off).unwrap_err();
    assert!(format!("{e:#}").contains("no pair of images was verified"), "{e:#}");
    let out = d.0.join("on");
    let r = sfm::run(&Context::new(&out), &cap, &sfm::Options::default()).unwrap();
    assert_eq!(r.registered, 2);
    let (rotation, direction) = only_pair_error(&cap.root, &out);
    assert!(rotation < 2.0 && direction < 8.0, "rotation off by {rotation:.2} deg, direction by {direction:.2} deg");
}

/// `office_w4`'s only link to the corridor (pano_011 in the corridor,
/// pano_029 inside): 8 of its 44 sparse matches are true, so no upright
/// peak reaches the scan's 10 inliers and the first try offers no
/// candidate; without the pair office_w4 is a separate model. The pair
/// joins two parts of the pair graph, so it gets the second try (peaks of
/// 8, dense threshold 0.7 degrees), which verifies it: the true pose's
/// dense support is 2.0 times the next candidate's (a pose 109 degrees
/// away). Its pose is 2.1 degrees of rotation and 8.0 of direction off
/// (the matches crowd the door frame), so the bounds are 4 and 12, far
/// from every other candidate.
#[test]
fn sfm_verifies_a_doorway_pair_with_eight_true_sparse_matches_on_a_second_try() {
    let d = tmp("thin_doorway");
    let cap = generate(&d.0.join("cap"), "office", &["pano_011", "pano_029"], None);
    let mut off = sfm::Options::default();
    off.matching.thin_scan_min = 0;
    let e = sfm::run(&Context::new(d.0.join("off")), &cap, &off).unwrap_err();
    assert!(format!("{e:#}").contains("no pair of images was verified"), "{e:#}");
    let out = d.0.join("on");
    let r = sfm::run(&Context::new(&out), &cap, &sfm::Options::default()).unwrap();
    assert_eq!(r.matching.as_ref().map(|m| m.verified_on_second_try), Some(1), "{r:?}");
    let pairs: Vec<matches::files::TwoView> = serde_json::from_slice(&std::fs::read(out.join("two_view.json")).unwrap()).unwrap();
    assert!(pairs[0].second_try, "{pairs:?}");
    let (rotation, direction) = only_pair_error(&cap.root, &out);
    assert!(rotation < 4.0 && direction < 12.0, "rotation off by {rotation:.2} deg, direction by {direction:.2} deg");
}

/// Every file of `dir` (recursively) by its path under `dir`, with its bytes.
fn tree_bytes(dir: &Path) -> std::collections::BTreeMap<PathBuf, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                todo.push(p);
            } else {
                out.insert(p.strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn matched(ctx: &Context, cap: &Capture, o: &matches::Options) -> matches::Outcome {
    matches::run(ctx, cap, o).unwrap()
}

#[test]
fn match_in_three_shards_and_other_pair_batches_then_one_run_equals_an_unsharded_run_byte_for_byte() {
    let d = tmp("shards");
    let cap = generate(&d.0.join("cap"), "tiny", &[], Some(256));
    let whole = d.0.join("whole");
    let defaults = matches::Options::default();
    let matches::Outcome::Matched(w) = matched(&Context::new(&whole), &cap, &defaults) else { panic!("no shard asked for") };
    assert!(w.verified_pairs >= 4, "{w:?}");
    let sharded = Context::new(d.0.join("sharded"));
    // Each shard with its own batch of pairs per dispatch (the whole run's
    // is 8): a pair's result does not depend on the pairs matched with it.
    for (i, batch) in [1, 3, 2].into_iter().enumerate() {
        let o = matches::Options { shard: Some(format!("{i}/3").parse().unwrap()), pair_batch: batch, ..defaults.clone() };
        let matches::Outcome::Shard(r) = matched(&sharded, &cap, &o) else { panic!("a shard writes only its cache entries") };
        // The tiny capture's pairs.txt has 10 pairs: shards of 4, 3 and 3.
        assert_eq!((r.matched, r.pairs, r.reused), ([4, 3, 3][i], 10, 0), "{r:?}");
        assert!(!sharded.out().join("match_report.json").exists(), "a shard writes only its cache entries");
    }
    assert_eq!(std::fs::read_dir(sharded.out().join("pair_cache")).unwrap().count(), 10 + 1, "10 entries and key.txt");
    let matches::Outcome::Matched(_) = matched(&sharded, &cap, &defaults) else { panic!("no shard asked for") };
    let (a, b) = (tree_bytes(&whole), tree_bytes(sharded.out()));
    let outputs = |t: &std::collections::BTreeMap<PathBuf, Vec<u8>>| -> Vec<PathBuf> {
        t.keys()
            .filter(|p| {
                let cache = ["pair_cache", "pair_cache_level", "level_cache", "feature_cache"].iter().any(|c| p.starts_with(c));
                !cache && !p.ends_with("match_report.json")
            })
            .cloned()
            .collect()
    };
    assert_eq!(outputs(&a), outputs(&b));
    for p in outputs(&a) {
        assert!(a[&p] == b[&p], "{} differs between the sharded and the unsharded run", p.display());
    }
    // Shards that could not keep their work are refused before any work.
    let fresh = matches::Options { shard: Some("0/2".parse().unwrap()), fresh: true, ..defaults.clone() };
    assert!(matches::run(&Context::new(d.0.join("bad")), &cap, &fresh).err().unwrap().to_string().contains("--fresh"));
    // (The unsharded run added its second tries' entries.)
    let entries = || std::fs::read_dir(sharded.out().join("pair_cache")).unwrap().count();
    let before = entries();
    let other = matches::Options { shard: Some("0/2".parse().unwrap()), ratio: 0.7, ..defaults.clone() };
    let e = matches::run(&sharded, &cap, &other).err().unwrap();
    assert!(format!("{e:#}").contains("made with other options"), "{e:#}");
    assert_eq!(entries(), before, "the refusal removed nothing");
    let s = sfm::Options { matching: matches::Options { shard: Some("0/2".parse().unwrap()), ..defaults }, ..Default::default() };
    assert!(sfm::run(&sharded, &cap, &s).unwrap_err().to_string().contains("sharding is for `im360-gpu match`"));
}

/// The match stage's outputs (not its caches or report), by path.
fn match_outputs(out: &Path) -> std::collections::BTreeMap<PathBuf, Vec<u8>> {
    let keep = |p: &Path| ["tracks.txt", "two_view.json", "pairs_verified.txt"].iter().any(|f| p.ends_with(f)) || p.starts_with("matches");
    tree_bytes(out).into_iter().filter(|(p, _)| keep(p)).collect()
}

fn matched_report(ctx: &Context, cap: &Capture, o: &matches::Options) -> matches::Report {
    let matches::Outcome::Matched(r) = matched(ctx, cap, o) else { panic!("no shard asked for") };
    *r
}

#[test]
fn match_scores_against_ground_truth_resumes_from_its_caches_and_sfm_reuses_only_current_matches() {
    let d = tmp("match");
    let cap_dir = d.0.join("cap");
    generate(&cap_dir, "tiny", &[], Some(512));
    // A featureless panorama joins the capture: it is named and left out.
    image::RgbaImage::from_pixel(512, 256, image::Rgba([128, 128, 128, 255])).save(cap_dir.join("images/zz_blank.png")).unwrap();
    let cap = Capture::open(&cap_dir).unwrap();
    let ctx = Context::new(d.0.join("m"));
    let defaults = matches::Options::default();
    let r = matched_report(&ctx, &cap, &defaults);
    assert_eq!(r.featureless, ["zz_blank.png"]);
    assert_eq!(r.reused, matches::report::Reused::default(), "a first run computes everything");
    let gt = r.gt.as_ref().expect("the generated capture has gt.json");
    assert!(gt.sparse.raw > 0 && gt.sparse.inlier_ratio > 0.3, "{gt:?}");
    // Verified pairs get dense matches, most of them on the true epipolar
    // geometry. One pixel of this 512x256 capture is 0.7 degrees, so the
    // 0.5-degree consistency test is sub-pixel here (0.77 measured); at
    // 1024x512 (`apartment`) the ratio is 0.94.
    assert!(r.verified_pairs > 0, "{r:?}");
    assert!(gt.dense.consistent > 3 * gt.sparse.consistent && gt.dense.inlier_ratio > 0.7, "{gt:?}");
    // Each pair is kept in pair_cache/ as it is matched: a run that finds
    // them (one stopped part way) matches only the others, and ends with
    // exactly the outputs of a run that matched them all.
    let cached = || -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(ctx.out().join("pair_cache"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "bin"))
            .collect();
        v.sort();
        v
    };
    assert_eq!(cached().len(), r.pairs, "one cache entry per pair");
    let first = match_outputs(ctx.out());
    std::fs::remove_file(&cached()[r.pairs / 2]).unwrap();
    let again = matched_report(&ctx, &cap, &defaults);
    // Features come from feature_cache/ (the blank image's empty set too).
    assert_eq!(again.reused, matches::report::Reused { features: 8, pairs: r.pairs - 1 });
    assert_eq!(again.featureless, ["zz_blank.png"]);
    assert!(match_outputs(ctx.out()) == first, "a resumed match differs from an uninterrupted one");
    // A capture moved with `mv` keeps its caches: names, sizes and times
    // identify the images, not their paths.
    let moved = d.0.join("cap_moved");
    std::fs::rename(&cap_dir, &moved).unwrap();
    let r_moved = matched_report(&ctx, &Capture::open(&moved).unwrap(), &defaults);
    std::fs::rename(&moved, &cap_dir).unwrap();
    assert_eq!(r_moved.reused.pairs, r.pairs);
    assert!(match_outputs(ctx.out()) == first);
    // Other options make other pairs: the copied cache is emptied, not misread.
    let other = Context::new(d.0.join("m_other"));
    std::fs::create_dir_all(other.out().join("pair_cache")).unwrap();
    for f in std::fs::read_dir(ctx.out().join("pair_cache")).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, other.out().join("pair_cache").join(f.file_name().unwrap())).unwrap();
    }
    let r_other = matched_report(&other, &cap, &matches::Options { ratio: 0.7, no_dense: true, ..defaults.clone() });
    assert_eq!(r_other.reused.pairs, 0);
    let key = std::fs::read_to_string(other.out().join("pair_cache/key.txt")).unwrap();
    assert!(key.contains("ratio: 0.7") && key != std::fs::read_to_string(ctx.out().join("pair_cache/key.txt")).unwrap(), "{key}");
    // The written matches re-import as external matches, with the same tracks.
    let imported = matches::Options { matches: Some(ctx.out().join("matches")), ..defaults.clone() };
    assert_eq!(matched_report(&Context::new(d.0.join("m2")), &cap, &imported).tracks, r.tracks);
    // sfm reuses the current matches, names the image it could not register.
    let s = sfm::run(&ctx, &cap, &sfm::Options::default()).unwrap();
    assert_eq!(s.matches, sfm::MatchSource::Reused);
    assert!(s.registered >= 2 && s.unregistered.iter().any(|n| n == "zz_blank.png"), "{s:?}");
    // With other pairs it matches again (each pair from the cache) rather
    // than map the old ones; with the same pairs again it reuses them.
    let sub = d.0.join("pairs_sub.txt");
    let protocol = std::fs::read_to_string(cap_dir.join("pairs.txt")).unwrap();
    std::fs::write(&sub, protocol.lines().take(3).map(|l| format!("{l}\n")).collect::<String>()).unwrap();
    let three =
        sfm::Options { matching: matches::Options { pairs: Some(sub.display().to_string()), ..defaults.clone() }, ..Default::default() };
    let s3 = sfm::run(&ctx, &cap, &three).unwrap();
    assert_eq!(s3.matches, sfm::MatchSource::Stale);
    let m3 = s3.matching.as_ref().expect("it matched");
    assert_eq!((m3.pairs, m3.reused.pairs), (3, 3), "{m3:?}");
    assert_eq!(sfm::run(&ctx, &cap, &three).unwrap().matches, sfm::MatchSource::Reused);
    // The model is this capture's: a stage given another capture refuses it.
    let other = generate(&d.0.join("other"), "tiny", &["pano_000", "pano_001"], Some(64));
    let e = geometry::run(&ctx, &other, Poses::Sfm, &Default::default()).unwrap_err();
    assert!(format!("{e:#}").contains("the model was made from another capture"), "{e:#}");
    // Automatic pairs: retrieval's candidates, then verification, scored
    // against the capture's protocol pairs.
    let auto = matches::Options { pairs: Some("auto".into()), no_dense: true, retrieval_k: 3, ..defaults };
    let ra = matched_report(&Context::new(d.0.join("m4")), &cap, &auto);
    let rec = ra.retrieval.as_ref().and_then(|x| x.protocol_recall_candidates.flatten()).expect("scored against pairs.txt");
    assert!(rec > 0.5, "{ra:?}");
    assert!(d.0.join("m4/pairs_candidates.txt").is_file());
}

#[test]
fn captures_with_nothing_to_map_and_bad_pair_requests_are_refused_with_the_reason() {
    let d = tmp("nothing");
    let tiny = generate(&d.0.join("cap"), "tiny", &["pano_000", "pano_001"], Some(512));
    let capture = |name: &str, images: [image::RgbaImage; 2]| -> Capture {
        let dir = d.0.join(name);
        std::fs::create_dir_all(dir.join("images")).unwrap();
        for (n, im) in ["a.png", "b.png"].iter().zip(images) {
            im.save(dir.join("images").join(n)).unwrap();
        }
        Capture::open(&dir).unwrap()
    };
    let sfm_error =
        |cap: &Capture, out: &str| format!("{:#}", sfm::run(&Context::new(d.0.join(out)), cap, &sfm::Options::default()).unwrap_err());
    // All-black panoramas: no features, so nothing can be mapped.
    let black = || image::RgbaImage::from_pixel(512, 256, image::Rgba([0, 0, 0, 255]));
    let e = sfm_error(&capture("black", [black(), black()]), "mb");
    assert!(e.contains("no pair of images was verified"), "{e}");
    // A panorama and the same panorama turned by 90 degrees (a circular
    // shift of its columns): a pure rotation, flagged, with nothing to map.
    let src = image::open(&tiny.images[0]).unwrap().to_rgba8();
    let turned = image::RgbaImage::from_fn(src.width(), src.height(), |x, y| *src.get_pixel((x + src.width() / 4) % src.width(), y));
    let e = sfm_error(&capture("rot", [src, turned]), "mr");
    assert!(e.contains("pure rotations"), "{e}");
    let pairs: Vec<matches::files::TwoView> = serde_json::from_slice(&std::fs::read(d.0.join("mr/two_view.json")).unwrap()).unwrap();
    assert!(pairs[0].pure_rotation, "{pairs:?}");
    // A pairs file naming an unknown image: the error names the line.
    let list = d.0.join("pairs.txt");
    std::fs::write(&list, "pano_000.png pano_001.png\npano_000.png nobody.png\n").unwrap();
    let o = matches::Options { pairs: Some(list.display().to_string()), ..Default::default() };
    let e = format!("{:#}", matches::run(&Context::new(d.0.join("m3")), &tiny, &o).err().unwrap());
    assert!(e.contains("pairs.txt:2") && e.contains("nobody.png"), "{e}");
    // Retrieval chooses the pairs; imported matches are their own pairs.
    let o = matches::Options { pairs: Some("auto".into()), matches: Some(d.0.join("m/matches")), ..Default::default() };
    let e = format!("{:#}", matches::run(&Context::new(d.0.join("m6")), &tiny, &o).err().unwrap());
    assert!(e.contains("--pairs auto") && e.contains("--matches"), "{e}");
}

/// Small geometry options: a few steps of few rays on a coarse grid.
fn small_geometry(iterations: usize, levels: u32) -> geometry::Options {
    geometry::Options { iterations, rays: 64, samples: 16, face_size: 16, log2_table: 12, voxel: 0.1, levels, ..Default::default() }
}

#[test]
fn geometry_trains_on_ground_truth_poses_writes_a_mesh_and_resumes() {
    let d = tmp("geometry");
    let cap = generate(&d.0.join("tiny"), "tiny", &[], Some(64));
    let ctx = Context::new(d.0.join("out"));
    // The capture's own depth/ and normals/ are priors in the documented layout.
    let first = geometry::Options {
        priors: Some(cap.root.clone()),
        checkpoint_every: 3,
        ssi_weight: 0.1,
        patch: 4,
        occupancy: true,
        occupancy_warmup: 2,
        occupancy_every: 2,
        occupancy_res: 16,
        ..small_geometry(6, 4)
    };
    let r = geometry::run(&ctx, &cap, Poses::Gt, &first).unwrap();
    assert_eq!(r.iterations, 6, "{r:?}");
    // Six 16x16 faces per panorama, the paper's views.
    assert_eq!(r.rays % (6 * 16 * 16), 0, "{r:?}");
    assert!(r.views.starts_with("Cube"), "{r:?}");
    for loss in [r.final_depth_l1, r.final_depth_ssi, r.final_normal] {
        assert!(loss.unwrap() > 0.0, "{r:?}");
    }
    assert!(r.occupied_fraction.is_some_and(|f| f > 0.0 && f <= 1.0), "{r:?}");
    let written: serde_json::Value = serde_json::from_slice(&std::fs::read(ctx.out().join("geometry/report.json")).unwrap()).unwrap();
    assert_eq!(written["iterations"], 6);
    assert_eq!(im360::export::ply::read(&r.mesh).unwrap().faces.len(), r.faces);
    // The same options again resume from the checkpoint at the last step: nothing to train.
    let r = geometry::run(&ctx, &cap, Poses::Gt, &first).unwrap();
    assert_eq!((r.iterations, r.resumed_from_step, r.final_color_l1), (6, Some(6), None));
    // Other options (more steps too) are not resumed: the checkpoint was made for other inputs.
    let longer = geometry::Options { iterations: 8, ..first.clone() };
    let r = geometry::run(&ctx, &cap, Poses::Gt, &longer).unwrap();
    assert_eq!((r.iterations, r.resumed_from_step), (8, None));
    let r = geometry::run(&ctx, &cap, Poses::Gt, &geometry::Options { no_priors: true, ..small_geometry(8, 3) }).unwrap();
    assert_eq!((r.iterations, r.resumed_from_step), (8, None));
    // Without a model or with a missing prior: an error saying what to do.
    let e = geometry::run(&Context::new(d.0.join("none")), &cap, Poses::Sfm, &small_geometry(8, 4)).unwrap_err();
    assert!(format!("{e:#}").contains("run `im360-gpu sfm` first, or pass --gt"), "{e:#}");
    let missing = geometry::Options { force: true, priors: Some(d.0.clone()), ..small_geometry(8, 4) };
    assert!(format!("{:#}", geometry::run(&ctx, &cap, Poses::Gt, &missing).unwrap_err()).contains("no depth prior for"));
    // Numbers that would only fail after the training are refused first.
    for (o, says) in [
        (geometry::Options { beta_end: 0.0, ..small_geometry(8, 4) }, "must both be positive"),
        (geometry::Options { focus_width: -1.0, ..small_geometry(8, 4) }, "--focus-width must be a positive number"),
        (geometry::Options { lr: f32::NAN, ..small_geometry(8, 4) }, "--lr must be a positive number"),
        (geometry::Options { normal_weight: -0.5, ..small_geometry(8, 4) }, "--normal-weight must be zero or positive"),
        // A step whose buffers no binding holds (lavapipe: 128 MiB), before the priors.
        (geometry::Options { rays: 16384, samples: 256, ..small_geometry(8, 4) }, "MiB this GPU binds"),
    ] {
        let e = geometry::run(&ctx, &cap, Poses::Gt, &geometry::Options { force: true, ..o }).unwrap_err();
        assert!(e.to_string().contains(says), "{e:#}");
    }
}

#[test]
fn priors_by_multi_view_stereo_are_written_scored_and_used_by_geometry() {
    use im360::pipeline::{posed::Poses, priors};
    let d = tmp("priors");
    let cap = generate(&d.0.join("tiny"), "tiny", &[], Some(128));
    let ctx = Context::new(d.0.join("out"));
    let r = priors::run(&ctx, &cap, Poses::Gt, &priors::Options::default()).unwrap();
    assert!(!r.views.is_empty() && (r.width, r.height) == (128, 64), "{r:?}");
    for v in &r.views {
        let stem = v.name.trim_end_matches(".png");
        let (w, h, z) = im360::export::exr::read_channel(&ctx.out().join("priors/depth").join(format!("{stem}.exr")), "Z").unwrap();
        assert_eq!((w, h), (128, 64));
        assert_eq!(z.iter().filter(|d| **d > 0.0).count(), v.stereo_pixels + v.planar_pixels + v.sparse_pixels);
        assert!(ctx.out().join("priors/normals").join(format!("{stem}.exr")).is_file());
    }
    // Measured on this 128-wide scene: 45% complete, 20% within 2% (a
    // random depth would put about 1% there).
    let acc = r.mean_accuracy.unwrap();
    assert!(acc.completeness > 0.2 && acc.within_2pct > 0.1 && acc.median_abs < 1.0, "{acc:?}");
    // geometry finds them in OUT/priors and does not make them again.
    let before = std::fs::metadata(ctx.out().join("priors/report.json")).unwrap().modified().unwrap();
    let o = geometry::Options {
        iterations: 2,
        rays: 32,
        samples: 8,
        views: geometry::Views::Erp,
        ray_width: 32,
        levels: 2,
        log2_table: 10,
        voxel: 0.2,
        ..Default::default()
    };
    let g = geometry::run(&ctx, &cap, Poses::Gt, &o).unwrap();
    assert!(g.priors.as_deref().unwrap().ends_with("priors"), "{g:?}");
    assert_eq!(std::fs::metadata(ctx.out().join("priors/report.json")).unwrap().modified().unwrap(), before);
}

/// An sfm model is in a frame of its own: here the truth's, halved and
/// turned, with points at true depths. The priors take sparse depths from
/// its points, and score their depths after aligning the frame to the truth.
#[test]
fn priors_under_sfm_poses_use_the_models_points_and_are_scored_in_the_truths_frame() {
    use glam::{DMat3, DVec3};
    use im360::pipeline::priors;
    use im360::scene::camera::{Erp, Pose};
    use im360::scene::colmap::{ColmapCamera, ColmapImage, ColmapModel, ColmapPoint};
    let d = tmp("priors-sfm");
    let cap = generate(&d.0.join("tiny"), "tiny", &[], Some(128));
    let gt = im360::scene::capture::gt::GroundTruth::load(&cap.root.join("gt.json")).unwrap();
    // x_truth = s R x_model + c
    let (s, r, c) = (2.0, DMat3::from_rotation_y(0.4) * DMat3::from_rotation_x(0.05), DVec3::new(0.3, -0.2, 1.0));
    let erp = Erp::new(128, 64);
    let mut model = ColmapModel { cameras: vec![ColmapCamera::erp(1, 128, 64)], ..Default::default() };
    for (k, g) in gt.images.iter().enumerate() {
        let p = g.pose();
        let pose = Pose::new(p.rotation * r, (p.rotation * c + p.translation) / s);
        let stem = g.name.trim_end_matches(".png");
        let (w, _, z) = im360::export::exr::read_channel(&cap.root.join("depth").join(format!("{stem}.exr")), "Z").unwrap();
        let mut points2d = vec![];
        for px in (0..w * w / 2).step_by(37).filter(|&q| z[q as usize] > 0.0) {
            let (x, y) = ((px % w) as f64 + 0.5, (px / w) as f64 + 0.5);
            let world = p.center() + p.rotation.transpose() * erp.pixel_to_bearing(x, y) * z[px as usize] as f64;
            let xyz = (r.transpose() * (world - c) / s).to_array();
            points2d.push(([x, y], Some(model.points.len())));
            model.points.push(ColmapPoint { xyz, rgb: [0, 0, 0], error: 0.0, track: vec![(k, points2d.len() - 1)] });
        }
        model.images.push(ColmapImage { id: k as u32 + 1, camera_id: 1, name: g.name.clone(), pose, points2d });
    }
    let ctx = Context::new(d.0.join("out"));
    im360::export::colmap::write_text(&ctx.out().join("sfm"), &model).unwrap();
    let rs = priors::run(&ctx, &cap, Poses::Sfm, &priors::Options::default()).unwrap();
    assert!(rs.sparse_pixels > 0, "{rs:?}");
    let a = rs.alignment.as_ref().expect("aligned to gt.json");
    assert!((a.scale - s).abs() < 1e-6 && a.rms_centre_error_m < 1e-6, "{a:?}");
    // Scored in metres, as under the true poses (unscaled, a depth halved
    // would put next to none within 2%).
    let acc = rs.mean_accuracy.unwrap();
    // The frame is turned by 23 degrees: unturned normals would be that far off.
    assert!(acc.within_2pct > 0.1 && acc.median_abs < 1.0 && acc.normal_median_deg < 10.0, "{acc:?}");
    assert!(rs.to_string().contains("aligned to the truth's"), "{rs}");
    // Geometry on those priors refines the poses, writes them beside the
    // model, and the texture takes them; without refinement it takes the model's.
    use im360::pipeline::posed::Posed;
    let o = geometry::Options { refine_poses: geometry::RefinePoses::Sfm, pose_start: 0.0, pose_every: 2, ..small_geometry(12, 4) };
    let g = geometry::run(&ctx, &cap, Poses::Sfm, &o).unwrap();
    let p = g.pose_refinement.as_ref().expect("sfm poses refined");
    assert_eq!(p.per_view.len(), gt.images.len());
    assert_eq!((p.per_view[0].metres, p.per_view[0].degrees), (0.0, 0.0), "the first panorama holds the frame");
    assert!(p.before.is_some() && p.after.is_some(), "scored against gt.json: {p:?}");
    let sfm = Posed::load(ctx.out(), &cap, Poses::Sfm, 0.0).unwrap();
    let refined = Posed::load(ctx.out(), &cap, Poses::Sfm, 0.0).unwrap().refined(ctx.out(), &cap).unwrap();
    let written = im360::export::colmap::read_poses(&ctx.out().join(geometry::poses::DIR)).unwrap();
    for ((i, pose), im) in refined.poses.iter().zip(&written.images) {
        assert_eq!(cap.names[*i], im.name);
        assert!((pose.center() - im.pose.center()).length() < 1e-9);
    }
    assert_ne!(refined.id, sfm.id, "the texture's fingerprint follows the refined poses");
    geometry::run(&ctx, &cap, Poses::Sfm, &geometry::Options { refine_poses: geometry::RefinePoses::Off, ..o }).unwrap();
    let unrefined = Posed::load(ctx.out(), &cap, Poses::Sfm, 0.0).unwrap().refined(ctx.out(), &cap).unwrap();
    assert_eq!(unrefined.id, sfm.id, "geometry without refinement leaves the model's poses to the texture");
    // The texture aligns the poses too where asked: written beside the
    // model, with how far each moved and the error before and after.
    let t = texture::Options { atlas_size: 256, iterations: 12, view_size: Some(32), align_poses: true, ..Default::default() };
    let r = texture::run(&ctx, &cap, Poses::Sfm, &t).unwrap();
    let p = r.pose_refinement.as_ref().expect("poses aligned");
    assert_eq!(p.per_view.len(), gt.images.len());
    assert!(p.before.is_some() && p.after.is_some(), "scored against gt.json: {p:?}");
    let written = im360::export::colmap::read_poses(&ctx.out().join(texture::POSES_DIR)).unwrap();
    assert_eq!(written.images.len(), gt.images.len());
    assert!(r.to_string().contains("poses aligned"), "{r}");
    // Without the flag, nothing is aligned.
    let r = texture::run(&ctx, &cap, Poses::Sfm, &texture::Options { align_poses: false, ..t.clone() }).unwrap();
    assert!(r.pose_refinement.is_none() && r.mesh_refinement.is_none());
    assert!(!ctx.out().join("texture").join(texture::REFINED_MESH).exists());
    // The texture refines the mesh where asked: written beside the
    // texture, with how far it moved; the glTF holds the refined mesh.
    let r = texture::run(&ctx, &cap, Poses::Sfm, &texture::Options { align_poses: false, refine_mesh: true, ..t }).unwrap();
    let m = r.mesh_refinement.expect("mesh refined");
    assert!(m.steps > 0 && m.max_offset > 0.0 && m.max_offset <= 4.0 * m.mean_edge, "{m:?}");
    let refined = im360::export::ply::read(&ctx.out().join("texture").join(texture::REFINED_MESH)).unwrap();
    let given = im360::export::ply::read(&ctx.out().join("geometry/mesh.ply")).unwrap();
    assert_eq!(refined.faces.len(), r.faces);
    assert!(refined.vertices.len() <= given.vertices.len());
    assert!(r.to_string().contains("mesh refined"), "{r}");
}

#[test]
fn texture_bakes_the_ground_truth_mesh_scores_held_out_views_and_renders_it() {
    use im360::pipeline::{posed::Poses, render};
    let d = tmp("texture");
    let cap = generate(&d.0.join("tiny"), "tiny", &[], Some(128));
    let ctx = Context::new(d.0.join("out"));
    let mesh = cap.root.join("mesh_gt.ply");
    let o = texture::Options {
        mesh: Some(mesh.clone()),
        atlas_size: 256,
        level: true,
        iterations: 24,
        view_size: Some(32),
        ablation: true,
        ..Default::default()
    };
    let r = texture::run(&ctx, &cap, Poses::Gt, &o).unwrap();
    assert!(r.charts >= 6 && r.faces_without_view == 0, "{r:?}");
    assert!(r.seam_levelling.is_some(), "{r:?}");
    // Both held-out views rendered and scored: the exact mesh and poses
    // give a close likeness even at 128 x 64.
    assert_eq!(r.test_views.len(), 2, "{r:?}");
    assert!(r.test_psnr.unwrap() > 20.0, "{r:?}");
    let dir = ctx.out().join("texture");
    for f in ["mesh.glb", "mesh.obj", "mesh.mtl", "atlas.png", "renders/test_000.png", "appearance.json", "diffuse.exr", "specular.exr"] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    // The ablation: the initial texture, diffuse-only and diffuse + specular
    // optimisations, each scored; the last is the model written.
    assert_eq!(r.model, "diffuse_specular");
    for stage in ["texrecon", "diffuse", "diffuse_specular"] {
        assert!(r.stages[stage].test_psnr.unwrap() > 15.0, "{stage}: {r:?}");
    }
    let opt = r.stages["diffuse_specular"].optimisation.as_ref().unwrap();
    assert!(opt.iterations == 24 && opt.iterations_per_second > 0.0 && opt.loss.len() == 1, "{opt:?}");
    assert_eq!(image::open(dir.join("atlas.png")).unwrap().width(), 256);
    let g = gltf::Gltf::open(dir.join("mesh.glb")).unwrap();
    assert!(g.materials().next().unwrap().pbr_metallic_roughness().base_color_texture().is_some());
    // `render` reads the model back and draws it from a test view's pose,
    // as a panorama and as a pinhole view.
    let gt = im360::scene::capture::gt::GroundTruth::load(&cap.root.join("gt.json")).unwrap();
    let pose = gt.test[0].pose();
    let png = d.0.join("render.png");
    let ro = render::Options { output: png.clone(), erp_width: 128, ..Default::default() };
    let rr = render::run(&ctx, &pose, &ro).unwrap();
    assert!((rr.width, rr.height, rr.panorama, rr.specular) == (128, 64, true, true), "{rr:?}");
    // The same pose and size as the scored render: the same image.
    let (img, scored) = (image::open(&png).unwrap().to_rgba8(), image::open(dir.join("renders/test_000.png")).unwrap().to_rgba8());
    let diff =
        img.pixels().zip(scored.pixels()).map(|(a, b)| (0..3).map(|k| (a[k] as i32 - b[k] as i32).abs()).max().unwrap()).max().unwrap();
    assert!(diff <= 1, "render differs from the scored view by {diff}/255");
    let pin = render::run(&ctx, &pose, &render::Options { pinhole: Some("40x30".into()), ..ro.clone() }).unwrap();
    assert_eq!((pin.width, pin.height, pin.panorama), (40, 30, false));
    assert!(render::run(&Context::new(d.0.join("nowhere")), &pose, &ro).unwrap_err().to_string().contains("run `im360-gpu texture` first"));
    assert!(render::parse_pose("1,0,0").unwrap_err().to_string().contains("seven"));
    // Without a mesh, with bad numbers, or with SfM poses that do not exist: an error saying what to do.
    let bad = |o: texture::Options| format!("{:#}", texture::run(&ctx, &cap, Poses::Gt, &o).unwrap_err());
    assert!(bad(texture::Options::default()).contains("no mesh to texture"));
    let with_mesh = texture::Options { mesh: Some(mesh.clone()), ..Default::default() };
    for (o, says) in [
        (texture::Options { lambda: -1.0, ..with_mesh.clone() }, "--lambda must be zero or positive"),
        (texture::Options { mlp_lr: 0.0, ..with_mesh.clone() }, "--mlp-lr must be positive"),
        (texture::Options { batch: 0, ..with_mesh.clone() }, "--batch must be at least 1"),
        (texture::Options { supersample: 0, ..with_mesh.clone() }, "1 to 4"),
        // An atlas whose texels no binding holds (lavapipe: 128 MiB, 2896 a side).
        (texture::Options { atlas_size: 8192, ..with_mesh.clone() }, "at most"),
        (texture::Options { atlas_size: 65536, ..with_mesh.clone() }, "--atlas-size 65536: give 8 to 16384"),
        (texture::Options { max_faces: 0, ..with_mesh.clone() }, "--max-faces must be at least 1"),
        (texture::Options { refine_mesh: true, mesh_every: 0, ..with_mesh.clone() }, "--mesh-every"),
    ] {
        assert!(bad(o).contains(says), "{says}");
    }
    let e = texture::run(&ctx, &cap, Poses::Sfm, &with_mesh).unwrap_err();
    assert!(format!("{e:#}").contains("run `im360-gpu sfm` first, or pass --gt"), "{e:#}");
    assert!(render::run(&ctx, &pose, &render::Options { supersample: 9, ..ro }).unwrap_err().to_string().contains("--supersample 9"));
}

/// A run small enough for a test: a few geometry steps and texture iterations.
const SMALL_RUN: &str = "[geometry]\niterations = 6\nrays = 64\nsamples = 16\nface-size = 16\nlog2-table = 12\nvoxel = 0.1\n\n\
     [texture]\niterations = 4\nview-size = 16\natlas-size = 128\nmip-levels = 2\nmax-faces = 400\n";

fn reused(r: &run::Report) -> Vec<(&'static str, bool)> {
    r.stages.iter().map(|s| (s.name, s.reused)).collect()
}

#[test]
fn a_run_reuses_only_outputs_made_from_its_inputs_and_a_stage_refuses_another_captures() {
    let d = tmp("bound");
    generate(&d.0.join("a"), "tiny", &[], Some(64));
    // Another capture of the same names and poses: the same home rendered
    // with one ray a pixel, so other pixels.
    let b = scene::Options { width: Some(64), supersample: Some(1), ..Default::default() };
    scene::run(&Context::new(d.0.join("b")), &scene::Spec::Preset("tiny"), &b).unwrap();
    let config = run::Config::parse(SMALL_RUN).unwrap();
    let ctx = Context::new(d.0.join("out"));
    let gt = run::Options { gt: true, force: false };
    let map = |capture: &str, config: &run::Config| run::run(&ctx, &run::Source::Capture(d.0.join(capture)), config, &gt).unwrap();
    let first = map("a", &config);
    assert_eq!(reused(&first), [("geometry", false), ("texture", false)]);
    // The same inputs again: every stage's outputs are taken, fingerprints unchanged.
    let again = map("a", &config);
    assert_eq!(reused(&again), [("geometry", true), ("texture", true)]);
    let ids = |r: &run::Report| r.stages.iter().map(|s| s.fingerprint.clone()).collect::<Vec<_>>();
    assert_eq!(ids(&again), ids(&first));
    // Another capture into the same folder: nothing of the first is reused.
    let other = map("b", &config);
    assert_eq!(reused(&other), [("geometry", false), ("texture", false)]);
    assert!(ids(&other).iter().zip(ids(&first)).all(|(x, y)| *x != y), "{:?} {:?}", ids(&other), ids(&first));
    // Another texture option: only texture is redone.
    let mut more = run::Config::parse(SMALL_RUN).unwrap();
    more.texture.iterations = 5;
    assert_eq!(reused(&map("b", &more)), [("geometry", true), ("texture", false)]);
    // A stage run alone refuses the mesh another capture's geometry made.
    let e = texture::run(&ctx, &Capture::open(&d.0.join("a")).unwrap(), Poses::Gt, &Default::default()).unwrap_err();
    assert!(format!("{e:#}").contains("the mesh was made from another capture"), "{e:#}");
    // A geometry checkpoint of other inputs is not resumed.
    let cap_a = Capture::open(&d.0.join("a")).unwrap();
    let r = geometry::run(&ctx, &cap_a, Poses::Gt, &config.geometry).unwrap();
    assert_eq!(r.resumed_from_step, None, "it resumed the other capture's checkpoint: {r:?}");
}

#[test]
fn a_capture_generated_again_with_fewer_views_keeps_only_those() {
    let d = tmp("regenerate");
    assert_eq!(generate(&d.0, "tiny", &[], Some(64)).names.len(), 7);
    let cap = generate(&d.0, "tiny", &["pano_000", "pano_001"], Some(64));
    assert_eq!(cap.names, ["pano_000.png", "pano_001.png"]);
    assert!(!d.0.join("depth/pano_002.exr").exists());
}

/// The (face, angle) of every feature `match` wrote for `name`.
fn feature_angles(out: &Path, name: &str) -> Vec<(u32, f32)> {
    let text = std::fs::read_to_string(out.join("features").join(format!("{name}.txt"))).unwrap();
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (f[4].parse().unwrap(), f[3].parse().unwrap())
        })
        .collect()
}

#[test]
fn upright_descriptors_turn_no_side_face_feature_and_keep_the_floors_orientations() {
    let d = tmp("upright");
    let cap = generate(&d.0.join("cap"), "tiny", &["pano_000", "pano_001"], Some(256));
    let side = |face: u32| face != 2 && face != 3;
    let upright = matches::Options { upright_descriptors: true, no_dense: true, ..Default::default() };
    matched(&Context::new(d.0.join("u")), &cap, &upright);
    let u = feature_angles(&d.0.join("u"), "pano_000");
    assert!(u.iter().filter(|f| side(f.0)).count() > 20, "{} side-face features", u.len());
    assert!(u.iter().filter(|f| side(f.0)).all(|f| f.1 == 0.0), "a side-face feature was turned");
    assert!(u.iter().any(|f| !side(f.0) && f.1 != 0.0), "the floor and ceiling keep their orientations");
    let dominant = matches::Options { no_dense: true, ..Default::default() };
    matched(&Context::new(d.0.join("d")), &cap, &dominant);
    let g = feature_angles(&d.0.join("d"), "pano_000");
    assert!(g.iter().filter(|f| side(f.0)).any(|f| f.1 != 0.0), "by default side faces are turned too");
    // A keypoint with two orientations gives two features by default, one upright.
    assert!(g.iter().filter(|f| side(f.0)).count() >= u.iter().filter(|f| side(f.0)).count());
}

/// Every panorama of `cap` turned by a tilt of 1 to 2 degrees about a
/// horizontal axis, as a tripod levelled by eye leaves it, with the tilt
/// folded into `gt.json` (`R' = Q R`, `t' = Q t`); the depth maps, which
/// the tilt would invalidate, removed.
fn tilt(cap: &Capture) -> Vec<glam::DMat3> {
    use glam::{DMat3, DVec3};
    let mut gt = im360::scene::capture::gt::GroundTruth::load(&cap.root.join("gt.json")).unwrap();
    let mut turns = vec![];
    for (k, path) in cap.images.iter().enumerate() {
        let azimuth = 2.1 * k as f64;
        let q = DMat3::from_axis_angle(DVec3::new(azimuth.cos(), 0.0, azimuth.sin()), (1.0 + 0.3 * k as f64).to_radians());
        let (img, _) = cap.load(k).unwrap();
        let turned = im360::resample::erp_rotate::cpu(&img, q.transpose(), false).unwrap();
        im360::io::save_png(path, &turned.to_rgba8()).unwrap();
        let g = gt.images.iter_mut().find(|g| g.name == cap.names[k]).unwrap();
        let p = g.pose();
        *g = im360::scene::capture::gt::GtImage::new(
            &g.name,
            &im360::scene::camera::Pose::new(q * p.rotation, q * p.translation),
            g.room.clone(),
        );
        turns.push(q);
    }
    gt.save(&cap.root.join("gt.json")).unwrap();
    let _ = std::fs::remove_dir_all(cap.root.join("depth"));
    turns
}

/// The relative tilt of each of `cap`'s pairs of panoramas, degrees, in
/// increasing order: as they are, and after the levelling `downs` (each
/// panorama's down in its own frame).
fn relative_tilts(cap: &Capture, downs: &[[f64; 3]]) -> (Vec<f64>, Vec<f64>) {
    use glam::DVec3;
    let gt = im360::scene::capture::gt::GroundTruth::load(&cap.root.join("gt.json")).unwrap();
    let pose = |k: usize| gt.images.iter().find(|g| g.name == cap.names[k]).unwrap().pose();
    let turn = |k: usize| im360::sfm::levelling::level_from_camera(DVec3::from_array(downs[k]));
    let tilt = |r: glam::DMat3| (r * DVec3::Y).angle_between(DVec3::Y).to_degrees();
    let (mut before, mut after) = (vec![], vec![]);
    for a in 0..downs.len() {
        for b in a + 1..downs.len() {
            let truth = im360::scene::camera::relative(&pose(a), &pose(b)).rotation;
            before.push(tilt(truth));
            after.push(tilt(turn(b) * truth * turn(a).transpose()));
        }
    }
    before.sort_by(f64::total_cmp);
    after.sort_by(f64::total_cmp);
    (before, after)
}

#[test]
fn a_tilted_capture_is_levelled_before_the_upright_matcher_and_its_poses_come_back_in_its_own_frames() {
    let d = tmp("tilted");
    let cap = generate(&d.0.join("cap"), "tiny", &["pano_000", "pano_001", "pano_002", "pano_003"], Some(512));
    tilt(&cap);
    let cap = Capture::open(&cap.root).unwrap();
    let r = matched_report(&Context::new(d.0.join("m")), &cap, &matches::Options::default());
    let lev = r.levelling.as_ref().expect("levelling runs by default");
    assert!(lev.levelled && lev.pairs >= 3, "{lev:?}");
    // Tilts of 1 to 1.9 degrees put every pair 1 degree or more out of
    // level. The free pass levels half of them to within 0.3; on this scene
    // one of its three rotations is 2 degrees off, which is why each pair
    // keeps its levelled matching only where it explains clearly more.
    let downs: Vec<[f64; 3]> = lev.images.iter().map(|i| i.down).collect();
    let (before, after) = relative_tilts(&cap, &downs);
    assert!(before[0] > 1.0 && after[2] < 0.3, "relative tilts {before:.2?} -> {after:.2?} degrees: {lev:?}");
    assert!(lev.stands && lev.pairs_levelled >= 1, "{lev:?}");
    // The poses come back in the panoramas' own (tilted) frames: they score
    // against the tilted ground truth, the levelled ones well within the
    // tilts (turned back the wrong way they would be 2 to 3 degrees off).
    let gt = r.gt.as_ref().unwrap();
    let errors: Vec<f64> = gt
        .per_pair
        .iter()
        .filter_map(|p| match p {
            matches::report::PairRow::Matched(m) => m.pose_error_deg,
            _ => None,
        })
        .collect();
    assert!(errors.len() >= 3, "{} pairs verified", errors.len());
    assert!(errors.iter().filter(|e| **e < 0.5).count() >= lev.pairs_levelled, "pose errors {errors:.2?}, {lev:?}");
    assert!(errors.iter().all(|e| *e < 5.0), "pose errors {errors:.2?}");
    // Left as it is, nothing is turned and the report says so.
    let plain = matched_report(&Context::new(d.0.join("p")), &cap, &matches::Options { no_level: true, ..Default::default() });
    assert!(plain.levelling.is_none());
}
