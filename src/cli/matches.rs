use anyhow::{bail, Result};
use glam::DVec3;
use im360::capture::{gt::GroundTruth, Capture};
use im360::gpu::{GpuContext, GpuOptions};
use im360::sfm::external::{PairMatches, PixelMatch};
use im360::sfm::features::{self, FeatureOptions, Features};
use im360::sfm::{epipolar, external, matching, pairs, tracks};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct MatchArgs {
    /// A capture folder (images/, optional masks/, pairs.txt, gt.json).
    capture: PathBuf,
    /// Output folder.
    #[arg(short, long)]
    output: PathBuf,
    /// FILE (nameA nameB per line), `exhaustive`, or `auto` [default: CAPTURE/pairs.txt if present, else exhaustive].
    #[arg(long)]
    pairs: Option<String>,
    /// Import matches from another matcher instead of computing them (see src/sfm/external.rs for the format).
    #[arg(long)]
    matches: Option<PathBuf>,
    /// Lowe's ratio test threshold on descriptor distances.
    #[arg(long, default_value_t = 0.8)]
    ratio: f32,
    /// Track quantisation grid in ERP pixels.
    #[arg(long, default_value_t = 2.0)]
    grid: f32,
}

fn write_pair(path: &std::path::Path, a: &str, b: &str, m: &[PixelMatch]) -> Result<()> {
    let mut s = format!("# im360-gpu matches: xA yA xB yB confidence (ERP pixels)\npair {a} {b}\n");
    for x in m {
        s.push_str(&format!("{} {} {} {} {}\n", x.a[0], x.a[1], x.b[0], x.b[1], x.confidence));
    }
    im360::io::write_atomic(path, s.as_bytes())
}

