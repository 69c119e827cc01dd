//! `OUT/report.html`: one self-contained page (no scripts, no links: every
//! figure is inline SVG and every render an inline JPEG) that a mapping
//! team opens offline: a top view of the cameras, the SfM points and the
//! mesh, the time and memory of each stage, the metrics against ground
//! truth when the capture has it, and a few renders beside their
//! references.

use crate::export::{colmap, ply};
use crate::scene::camera::Pose;
use crate::scene::capture::gt::GroundTruth;
use anyhow::{Context, Result};
use base64::Engine;
use glam::DVec3;
use serde_json::Value;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// Most SfM points and mesh vertices drawn each (a browser stays quick).
const MAX_DOTS: usize = 12_000;
/// Renders shown, and their width in the page.
const MAX_RENDERS: usize = 4;
const RENDER_WIDTH: u32 = 640;
const VIEW_WIDTH: f64 = 760.0;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// What the top view draws, in the frame of the poses.
#[derive(Default)]
struct Scene {
    cameras: Vec<(String, Pose)>,
    points: Vec<(DVec3, [u8; 3])>,
    mesh: Vec<DVec3>,
    /// Whether the frame is metric (ground truth) or SfM's own.
    metric: bool,
}

fn load_scene(out: &Path, capture: &Path) -> Result<Scene> {
    let mut s = Scene::default();
    let model = out.join("sfm");
    if model.join("images.txt").is_file() {
        let m = colmap::read_text(&model)?;
        s.cameras = m.images.iter().map(|i| (i.name.clone(), i.pose)).collect();
        s.points = m.points.iter().map(|p| (DVec3::from(p.xyz), p.rgb)).collect();
    } else if capture.join("gt.json").is_file() {
        let gt = GroundTruth::load(&capture.join("gt.json"))?;
        s.cameras = gt.images.iter().map(|i| (i.name.clone(), i.pose())).collect();
        s.metric = true;
    }
    let mesh = out.join("geometry/mesh.ply");
    if mesh.is_file() {
        s.mesh = ply::read(&mesh)?.vertices.iter().map(|v| v.as_dvec3()).collect();
    }
    Ok(s)
}

/// Every `len / max`-th item (deterministic, spread over the whole list).
fn thin<T: Clone>(v: &[T], max: usize) -> Vec<T> {
    let step = v.len().div_ceil(max).max(1);
    v.iter().step_by(step).cloned().collect()
}

