//! Global seam levelling (TexRecon's global colour adjustment): an additive
//! colour correction `g` per (vertex, view) pair, so that where faces of
//! different views meet their colours agree, while within one view's patch
//! the correction varies smoothly. Least squares,
//!
//! `sum_seams |f_v,a + g_v,a - f_v,b - g_v,b|^2 + w * sum_patch_edges |g_i - g_j|^2 + eps * |g|^2`,
//!
//! where `f_v,l` is vertex v's colour in view l (averaged around the vertex,
//! over what the view sees of it), solved per channel by
//! Jacobi-preconditioned conjugate gradients in f64 on the normal equations
//! (matrix-free: the terms are the matrix). Texels then add the
//! barycentric blend of their face's three corrections.
//!
//! Host code: one sparse solve per mesh.

use super::bake::{BakeView, NO_VIEW};
use super::raster::Fragment;
use super::sample::Texture;
use crate::resample::sample::sample_erp;
use crate::scene::bvh::Bvh;
use crate::scene::camera::Erp;
use crate::scene::Mesh;
use anyhow::{bail, Result};
use std::collections::HashMap;

#[derive(Clone, Copy, Debug)]
pub struct LevelOptions {
    /// Weight of the smoothness within a patch against the seam terms
    /// (TexRecon's 1 / lambda with lambda 0.1).
    pub smooth_weight: f64,
    pub max_iterations: usize,
}

impl Default for LevelOptions {
    fn default() -> Self {
        Self { smooth_weight: 10.0, max_iterations: 1000 }
    }
}

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LevelReport {
    pub variables: usize,
    pub seam_terms: usize,
    /// Mean |colour difference| over the seam terms, before and after (0..1 units, RGB mean).
    pub seam_gap_before: f64,
    pub seam_gap_after: f64,
    pub cg_iterations: usize,
}

/// Seam terms whose colours differ more than this (mean over RGB) are
/// dropped: such a gap is a misplaced surface or an occluder, not exposure.
const MAX_GAP: f64 = 0.15;

/// A vertex's RGB in a view: the mean over the vertex and points a quarter
/// of the way along its edges in that view's faces (`toward`), of those the
/// view sees (shadow rays through `bvh`) and its mask keeps; `None` when it
/// sees none. One pixel alone is too often an edge in the image.
fn vertex_colour(mesh: &Mesh, bvh: &Bvh, v: u32, toward: &[u32], view: &BakeView) -> Option<[f64; 3]> {
    let erp = Erp::new(view.image.width, view.image.height);
    let centre = view.pose.center().as_vec3();
    let pv = mesh.vertices[v as usize];
    let (mut sum, mut n) = ([0.0f64; 3], 0);
    for p in std::iter::once(pv).chain(toward.iter().map(|&u| pv + 0.25 * (mesh.vertices[u as usize] - pv))) {
        let to_p = p - centre;
        let dist = to_p.length();
        if bvh.occluded(centre, to_p / dist, 1e-4, dist * 0.999 - 1e-3) {
            continue;
        }
        let (x, y) = erp.bearing_to_pixel(view.pose.transform(p.as_dvec3()));
        let s = sample_erp(view.image, x, y, view.masked);
        if view.masked && s[3] < 0.5 {
            continue;
        }
        (0..3).for_each(|c| sum[c] += s[c] as f64);
        n += 1;
    }
    (n > 0).then(|| sum.map(|x| x / n as f64))
}

/// `w * (x_i - x_j - d)^2`, per channel.
struct Term {
    i: usize,
    j: usize,
    w: f64,
    d: [f64; 3],
}

fn apply(terms: &[Term], eps: f64, x: &[f64], out: &mut [f64]) {
    out.iter_mut().zip(x).for_each(|(o, v)| *o = eps * v);
    for t in terms {
        let r = t.w * (x[t.i] - x[t.j]);
        out[t.i] += r;
        out[t.j] -= r;
    }
}

/// Preconditioned CG on `A x = b`; returns the iterations used.
fn cg(terms: &[Term], eps: f64, diag: &[f64], b: &[f64], x: &mut [f64], max_it: usize) -> usize {
    let n = b.len();
    let mut ax = vec![0.0; n];
    apply(terms, eps, x, &mut ax);
    let mut r: Vec<f64> = b.iter().zip(&ax).map(|(b, a)| b - a).collect();
    let mut z: Vec<f64> = r.iter().zip(diag).map(|(r, d)| r / d).collect();
    let mut p = z.clone();
    let mut rz: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
    let b_norm = b.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-30);
    let mut ap = vec![0.0; n];
    for it in 0..max_it {
        if r.iter().map(|v| v * v).sum::<f64>().sqrt() <= 1e-8 * b_norm {
            return it;
        }
        apply(terms, eps, &p, &mut ap);
        let alpha = rz / p.iter().zip(&ap).map(|(a, b)| a * b).sum::<f64>().max(1e-300);
        for k in 0..n {
            x[k] += alpha * p[k];
            r[k] -= alpha * ap[k];
        }
        z.iter_mut().zip(r.iter().zip(diag)).for_each(|(z, (r, d))| *z = r / d);
        let rz_new: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
        let beta = rz_new / rz.max(1e-300);
        rz = rz_new;
        p.iter_mut().zip(&z).for_each(|(p, z)| *p = z + beta * *p);
    }
    max_it
}

