use super::matches::{self, MatchArgs};
use anyhow::{bail, Context, Result};
use im360::camera::{Erp, Pose};
use im360::capture::Capture;
use im360::export::colmap::{self, ColmapImage, ColmapModel};
use im360::gpu::GpuOptions;
use im360::sfm::external;
use im360::sfm::mapper::{self, MapperOptions, PairBearings, PairGeometry};
use im360::sfm::{tracks, triangulation};
use serde_json::json;
use std::time::Instant;

#[derive(clap::Args)]
pub struct SfmArgs {
    #[command(flatten)]
    pub matching: MatchArgs,
    /// Match again even when OUT already holds tracks.txt and two_view.json.
    #[arg(long)]
    pub rematch: bool,
}

fn load_two_view(path: &std::path::Path, names: &[String]) -> Result<Vec<PairGeometry>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let arr = v.as_array().with_context(|| format!("{}: expected a list of pairs", path.display()))?;
    let idx = |n: &serde_json::Value| -> Result<usize> {
        let n = n.as_str().context("image name is not a string")?;
        names.iter().position(|x| x == n).with_context(|| format!("{}: unknown image {n:?}", path.display()))
    };
    let mut out = vec![];
    for p in arr {
        let q: Vec<f64> =
            serde_json::from_value(p["b_from_a"]["qvec_wxyz"].clone()).with_context(|| format!("{}: bad qvec", path.display()))?;
        let t: Vec<f64> = serde_json::from_value(p["b_from_a"]["t"].clone()).with_context(|| format!("{}: bad t", path.display()))?;
        if q.len() != 4 || t.len() != 3 {
            bail!("{}: a pose needs 4 quaternion and 3 translation values", path.display());
        }
        out.push(PairGeometry {
            a: idx(&p["a"])?,
            b: idx(&p["b"])?,
            rel: Pose::from_wxyz([q[0], q[1], q[2], q[3]], [t[0], t[1], t[2]]),
            support: p["support"].as_u64().unwrap_or(0) as usize,
        });
    }
    Ok(out)
}

pub fn run(gpu: &GpuOptions, a: SfmArgs) -> Result<()> {
    let out = a.matching.output.clone();
    let cap = Capture::open(&a.matching.capture)?;
    let t0 = Instant::now();
    let (tracks_path, two_view_path) = (out.join("tracks.txt"), out.join("two_view.json"));
    if a.rematch || !tracks_path.is_file() || !two_view_path.is_file() {
        matches::run(gpu, a.matching)?;
    } else {
        log::info!("reusing the matches in {} (--rematch to redo them)", out.display());
    }
    let t_match = t0.elapsed().as_secs_f64();
    let (first, _) = cap.load(0)?;
    let erp = Erp::new(first.width, first.height);
    let trk = tracks::load(&tracks_path, &cap.names)?;
    let pairs = load_two_view(&two_view_path, &cap.names)?;
    if pairs.is_empty() {
        bail!(
            "{}: no pair of images was verified, so nothing can be mapped; check the images overlap, or give --pairs",
            two_view_path.display()
        );
    }
    let t1 = Instant::now();
    let matches: Vec<PairBearings> = external::load_dir(&out.join("matches"), &cap.names, (erp.width, erp.height))?
        .into_iter()
        .map(|p| PairBearings {
            a: p.a,
            b: p.b,
            matches: p
                .matches
                .iter()
                .map(|m| (erp.pixel_to_bearing(m.a[0] as f64, m.a[1] as f64), erp.pixel_to_bearing(m.b[0] as f64, m.b[1] as f64)))
                .collect(),
        })
        .collect();
    let models = mapper::run_components(cap.names.len(), erp, &trk, &pairs, &matches, &MapperOptions::default());
    let t_map = t1.elapsed().as_secs_f64();
    let Some(rec) = models.first() else {
        bail!("no component of the pair graph could be mapped");
    };
    // Further components become further models, as COLMAP does: OUT/sfm_components/1, 2, ...
    for (k, m) in models.iter().enumerate().skip(1) {
        let model = ColmapModel {
            cameras: vec![(1, erp.width, erp.height)],
            images: (0..cap.names.len())
                .filter_map(|i| m.poses[i].map(|pose| ColmapImage { id: i as u32 + 1, camera_id: 1, name: cap.names[i].clone(), pose }))
                .collect(),
        };
        colmap::write_text(&out.join("sfm_components").join(k.to_string()), &model)?;
    }
    if rec.components.len() > 1 {
        for (k, c) in rec.components.iter().enumerate() {
            let names: Vec<&str> = c.iter().map(|&i| cap.names[i].as_str()).collect();
            log::warn!("pair graph component {} of {}: {} images: {}", k + 1, rec.components.len(), c.len(), names.join(" "));
        }
    }
    let unregistered: Vec<&str> = (0..cap.names.len()).filter(|&i| rec.poses[i].is_none()).map(|i| cap.names[i].as_str()).collect();
    if !unregistered.is_empty() {
        log::warn!(
            "{} images are not in the main model: {}{}",
            unregistered.len(),
            unregistered.join(" "),
            if models.len() > 1 {
                format!(" ({} more models in {})", models.len() - 1, out.join("sfm_components").display())
            } else {
                String::new()
            }
        );
    }
    // Reprojection error over triangulated observations.
    let mut errs = vec![];
    let mut lengths = vec![];
    for (t, x) in trk.iter().zip(&rec.points) {
        let Some(x) = x else { continue };
        let mut n = 0;
        for (i, p) in &t.observations {
            if let Some(pose) = rec.poses[*i] {
                let o = triangulation::Observation { pose, bearing: erp.pixel_to_bearing(p[0] as f64, p[1] as f64) };
                errs.push(triangulation::angular_error_deg(&o, *x));
                n += 1;
            }
        }
        lengths.push(n as f64);
    }
    let mean = |v: &[f64]| if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 };
    let deg_to_px = erp.width as f64 / 360.0;
    let model = ColmapModel {
        cameras: vec![(1, erp.width, erp.height)],
        images: (0..cap.names.len())
            .filter_map(|i| rec.poses[i].map(|pose| ColmapImage { id: i as u32 + 1, camera_id: 1, name: cap.names[i].clone(), pose }))
            .collect(),
    };
    colmap::write_text(&out.join("sfm"), &model)?;
    let summary = json!({
        "images": cap.names.len(), "registered": rec.registered(), "unregistered": unregistered,
        "models": models.iter().map(|m| m.registered()).collect::<Vec<_>>(),
        "components": rec.components.iter().map(|c| c.iter().map(|&i| cap.names[i].clone()).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "points": lengths.len(), "mean_track_length": mean(&lengths),
        "reprojection_error_deg": mean(&errs), "reprojection_error_px": mean(&errs) * deg_to_px,
        "seconds": {"matching": t_match, "mapping": t_map},
    });
    im360::io::write_atomic(&out.join("sfm_report.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
    println!(
        "registered {}/{} images, {} points (mean track length {:.2}), reprojection error {:.3} deg ({:.2} px); matching {:.1} s, mapping {:.1} s -> {}",
        rec.registered(),
        cap.names.len(),
        lengths.len(),
        mean(&lengths),
        mean(&errs),
        mean(&errs) * deg_to_px,
        t_match,
        t_map,
        out.join("sfm").display()
    );
    Ok(())
}