/// The top view's axes: the cameras' mean up direction (panoramas are
/// captured upright, whatever the frame) and two axes across it.
fn plan_axes(cameras: &[(String, Pose)]) -> (DVec3, DVec3) {
    // Camera y points down, so up in the world is R^T (0, -1, 0).
    let up = cameras.iter().map(|(_, p)| p.rotation.transpose() * DVec3::NEG_Y).sum::<DVec3>().try_normalize().unwrap_or(DVec3::NEG_Y);
    let a = [DVec3::X, DVec3::Y, DVec3::Z].into_iter().min_by(|a, b| a.dot(up).abs().total_cmp(&b.dot(up).abs())).expect("three axes");
    let e1 = (a - up * a.dot(up)).normalize();
    (e1, up.cross(e1))
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn top_view(s: &Scene) -> String {
    if s.cameras.is_empty() && s.mesh.is_empty() {
        return "<p>No cameras or mesh to draw.</p>".into();
    }
    let (e1, e2) = plan_axes(&s.cameras);
    let plan = |x: DVec3| (x.dot(e1), x.dot(e2));
    let cams: Vec<(f64, f64)> = s.cameras.iter().map(|(_, p)| plan(p.center())).collect();
    let points: Vec<((f64, f64), [u8; 3])> = thin(&s.points, MAX_DOTS).iter().map(|(x, c)| (plan(*x), *c)).collect();
    let mesh: Vec<(f64, f64)> = thin(&s.mesh, MAX_DOTS).iter().map(|x| plan(*x)).collect();
    // The extent: every camera, and the bulk of the points and the mesh
    // (SfM's far outliers would shrink the rooms to a dot).
    let mut xs: Vec<f64> = points.iter().map(|p| p.0 .0).chain(mesh.iter().map(|p| p.0)).collect();
    let mut ys: Vec<f64> = points.iter().map(|p| p.0 .1).chain(mesh.iter().map(|p| p.1)).collect();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    if !xs.is_empty() {
        (x0, x1, y0, y1) = (quantile(&mut xs, 0.01), quantile(&mut xs, 0.99), quantile(&mut ys, 0.01), quantile(&mut ys, 0.99));
    }
    for &(x, y) in &cams {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    let span = (x1 - x0).max(y1 - y0).max(1e-6);
    let pad = 0.05 * span;
    let (x0, y0) = (x0 - pad, y0 - pad);
    let scale = VIEW_WIDTH / (x1 - x0 + pad).max(1e-6);
    let height = ((y1 - y0 + pad) * scale).clamp(120.0, 1400.0);
    let px = |(x, y): (f64, f64)| ((x - x0) * scale, (y - y0) * scale);
    let inside = |(u, v): (f64, f64)| (0.0..=VIEW_WIDTH).contains(&u) && (0.0..=height).contains(&v);
    let mut svg = String::new();
    let _ = write!(
        svg,
        r##"<svg id="topview" xmlns="http://www.w3.org/2000/svg" width="{VIEW_WIDTH:.0}" height="{height:.0}" viewBox="0 0 {VIEW_WIDTH:.0} {height:.0}"><rect width="100%" height="100%" fill="#fcfcfa"/>"##
    );
    svg.push_str(r##"<g fill="#9aa4b1" fill-opacity="0.55">"##);
    for p in mesh.iter().map(|&p| px(p)).filter(|&p| inside(p)) {
        let _ = write!(svg, r#"<rect x="{:.1}" y="{:.1}" width="1.6" height="1.6"/>"#, p.0, p.1);
    }
    svg.push_str("</g><g>");
    for (p, c) in points.iter().map(|&(p, c)| (px(p), c)).filter(|&(p, _)| inside(p)) {
        let _ = write!(svg, r#"<circle cx="{:.1}" cy="{:.1}" r="1.4" fill="rgb({},{},{})"/>"#, p.0, p.1, c[0], c[1], c[2]);
    }
    svg.push_str("</g><g stroke=\"#8a1c1c\" stroke-width=\"1.5\">");
    for ((name, pose), &c) in s.cameras.iter().zip(&cams) {
        let (u, v) = px(c);
        // The ERP's centre column looks along camera +z.
        let (dx, dy) = plan(pose.rotation.transpose() * DVec3::Z);
        let n = (dx * dx + dy * dy).sqrt().max(1e-9);
        let _ = write!(
            svg,
            r##"<line x1="{u:.1}" y1="{v:.1}" x2="{:.1}" y2="{:.1}"/><circle cx="{u:.1}" cy="{v:.1}" r="4.5" fill="#d33a2c"><title>{}</title></circle>"##,
            u + 11.0 * dx / n,
            v + 11.0 * dy / n,
            esc(name)
        );
    }
    svg.push_str("</g>");
    // A scale bar of a round length about a fifth of the view.
    let len = 10f64.powf((0.2 * VIEW_WIDTH / scale).log10().floor());
    let unit = if s.metric { "m" } else { "SfM units" };
    let _ = write!(
        svg,
        r##"<g stroke="#222" stroke-width="2"><line x1="12" y1="{y:.1}" x2="{:.1}" y2="{y:.1}"/></g><text x="12" y="{:.1}" font-size="12" font-family="sans-serif">{len} {unit}</text></svg>"##,
        12.0 + len * scale,
        height - 18.0,
        y = height - 10.0
    );
    svg
}

fn num(v: &Value, digits: usize) -> String {
    match v.as_f64() {
        Some(x) => format!("{x:.digits$}"),
        None => "&ndash;".into(),
    }
}

fn timings(report: &Value) -> String {
    let stages = report["stages"].as_array().cloned().unwrap_or_default();
    let total = stages.iter().filter_map(|s| s["seconds"].as_f64()).sum::<f64>().max(1e-9);
    let mut t = String::from("<table><tr><th>stage</th><th>status</th><th>seconds</th><th></th><th>peak memory</th></tr>");
    for s in &stages {
        let secs = s["seconds"].as_f64().unwrap_or(0.0);
        let mem = s["peak_rss_bytes"].as_f64().map_or("&ndash;".to_string(), |b| format!("{:.2} GB", b / 1e9));
        let _ = write!(
            t,
            r##"<tr><td>{}</td><td>{}</td><td class="n">{secs:.1}</td><td><svg width="240" height="12"><rect width="{:.1}" height="12" fill="#3b7dd8"/></svg></td><td class="n">{mem}</td></tr>"##,
            esc(s["name"].as_str().unwrap_or("?")),
            match (s["status"].as_str(), s["measured_in"].as_str()) {
                (Some("skipped"), Some("an earlier run")) => "reused (figures of the run that made it)".to_string(),
                (status, _) => esc(status.unwrap_or("?")),
            },
            240.0 * secs / total
        );
    }
    let _ = write!(t, r#"<tr><td>this run</td><td></td><td class="n">{}</td><td></td><td></td></tr></table>"#, num(&report["seconds"], 1));
    t
}

fn metrics(report: &Value) -> String {
    let m = &report["metrics"];
    let mut rows = Vec::new();
    let p = &m["poses"];
    if p.is_object() {
        rows.push(("registered images".to_string(), format!("{} / {}", p["registered"], p["total"])));
        rows.push(("median rotation error".into(), format!("{} deg", num(&p["median_rotation_error_deg"], 2))));
        rows.push(("median position error".into(), format!("{} m", num(&p["median_position_error"], 3))));
        let auc: Vec<String> = p["auc"].as_array().map(|a| a.iter().map(|v| num(v, 1)).collect()).unwrap_or_default();
        rows.push(("pose AUC @ 1 / 3 / 5 / 10 deg".into(), auc.join(" / ")));
    }
    let g = &m["geometry"];
    if g.is_object() {
        rows.push((
            format!("mesh F-score @ {} m", num(&g["threshold"], 2)),
            format!("{} (precision {}, recall {})", num(&g["fscore"], 3), num(&g["precision"], 3), num(&g["recall"], 3)),
        ));
        rows.push(("mesh chamfer distance".into(), format!("{} m", num(&g["chamfer"], 3))));
        if let Some(o) = g["outside"].as_f64() {
            rows.push(("mesh surface outside the home's box".into(), format!("{:.1}%", 100.0 * o)));
        }
    }
    let tex = texture_models(report);
    if let Some(Value::Object(models)) = tex {
        for (name, v) in models {
            if v["test_psnr"].is_number() {
                rows.push((
                    format!("held-out views, {}", esc(name)),
                    format!("PSNR {} dB, SSIM {}", num(&v["test_psnr"], 2), num(&v["test_ssim"], 3)),
                ));
            }
        }
    }
    if rows.is_empty() {
        return "<p>No ground truth in this capture (gt.json), so no metrics.</p>".into();
    }
    let mut t = String::from("<table>");
    for (k, v) in rows {
        let _ = write!(t, "<tr><td>{k}</td><td>{v}</td></tr>");
    }
    t + "</table>"
}

/// A PNG or JPEG as an inline JPEG at most `RENDER_WIDTH` wide.
fn inline_jpeg(path: &Path) -> Result<String> {
    let img = image::open(path).with_context(|| format!("{}: cannot read the render", path.display()))?.to_rgb8();
    let img = if img.width() > RENDER_WIDTH {
        let h = (img.height() as u64 * RENDER_WIDTH as u64 / img.width() as u64).max(1) as u32;
        image::imageops::resize(&img, RENDER_WIDTH, h, image::imageops::FilterType::Triangle)
    } else {
        img
    };
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 85).encode_image(&img)?;
    Ok(format!("data:image/jpeg;base64,{}", base64::engine::general_purpose::STANDARD.encode(bytes)))
}

fn renders(out: &Path, capture: &Path) -> Result<String> {
    let dir = out.join("texture/renders");
    let mut files: Vec<PathBuf> = match std::fs::read_dir(&dir) {
        Ok(d) => d.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|e| e == "png")).collect(),
        Err(_) => return Ok("<p>No renders (the texture stage writes them to texture/renders/).</p>".into()),
    };
    files.sort();
    let mut html = String::new();
    for f in thin(&files, MAX_RENDERS) {
        let name = f.file_name().and_then(|n| n.to_str()).unwrap_or("?").to_string();
        let _ = write!(html, r#"<figure><img class="render" src="{}" alt="render"/>"#, inline_jpeg(&f)?);
        // Held-out renders keep their view's name; training ones its stem.
        let stem = f.file_stem().and_then(|n| n.to_str()).unwrap_or("?");
        let reference = std::iter::once(capture.join("test").join(&name))
            .chain(["png", "jpg", "jpeg", "JPG"].iter().map(|e| capture.join("images").join(format!("{stem}.{e}"))))
            .find(|p| p.is_file());
        if let Some(r) = &reference {
            let _ = write!(html, r#"<img class="render" src="{}" alt="reference"/>"#, inline_jpeg(r)?);
        }
        let _ = write!(
            html,
            "<figcaption>{}{}</figcaption></figure>",
            esc(&name),
            if reference.is_some() { ": render (left), captured (right)" } else { "" }
        );
    }
    Ok(html)
}

/// The texture stage's models (its report's `stages`: texrecon, diffuse, ...).
fn texture_models(report: &serde_json::Value) -> Option<&serde_json::Value> {
    report["stages"].as_array()?.iter().find(|s| s["name"] == "texture").map(|s| &s["report"]["stages"])
}

/// A line of the texture optimisation's loss per model.
fn loss_curves(report: &Value) -> String {
    let tex = texture_models(report);
    let Some(Value::Object(models)) = tex else { return String::new() };
    let curves: Vec<(&String, Vec<(f64, f64)>)> = models
        .iter()
        .filter_map(|(n, v)| {
            let pts: Vec<(f64, f64)> =
                v["optimisation"]["loss"].as_array()?.iter().filter_map(|p| Some((p[0].as_f64()?, p[1].as_f64()?))).collect();
            (pts.len() > 1).then_some((n, pts))
        })
        .collect();
    if curves.is_empty() {
        return String::new();
    }
    let (w, h) = (480.0, 160.0);
    let tmax = curves.iter().flat_map(|(_, p)| p.iter().map(|q| q.0)).fold(1.0, f64::max);
    let lmax = curves.iter().flat_map(|(_, p)| p.iter().map(|q| q.1)).fold(1e-9, f64::max);
    let colours = ["#3b7dd8", "#d8793b", "#2c9c5a"];
    // Each logged point is the loss of that iteration's one training view
    // (the optimisation reads back no more), so views of different
    // coverage make the curve jump.
    let mut svg = format!(
        r##"<h2>Texture loss</h2><p class="muted">0.8 L1 + 0.2 (1 - SSIM) of the iteration's training view, at each logged iteration (one view each: not a mean)</p><svg width="{w}" height="{h}"><rect width="100%" height="100%" fill="#fcfcfa"/>"##
    );
    for (k, (name, pts)) in curves.iter().enumerate() {
        let line: Vec<String> = pts.iter().map(|(t, l)| format!("{:.1},{:.1}", w * t / tmax, h - 8.0 - (h - 16.0) * l / lmax)).collect();
        let c = colours[k % colours.len()];
        let _ = write!(
            svg,
            r#"<polyline fill="none" stroke="{c}" stroke-width="1.5" points="{}"/><text x="{:.0}" y="{:.0}" font-size="12" fill="{c}">{}</text>"#,
            line.join(" "),
            w - 150.0,
            16.0 + 14.0 * k as f64,
            esc(name)
        );
    }
    svg + "</svg>"
}

/// Writes `OUT/report.html` from the run's `report.json` value and the
/// outputs beside it.
pub fn write_html(out: &Path, capture: &Path, report: &Value) -> Result<PathBuf> {
    let scene = load_scene(out, capture)?;
    let frame = if scene.metric { "ground-truth poses, metres" } else { "SfM poses, SfM's own scale" };
    let html = format!(
        r##"<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>im360-gpu: {title}</title>
<style>
body {{ font-family: sans-serif; margin: 24px; color: #222; background: #fff; max-width: 1400px; }}
h1 {{ font-size: 22px; }} h2 {{ font-size: 17px; margin-top: 28px; }}
table {{ border-collapse: collapse; }} td, th {{ padding: 3px 10px; border-bottom: 1px solid #ddd; text-align: left; }}
td.n {{ text-align: right; font-variant-numeric: tabular-nums; }}
figure {{ display: inline-block; margin: 6px; }} img.render {{ width: 320px; margin-right: 4px; }}
.muted {{ color: #666; font-size: 13px; }}
</style></head><body>
<h1>im360-gpu run: {title}</h1>
<p class="muted">capture {capture}; poses from {poses}; {n} cameras, {p} SfM points, {v} mesh vertices</p>
<h2>Top view</h2>
<p class="muted">{frame}; red: cameras (the tick is the panorama's centre column), colour: SfM points, grey: mesh vertices</p>
{top}
<h2>Stages</h2>
{timings}
<h2>Metrics</h2>
{metrics}
{loss}
<h2>Renders</h2>
{renders}
</body></html>
"##,
        title = esc(&out.display().to_string()),
        capture = esc(&capture.display().to_string()),
        poses = esc(report["poses"].as_str().unwrap_or("?")),
        n = scene.cameras.len(),
        p = scene.points.len(),
        v = scene.mesh.len(),
        top = top_view(&scene),
        timings = timings(report),
        metrics = metrics(report),
        loss = loss_curves(report),
        renders = renders(out, capture)?,
    );
    let path = out.join("report.html");
    crate::io::write_atomic(&path, html.as_bytes())?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    #[test]
    fn plan_axes_are_across_the_cameras_up() {
        // Cameras yawed about world -y (up), as a level capture is.
        let cams: Vec<(String, Pose)> =
            (0..5).map(|k| (format!("{k}"), Pose::new(DMat3::from_rotation_y(0.7 * k as f64), DVec3::new(k as f64, 0.0, 0.0)))).collect();
        let (e1, e2) = plan_axes(&cams);
        assert!(e1.dot(DVec3::Y).abs() < 1e-9 && e2.dot(DVec3::Y).abs() < 1e-9, "{e1} {e2}");
        assert!((e1.cross(e2).length() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn thin_keeps_at_most_max_spread_over_the_list() {
        let v: Vec<usize> = (0..1000).collect();
        let t = thin(&v, 300);
        assert!(t.len() <= 300 && t.len() >= 200, "{}", t.len());
        assert_eq!(t[0], 0);
        assert!(*t.last().unwrap() > 900);
        assert_eq!(thin(&v[..5], 300).len(), 5);
        assert!(thin::<usize>(&[], 10).is_empty());
    }

    #[test]
    fn names_are_escaped() {
        assert_eq!(esc("<a&\"b\">"), "&lt;a&amp;&quot;b&quot;&gt;");
    }
}