/// Levels `texture` (RGB, baked from `labels`' views through `frags`, the
/// atlas's texel fragments) in place.
pub fn level(
    mesh: &Mesh,
    bvh: &Bvh,
    labels: &[u32],
    views: &[BakeView],
    frags: &[Fragment],
    texture: &mut Texture,
    o: &LevelOptions,
) -> Result<LevelReport> {
    if labels.len() != mesh.faces.len() || texture.channels != 3 || frags.len() * 3 != texture.data.len() {
        bail!(
            "seam levelling: {} labels, {} texel fragments and a {}-channel texture do not match the mesh",
            labels.len(),
            frags.len(),
            texture.channels
        );
    }
    // One variable per (vertex, view) that a face of that view touches.
    let mut index: HashMap<(u32, u32), usize> = HashMap::new();
    let mut keys = Vec::new();
    for (f, face) in mesh.faces.iter().enumerate() {
        if labels[f] == NO_VIEW {
            continue;
        }
        for &v in face {
            index.entry((v, labels[f])).or_insert_with(|| {
                keys.push((v, labels[f]));
                keys.len() - 1
            });
        }
    }
    let n = keys.len();
    // Each variable's neighbours along the edges of its view's faces.
    let mut toward: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (f, face) in mesh.faces.iter().enumerate().filter(|(f, _)| labels[*f] != NO_VIEW) {
        for k in 0..3 {
            let t = &mut toward[index[&(face[k], labels[f])]];
            for u in [face[(k + 1) % 3], face[(k + 2) % 3]] {
                if !t.contains(&u) {
                    t.push(u);
                }
            }
        }
    }
    let colour: Vec<Option<[f64; 3]>> =
        keys.iter().zip(&toward).map(|(&(v, l), t)| vertex_colour(mesh, bvh, v, t, &views[l as usize])).collect();
    let mut terms = Vec::new();
    // Seams: every pair of views meeting at a vertex.
    let mut by_vertex: HashMap<u32, Vec<usize>> = HashMap::new();
    for (k, &(v, _)) in keys.iter().enumerate() {
        by_vertex.entry(v).or_default().push(k);
    }
    let mut vertices: Vec<&u32> = by_vertex.keys().collect();
    vertices.sort_unstable();
    let mut gap_before = 0.0;
    for v in vertices {
        let ks = &by_vertex[v];
        for a in 0..ks.len() {
            for b in a + 1..ks.len() {
                let (Some(fa), Some(fb)) = (colour[ks[a]], colour[ks[b]]) else { continue };
                // x_a - x_b should be f_b - f_a.
                let d = [fb[0] - fa[0], fb[1] - fa[1], fb[2] - fa[2]];
                let gap = d.iter().map(|x| x.abs()).sum::<f64>() / 3.0;
                if gap > MAX_GAP {
                    continue;
                }
                gap_before += gap;
                terms.push(Term { i: ks[a], j: ks[b], w: 1.0, d });
            }
        }
    }
    let seam_terms = terms.len();
    // Smoothness along the edges of each face, within its view.
    for (f, face) in mesh.faces.iter().enumerate() {
        if labels[f] == NO_VIEW {
            continue;
        }
        for k in 0..3 {
            let (a, b) = (index[&(face[k], labels[f])], index[&(face[(k + 1) % 3], labels[f])]);
            terms.push(Term { i: a, j: b, w: o.smooth_weight, d: [0.0; 3] });
        }
    }
    // A small pull to zero fixes what the terms leave free (a constant per
    // patch with no seam, and the shared constant of all).
    let eps = 1e-3;
    let mut diag = vec![eps; n];
    for t in &terms {
        diag[t.i] += t.w;
        diag[t.j] += t.w;
    }
    let mut g = vec![[0.0f64; 3]; n];
    let mut iterations = 0;
    for c in 0..3 {
        let mut b = vec![0.0; n];
        for t in &terms {
            b[t.i] += t.w * t.d[c];
            b[t.j] -= t.w * t.d[c];
        }
        let mut x = vec![0.0; n];
        iterations = iterations.max(cg(&terms, eps, &diag, &b, &mut x, o.max_iterations));
        g.iter_mut().zip(&x).for_each(|(g, x)| g[c] = *x);
    }
    let mut gap_after = 0.0;
    for t in &terms[..seam_terms] {
        let r: f64 = (0..3).map(|c| (g[t.i][c] - g[t.j][c] - t.d[c]).abs()).sum();
        gap_after += r / 3.0;
    }
    for (i, f) in frags.iter().enumerate().filter(|(_, f)| f.hit() && labels[f.face as usize] != NO_VIEW) {
        let l = labels[f.face as usize];
        let face = mesh.faces[f.face as usize];
        let (b1, b2) = (f.b1.clamp(0.0, 1.0) as f64, f.b2.clamp(0.0, 1.0) as f64);
        let b0 = (1.0 - b1 - b2).max(0.0);
        let corr = |k: usize| g[index[&(face[k], l)]];
        for c in 0..3 {
            let delta = b0 * corr(0)[c] + b1 * corr(1)[c] + b2 * corr(2)[c];
            let t = &mut texture.data[3 * i + c];
            *t = (*t as f64 + delta) as f32;
        }
    }
    let m = seam_terms.max(1) as f64;
    Ok(LevelReport { variables: n, seam_terms, seam_gap_before: gap_before / m, seam_gap_after: gap_after / m, cg_iterations: iterations })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::{pack_rgba8, PixelFormat, Raster};
    use crate::scene::camera::Pose;
    use glam::Vec3;

    /// A floor strip of `n x 2` quads at y = 1 below the camera.
    fn strip(n: u32) -> Mesh {
        let mut tris = Vec::new();
        for i in 0..n {
            for j in 0..2 {
                let p = |a: u32, b: u32| Vec3::new(a as f32 * 0.25 - 1.0, 1.0, b as f32 * 0.25 - 0.25);
                tris.push([p(i, j), p(i + 1, j), p(i + 1, j + 1)]);
                tris.push([p(i, j), p(i + 1, j + 1), p(i, j + 1)]);
            }
        }
        Mesh::from_triangles(tris)
    }

    fn flat(v: f32) -> Raster {
        let mut r = Raster::new(64, 32, PixelFormat::Rgba8);
        r.words.iter_mut().for_each(|w| *w = pack_rgba8([v, v, v, 1.0]));
        r
    }

    #[test]
    fn two_views_of_different_exposure_meet_without_a_step() {
        let mesh = strip(8);
        // The left half from a dark view, the right half from a bright one.
        let labels: Vec<u32> =
            mesh.faces.iter().map(|f| if f.iter().map(|&v| mesh.vertices[v as usize].x).sum::<f32>() < 0.0 { 0 } else { 1 }).collect();
        let (dark, bright) = (flat(0.45), flat(0.55));
        let views = [
            BakeView { pose: Pose::IDENTITY, image: &dark, masked: false },
            BakeView { pose: Pose::IDENTITY, image: &bright, masked: false },
        ];
        // Texels: one per face, at its centroid, coloured by its view.
        let frags: Vec<Fragment> =
            (0..mesh.faces.len() as u32).map(|f| Fragment { face: f, b1: 1.0 / 3.0, b2: 1.0 / 3.0, t: 0.0 }).collect();
        let mut tex = Texture::new(frags.len() as u32, 1, 3);
        for (i, &l) in labels.iter().enumerate() {
            let v = if l == 0 { 0.45 } else { 0.55 };
            tex.data[3 * i..3 * i + 3].copy_from_slice(&[v; 3]);
        }
        let bvh = crate::texture::raster::mesh_bvh(&mesh).unwrap();
        let r = level(&mesh, &bvh, &labels, &views, &frags, &mut tex, &LevelOptions::default()).unwrap();
        assert!(r.seam_terms > 0 && (r.seam_gap_before - 0.1).abs() < 0.01, "{r:?}");
        assert!(r.seam_gap_after < 0.01, "{r:?}");
        // Faces beside the seam now agree; the step is gone.
        let centre_x = |f: usize| mesh.faces[f].iter().map(|&v| mesh.vertices[v as usize].x).sum::<f32>() / 3.0;
        let near: Vec<(f32, f32)> =
            (0..mesh.faces.len()).filter(|&f| centre_x(f).abs() < 0.15).map(|f| (centre_x(f), tex.data[3 * f])).collect();
        let left = near.iter().filter(|(x, _)| *x < 0.0).map(|p| p.1).sum::<f32>() / near.iter().filter(|(x, _)| *x < 0.0).count() as f32;
        let right = near.iter().filter(|(x, _)| *x > 0.0).map(|p| p.1).sum::<f32>() / near.iter().filter(|(x, _)| *x > 0.0).count() as f32;
        assert!((left - right).abs() < 0.015, "left {left}, right {right} beside the seam");
        // A gap too wide for exposure is left alone.
        let far = flat(0.9);
        let views_far = [views[0], BakeView { pose: Pose::IDENTITY, image: &far, masked: false }];
        let r = level(&mesh, &bvh, &labels, &views_far, &frags, &mut tex.clone(), &LevelOptions::default()).unwrap();
        assert_eq!(r.seam_terms, 0, "{r:?}");
        // Nothing to level with one view.
        let one = vec![0u32; mesh.faces.len()];
        let r = level(&mesh, &bvh, &one, &views, &frags, &mut tex.clone(), &LevelOptions::default()).unwrap();
        assert_eq!(r.seam_terms, 0);
    }
}