pub fn run(gpu: &GpuOptions, a: MatchArgs) -> Result<()> {
    let cap = Capture::open(&a.capture)?;
    let (first, _) = cap.load(0)?;
    let size = (first.width, first.height);
    let pair_list = match a.pairs.as_deref() {
        Some("auto") => {
            bail!("--pairs auto (retrieval of pairs by global descriptors) is not available yet; use --pairs FILE or --pairs exhaustive")
        }
        Some("exhaustive") => pairs::exhaustive(cap.names.len()),
        Some(f) => pairs::load(&PathBuf::from(f), &cap.names)?,
        None if cap.root.join("pairs.txt").is_file() => pairs::load(&cap.root.join("pairs.txt"), &cap.names)?,
        None => pairs::exhaustive(cap.names.len()),
    };
    im360::io::create_dir(&a.output.join("matches"))?;
    im360::io::create_dir(&a.output.join("features"))?;
    let mut feature_counts: Vec<usize> = vec![];
    let pair_matches: Vec<PairMatches> = if let Some(dir) = &a.matches {
        external::load_dir(dir, &cap.names, size)?
    } else {
        let ctx = GpuContext::new(gpu)?;
        let bar = indicatif::ProgressBar::new(cap.names.len() as u64)
            .with_style(indicatif::ProgressStyle::with_template("features [{bar:30}] {pos}/{len} {msg}").unwrap().progress_chars("=> "));
        let mut feats: Vec<Features> = vec![];
        for i in 0..cap.names.len() {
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
            let f = features::extract_gpu(&ctx, &img, masked, &FeatureOptions::default())?;
            if f.features.is_empty() {
                log::warn!("{}: no features found; it is left out of matching", cap.names[i]);
            }
            feature_counts.push(f.features.len());
            let mut txt = String::from("# x y scale angle face octave (ERP pixels, radians)\n");
            for k in &f.features {
                txt.push_str(&format!("{} {} {} {} {} {}\n", k.x, k.y, k.scale, k.angle, k.face, k.octave));
            }
            let stem = cap.images[i].file_stem().unwrap().to_string_lossy().into_owned();
            im360::io::write_atomic(&a.output.join("features").join(format!("{stem}.txt")), txt.as_bytes())?;
            feats.push(f);
            bar.inc(1);
        }
        bar.finish_and_clear();
        let bar = indicatif::ProgressBar::new(pair_list.len() as u64)
            .with_style(indicatif::ProgressStyle::with_template("matching [{bar:30}] {pos}/{len} pairs").unwrap().progress_chars("=> "));
        let mut out = vec![];
        for &(i, j) in &pair_list {
            bar.inc(1);
            if feats[i].features.is_empty() || feats[j].features.is_empty() {
                continue;
            }
            let m = matching::match_gpu(&ctx, &feats[i].descriptors, &feats[j].descriptors, a.ratio)?;
            let pm = m
                .iter()
                .map(|x| {
                    let (fa, fb) = (&feats[i].features[x.a as usize], &feats[j].features[x.b as usize]);
                    PixelMatch { a: [fa.x, fa.y], b: [fb.x, fb.y], confidence: 1.0 - x.ratio }
                })
                .collect();
            out.push(PairMatches { a: i, b: j, matches: pm });
        }
        bar.finish_and_clear();
        out
    };
    for p in &pair_matches {
        let stem = |k: usize| cap.images[k].file_stem().unwrap().to_string_lossy().into_owned();
        write_pair(
            &a.output.join("matches").join(format!("{}--{}.txt", stem(p.a), stem(p.b))),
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

    // Against ground truth, when the capture has it.
    let gt_path = cap.root.join("gt.json");
    let mut per_pair = vec![];
    if gt_path.is_file() {
        let gt = GroundTruth::load(&gt_path)?;
        let pose = |n: &str| gt.images.iter().chain(&gt.test).find(|g| g.name == n).map(|g| g.pose());
        let erp = im360::camera::Erp::new(size.0, size.1);
        for p in &pair_matches {
            let (Some(pa), Some(pb)) = (pose(&cap.names[p.a]), pose(&cap.names[p.b])) else {
                continue;
            };
            let e = epipolar::essential(&pb.compose(&pa.inverse()));
            let good = p
                .matches
                .iter()
                .filter(|m| {
                    let ua: DVec3 = erp.pixel_to_bearing(m.a[0] as f64, m.a[1] as f64);
                    let ub: DVec3 = erp.pixel_to_bearing(m.b[0] as f64, m.b[1] as f64);
                    epipolar::angular_error_deg(&e, ua, ub) < 0.5
                })
                .count();
            let raw = p.matches.len();
            per_pair.push(json!({"a": cap.names[p.a], "b": cap.names[p.b], "raw": raw, "consistent": good, "inlier_ratio": if raw > 0 { good as f64 / raw as f64 } else { 0.0 }}));
        }
    }
    let total_raw: u64 = per_pair.iter().map(|p| p["raw"].as_u64().unwrap()).sum();
    let total_good: u64 = per_pair.iter().map(|p| p["consistent"].as_u64().unwrap()).sum();
    let report = json!({
        "images": cap.names.len(), "features_per_image": feature_counts, "pairs": pair_list.len(), "matched_pairs": pair_matches.len(),
        "tracks": stats.tracks, "mean_track_length": stats.mean_length, "track_conflicts": stats.conflicts,
        "gt": if per_pair.is_empty() { serde_json::Value::Null } else { json!({"raw": total_raw, "consistent": total_good, "inlier_ratio": if total_raw > 0 { total_good as f64 / total_raw as f64 } else { 0.0 }, "per_pair": per_pair}) },
    });
    im360::io::write_atomic(&a.output.join("match_report.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    println!(
        "{} images, {} pairs: {} tracks (mean length {:.2}){} -> {}",
        cap.names.len(),
        pair_list.len(),
        stats.tracks,
        stats.mean_length,
        if total_raw > 0 { format!(", {total_good}/{total_raw} matches consistent with gt.json") } else { String::new() },
        a.output.display()
    );
    Ok(())
}
