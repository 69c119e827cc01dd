//! The UV atlas: charts by normal clustering, each flattened by projection
//! onto its axis plane, packed on shelves with gutters, plus the dilation
//! that fills the gutters after a texture is baked.
//!
//! Indoor meshes are mostly walls, floors and ceilings, so the clusters are
//! the six axis directions of the mesh's frame (a box projection): a chart
//! is a connected set of faces whose normals lie nearest the same axis, and
//! projecting it along that axis keeps every face's shape up to a stretch of
//! at most 1/cos(54.7 deg) = 1.73 in one direction (none for faces square to
//! the axis). A texel has the same size in metres everywhere.
//!
//! The atlas is built once per mesh on the host: it is graph work over
//! faces, not a per-pixel loop.

use super::raster::Fragment;
use crate::scene::Mesh;
use anyhow::{bail, Result};
use glam::{Vec2, Vec3};
use std::collections::HashMap;

#[derive(Clone, Copy, Debug)]
pub struct AtlasOptions {
    /// The atlas's largest side, texels.
    pub max_size: u32,
    /// Empty texels around each chart, so that bilinear lookups and
    /// dilation never reach a neighbouring chart.
    pub gutter: u32,
    /// Texel size in scene units; `None`: the smallest that fits `max_size`.
    pub texel: Option<f32>,
}

impl Default for AtlasOptions {
    fn default() -> Self {
        Self { max_size: 2048, gutter: 2, texel: None }
    }
}

/// One chart: its faces, the axis it is projected along (0..6: +X, -X, +Y,
/// -Y, +Z, -Z) and its rectangle in the atlas (gutters included).
#[derive(Clone, Debug, PartialEq)]
pub struct Chart {
    pub faces: Vec<u32>,
    pub axis: u8,
    pub offset: [u32; 2],
    pub size: [u32; 2],
}

#[derive(Clone, Debug, PartialEq)]
pub struct Atlas {
    pub width: u32,
    pub height: u32,
    /// Scene units per texel.
    pub texel: f32,
    /// (u, v) of each face's three corners, six per face, in [0, 1]; the
    /// layout `sample` and `wgsl/common/texel.wgsl` read.
    pub face_uv: Vec<f32>,
    pub face_chart: Vec<u32>,
    pub charts: Vec<Chart>,
}

/// The axis label (0..6) nearest a normal: the largest component and its sign.
fn axis_of(n: Vec3) -> u8 {
    let a = n.abs();
    let (k, v) = if a.x >= a.y && a.x >= a.z {
        (0, n.x)
    } else if a.y >= a.z {
        (1, n.y)
    } else {
        (2, n.z)
    };
    2 * k + u8::from(v < 0.0)
}

fn axis_dir(label: u8) -> Vec3 {
    let mut d = Vec3::ZERO;
    d[(label / 2) as usize] = if label.is_multiple_of(2) { 1.0 } else { -1.0 };
    d
}

/// The two in-plane coordinates of a point for charts along `label`'s axis.
fn project(label: u8, p: Vec3) -> Vec2 {
    match label / 2 {
        0 => Vec2::new(p.z, p.y),
        1 => Vec2::new(p.x, p.z),
        _ => Vec2::new(p.x, p.y),
    }
}

/// Faces across each face's edges (a non-manifold edge links all its
/// faces), in a fixed order; symmetric. The atlas and the view selection
/// both walk it.
pub fn adjacency(mesh: &Mesh) -> Vec<Vec<u32>> {
    let mut edges: HashMap<(u32, u32), Vec<u32>> = HashMap::new();
    for (i, f) in mesh.faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            edges.entry((a.min(b), a.max(b))).or_default().push(i as u32);
        }
    }
    let mut adj = vec![Vec::new(); mesh.faces.len()];
    let mut keys: Vec<_> = edges.into_iter().collect();
    // Sorted, so that the labels' smoothing and the charts do not depend on
    // the hash map's order.
    keys.sort_unstable_by_key(|(k, _)| *k);
    for (_, faces) in keys {
        for &a in &faces {
            for &b in &faces {
                if a != b {
                    adj[a as usize].push(b);
                }
            }
        }
    }
    adj
}

/// Axis labels, then a few rounds in which a face takes the label most of
/// its neighbours have, if its normal is within 60 degrees of that axis:
/// marching-cubes noise otherwise breaks walls into confetti charts.
fn labels(normals: &[Vec3], adj: &[Vec<u32>]) -> Vec<u8> {
    let mut l: Vec<u8> = normals.iter().map(|&n| axis_of(n)).collect();
    for _ in 0..3 {
        let prev = l.clone();
        for (i, nb) in adj.iter().enumerate() {
            let mut count = [0usize; 6];
            nb.iter().for_each(|&j| count[prev[j as usize] as usize] += 1);
            let (best, &c) = count.iter().enumerate().max_by_key(|(k, &c)| (c, usize::MAX - k)).unwrap();
            if best as u8 != prev[i] && 2 * c > nb.len() && normals[i].dot(axis_dir(best as u8)) > 0.5 {
                l[i] = best as u8;
            }
        }
    }
    l
}

/// Connected runs of same-label faces, in order of their first face.
fn components(l: &[u8], adj: &[Vec<u32>]) -> Vec<Vec<u32>> {
    let mut chart = vec![u32::MAX; l.len()];
    let mut out = Vec::new();
    for seed in 0..l.len() {
        if chart[seed] != u32::MAX {
            continue;
        }
        let id = out.len() as u32;
        let mut faces = vec![seed as u32];
        chart[seed] = id;
        let mut k = 0;
        while k < faces.len() {
            let f = faces[k] as usize;
            k += 1;
            for &g in &adj[f] {
                if chart[g as usize] == u32::MAX && l[g as usize] == l[f] {
                    chart[g as usize] = id;
                    faces.push(g);
                }
            }
        }
        out.push(faces);
    }
    out
}

/// Charts smaller than this are merged into a neighbour where their normals allow.
const MIN_CHART_FACES: usize = 16;

/// Relabels each small chart to the label it shares most edges with, when
/// every one of its faces is within 66 degrees of that axis (a stretch of
/// at most 2.5), and charts again: what the label smoothing leaves of
/// islands along 45-degree bands.
fn merge_small(normals: &[Vec3], adj: &[Vec<u32>], l: &mut [u8]) -> Vec<Vec<u32>> {
    let mut charts = components(l, adj);
    for _ in 0..4 {
        let mut changed = false;
        for faces in charts.iter().filter(|c| c.len() < MIN_CHART_FACES) {
            let own = l[faces[0] as usize];
            let mut count = [0usize; 6];
            for &f in faces {
                adj[f as usize].iter().filter(|&&g| l[g as usize] != own).for_each(|&g| count[l[g as usize] as usize] += 1);
            }
            let mut order: Vec<u8> = (0..6u8).filter(|&k| count[k as usize] > 0).collect();
            order.sort_by_key(|&k| (std::cmp::Reverse(count[k as usize]), k));
            if let Some(&to) = order.iter().find(|&&k| faces.iter().all(|&f| normals[f as usize].dot(axis_dir(k)) > 0.4)) {
                faces.iter().for_each(|&f| l[f as usize] = to);
                changed = true;
            }
        }
        if !changed {
            break;
        }
        charts = components(l, adj);
    }
    charts
}

/// Shelf packing of rectangles (tallest first) into rows of `width`;
/// the offsets and the height used, or `None` when a rectangle is wider.
fn pack(sizes: &[[u32; 2]], width: u32) -> Option<(Vec<[u32; 2]>, u32)> {
    let mut order: Vec<usize> = (0..sizes.len()).collect();
    order.sort_by_key(|&i| (std::cmp::Reverse(sizes[i][1]), std::cmp::Reverse(sizes[i][0]), i));
    let mut offsets = vec![[0u32; 2]; sizes.len()];
    let (mut x, mut y, mut shelf) = (0u32, 0u32, 0u32);
    for i in order {
        let [w, h] = sizes[i];
        if w > width {
            return None;
        }
        if x + w > width {
            y += shelf;
            x = 0;
            shelf = 0;
        }
        offsets[i] = [x, y];
        x += w;
        shelf = shelf.max(h);
    }
    Some((offsets, y + shelf))
}

struct Flat {
    faces: Vec<u32>,
    axis: u8,
    min: Vec2,
    extent: Vec2,
}

fn rect(f: &Flat, texel: f32, gutter: u32) -> [u32; 2] {
    let n = (f.extent / texel).ceil();
    [n.x as u32 + 1 + 2 * gutter, n.y as u32 + 1 + 2 * gutter]
}

/// Charts, their flattening and packing, and each face corner's uv.
pub fn build(mesh: &Mesh, o: &AtlasOptions) -> Result<Atlas> {
    if mesh.faces.is_empty() {
        bail!("atlas: the mesh has no faces to texture");
    }
    if o.max_size < 8 || o.max_size > 16384 {
        bail!("atlas: a largest side of {} texels is outside 8..=16384", o.max_size);
    }
    if let Some(t) = o.texel {
        if !(t > 0.0 && t.is_finite()) {
            bail!("atlas: texel size {t} must be positive");
        }
    }
    let n = mesh.vertices.len();
    if let Some(f) = mesh.faces.iter().find(|f| f.iter().any(|&v| v as usize >= n)) {
        bail!("atlas: face {f:?} refers to a vertex past the {n} the mesh has");
    }
    let corners = |f: &[u32; 3]| f.map(|v| mesh.vertices[v as usize]);
    let normals: Vec<Vec3> = mesh
        .faces
        .iter()
        .map(|f| {
            let [a, b, c] = corners(f);
            (b - a).cross(c - a).normalize_or_zero()
        })
        .collect();
    let area: f32 = mesh
        .faces
        .iter()
        .map(|f| {
            let [a, b, c] = corners(f);
            0.5 * (b - a).cross(c - a).length()
        })
        .sum();
    let adj = adjacency(mesh);
    let mut l = labels(&normals, &adj);
    let flats: Vec<Flat> = merge_small(&normals, &adj, &mut l)
        .into_iter()
        .map(|faces| {
            let axis = l[faces[0] as usize];
            let (mut lo, mut hi) = (Vec2::splat(f32::INFINITY), Vec2::splat(f32::NEG_INFINITY));
            for &f in &faces {
                for p in corners(&mesh.faces[f as usize]) {
                    let q = project(axis, p);
                    lo = lo.min(q);
                    hi = hi.max(q);
                }
            }
            Flat { faces, axis, min: lo, extent: hi - lo }
        })
        .collect();
    if flats.iter().any(|f| !f.extent.is_finite()) {
        bail!("atlas: the mesh has a vertex that is not finite");
    }
    // The smallest texel that packs: a first guess from the area at half
    // the atlas filled, then 10% larger until it fits.
    let side = o.max_size as f32;
    let mut texel = o.texel.unwrap_or_else(|| (area.max(1e-12) / (0.5 * side * side)).sqrt());
    let (offsets, used) = loop {
        let sizes: Vec<[u32; 2]> = flats.iter().map(|f| rect(f, texel, o.gutter)).collect();
        match pack(&sizes, o.max_size) {
            Some((off, h)) if h <= o.max_size => break (off, h),
            _ if o.texel.is_some() => {
                bail!(
                    "atlas: {} charts at {texel} per texel do not fit {}x{} texels; pass a larger texel or atlas",
                    flats.len(),
                    side,
                    side
                )
            }
            // Every chart is already its smallest (one texel and its gutter).
            _ if sizes.iter().all(|s| *s == [1 + 2 * o.gutter; 2]) => {
                bail!(
                    "atlas: {} charts of at least {g}x{g} texels (a gutter of {}) do not fit {side}x{side}; give a smaller gutter or a larger atlas",
                    flats.len(),
                    o.gutter,
                    g = 1 + 2 * o.gutter
                )
            }
            _ => texel *= 1.1,
        }
    };
    let (width, height) = (o.max_size, used.next_multiple_of(4).max(4));
    let mut face_uv = vec![0.0f32; 6 * mesh.faces.len()];
    let mut face_chart = vec![0u32; mesh.faces.len()];
    let mut charts = Vec::with_capacity(flats.len());
    let g = o.gutter as f32 + 0.5;
    for (c, (f, off)) in flats.into_iter().zip(offsets).enumerate() {
        for &fi in &f.faces {
            face_chart[fi as usize] = c as u32;
            for (k, p) in corners(&mesh.faces[fi as usize]).into_iter().enumerate() {
                let t = (project(f.axis, p) - f.min) / texel;
                face_uv[6 * fi as usize + 2 * k] = (off[0] as f32 + g + t.x) / width as f32;
                face_uv[6 * fi as usize + 2 * k + 1] = (off[1] as f32 + g + t.y) / height as f32;
            }
        }
        let size = rect(&f, texel, o.gutter);
        charts.push(Chart { faces: f.faces, axis: f.axis, offset: off, size });
    }
    Ok(Atlas { width, height, texel, face_uv, face_chart, charts })
}

impl Atlas {
    /// What each texel shows: the face whose uv triangle holds its centre
    /// (or lies within half a texel of it; the face it is most inside of
    /// where several do) and the centre's barycentrics on that face,
    /// extrapolated a little past its edges. `Fragment::EMPTY` elsewhere.
    /// The bake reads this in place of a view's fragments.
    pub fn texel_fragments(&self) -> Vec<Fragment> {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut out = vec![Fragment::EMPTY; w * h];
        // How far inside its face each texel's centre lies, in texels.
        let mut depth = vec![f32::NEG_INFINITY; w * h];
        let size = Vec2::new(self.width as f32, self.height as f32);
        for (f, uv) in self.face_uv.chunks_exact(6).enumerate() {
            let p = [0, 1, 2].map(|k| Vec2::new(uv[2 * k], uv[2 * k + 1]) * size);
            let twice_area = (p[1] - p[0]).perp_dot(p[2] - p[0]);
            if twice_area.abs() < 1e-12 {
                continue;
            }
            let s = twice_area.signum();
            let lo = (p[0].min(p[1]).min(p[2]) - 1.0).floor().max(Vec2::ZERO);
            let hi = (p[0].max(p[1]).max(p[2]) + 1.0).ceil().min(size);
            for y in lo.y as usize..hi.y as usize {
                for x in lo.x as usize..hi.x as usize {
                    let q = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                    // Signed distance to each edge, positive inside.
                    let inside = (0..3)
                        .map(|k| {
                            let (a, b) = (p[k], p[(k + 1) % 3]);
                            s * (b - a).perp_dot(q - a) / (b - a).length().max(1e-12)
                        })
                        .fold(f32::INFINITY, f32::min);
                    let i = y * w + x;
                    if inside >= -0.5 && inside > depth[i] {
                        depth[i] = inside;
                        let b1 = (q - p[0]).perp_dot(p[2] - p[0]) / twice_area;
                        let b2 = (p[1] - p[0]).perp_dot(q - p[0]) / twice_area;
                        out[i] = Fragment { face: f as u32, b1, b2, t: 0.0 };
                    }
                }
            }
        }
        out
    }

    /// Texels a bake writes and a lookup on the surface reads.
    pub fn coverage(&self) -> Vec<bool> {
        self.texel_fragments().iter().map(|f| f.hit()).collect()
    }
}

/// Fill uncovered texels from their covered 8-neighbours' mean, ring by
/// ring, `rings` times (`gutter + 1` reaches every texel of the charts'
/// rectangles, as their far sides are rounded up): the gutters then hold
/// the chart's edge colour, so
/// bilinear lookups and mip levels at a chart's border do not bleed in the
/// background. `covered` grows with the filled texels.
pub fn dilate(tex: &mut super::sample::Texture, covered: &mut [bool], rings: u32) -> Result<()> {
    let (w, h, c) = (tex.width as usize, tex.height as usize, tex.channels as usize);
    if covered.len() != w * h || tex.data.len() != w * h * c {
        bail!("dilate: {} coverage flags and {} values for {w}x{h}x{c} texels", covered.len(), tex.data.len());
    }
    for _ in 0..rings {
        let prev = covered.to_vec();
        let mut any = false;
        for y in 0..h {
            for x in 0..w {
                if prev[y * w + x] {
                    continue;
                }
                let mut sum = vec![0.0f32; c];
                let mut n = 0;
                for dy in -1i32..=1 {
                    for dx in -1i32..=1 {
                        let (nx, ny) = (x as i32 + dx, y as i32 + dy);
                        if nx < 0 || ny < 0 || nx >= w as i32 || ny >= h as i32 || !prev[ny as usize * w + nx as usize] {
                            continue;
                        }
                        let j = ny as usize * w + nx as usize;
                        sum.iter_mut().zip(&tex.data[j * c..(j + 1) * c]).for_each(|(s, v)| *s += v);
                        n += 1;
                    }
                }
                if n > 0 {
                    let i = y * w + x;
                    tex.data[i * c..(i + 1) * c].iter_mut().zip(&sum).for_each(|(d, s)| *d = s / n as f32);
                    covered[i] = true;
                    any = true;
                }
            }
        }
        if !any {
            break;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::texture::sample::Texture;

    /// A box of `n x n` quads per side, every face pointing inwards.
    fn boxed(n: u32, size: Vec3) -> Mesh {
        let mut tris = Vec::new();
        for axis in 0..3 {
            for side in [0.0f32, 1.0] {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let at = |i: u32, j: u32| {
                    let mut p = Vec3::ZERO;
                    p[axis] = side * size[axis];
                    p[u] = i as f32 / n as f32 * size[u];
                    p[v] = j as f32 / n as f32 * size[v];
                    p
                };
                for i in 0..n {
                    for j in 0..n {
                        let (a, b, c, d) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
                        tris.push([a, b, c]);
                        tris.push([a, c, d]);
                    }
                }
            }
        }
        Mesh::from_triangles(tris)
    }

    fn uv_tri(a: &Atlas, f: usize) -> [Vec2; 3] {
        let s = Vec2::new(a.width as f32, a.height as f32);
        [0, 1, 2].map(|k| Vec2::new(a.face_uv[6 * f + 2 * k], a.face_uv[6 * f + 2 * k + 1]) * s)
    }

    fn check_layout(mesh: &Mesh, a: &Atlas, gutter: u32) {
        // Rectangles inside the atlas and disjoint.
        let mut owner = vec![u32::MAX; (a.width * a.height) as usize];
        for (c, ch) in a.charts.iter().enumerate() {
            assert!(ch.offset[0] + ch.size[0] <= a.width && ch.offset[1] + ch.size[1] <= a.height, "chart {c} leaves the atlas");
            for y in ch.offset[1]..ch.offset[1] + ch.size[1] {
                for x in ch.offset[0]..ch.offset[0] + ch.size[0] {
                    let o = &mut owner[(y * a.width + x) as usize];
                    assert_eq!(*o, u32::MAX, "charts {} and {c} overlap at ({x}, {y})", *o);
                    *o = c as u32;
                }
            }
        }
        // Every face inside its chart's rectangle, clear of the gutter, and
        // with its uv area equal to its area across the axis.
        for f in 0..mesh.faces.len() {
            let ch = &a.charts[a.face_chart[f] as usize];
            assert!(ch.faces.contains(&(f as u32)));
            let t = uv_tri(a, f);
            for p in t {
                let lo = Vec2::new(ch.offset[0] as f32, ch.offset[1] as f32) + gutter as f32;
                let hi = Vec2::new((ch.offset[0] + ch.size[0]) as f32, (ch.offset[1] + ch.size[1]) as f32) - gutter as f32;
                assert!(p.cmpge(lo - 1e-3).all() && p.cmple(hi + 1e-3).all(), "face {f} corner {p} outside {lo}..{hi}");
            }
            let [v0, v1, v2] = mesh.faces[f].map(|v| mesh.vertices[v as usize]);
            let n = (v1 - v0).cross(v2 - v0);
            let across = 0.5 * n.dot(axis_dir(ch.axis)).abs();
            let uv_area = 0.5 * (t[1] - t[0]).perp_dot(t[2] - t[0]).abs() * a.texel * a.texel;
            assert!((uv_area - across).abs() <= 1e-3 * across.max(1e-6) + 1e-9, "face {f}: uv area {uv_area} against {across}");
        }
    }

    #[test]
    fn a_box_room_makes_one_undistorted_chart_per_wall() {
        let mesh = boxed(4, Vec3::new(4.0, 2.5, 3.0));
        let a = build(&mesh, &AtlasOptions { max_size: 256, gutter: 2, texel: None }).unwrap();
        assert_eq!(a.charts.len(), 6, "{:?}", a.charts.iter().map(|c| c.faces.len()).collect::<Vec<_>>());
        assert!(a.charts.iter().all(|c| c.faces.len() == 32));
        check_layout(&mesh, &a, 2);
        assert!(a.face_uv.iter().all(|&v| (0.0..=1.0).contains(&v)));
        // The texel is the smallest that packs, near the half-full guess.
        let area = 2.0 * (4.0 * 2.5 + 4.0 * 3.0 + 2.5 * 3.0);
        let used = area / (a.texel * a.texel) / (a.width * a.height) as f32;
        assert!(used > 0.3, "only {used:.2} of the atlas holds the surface");
        // Deterministic.
        assert_eq!(a, build(&mesh, &AtlasOptions { max_size: 256, gutter: 2, texel: None }).unwrap());
    }

    #[test]
    fn a_noisy_sphere_is_charted_without_confetti_and_fixed_texels_are_honoured() {
        // An icosphere-like sphere from a subdivided cube pushed outwards,
        // then jittered: normals near 45 degrees flip between axes.
        let mut mesh = boxed(12, Vec3::splat(2.0));
        let mut s = 7u64;
        for v in mesh.vertices.iter_mut() {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let jitter = ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.02;
            *v = (*v - Vec3::ONE).normalize() * (1.0 + jitter);
        }
        let a = build(&mesh, &AtlasOptions { max_size: 1024, gutter: 3, texel: Some(0.01) }).unwrap();
        assert_eq!(a.texel, 0.01);
        check_layout(&mesh, &a, 3);
        let tiny = a.charts.iter().filter(|c| c.faces.len() < 4).count();
        assert!(a.charts.len() < 60 && tiny < 20, "{} charts, {tiny} of under 4 faces", a.charts.len());
        // Too fine a texel does not fit and says so.
        let e = build(&mesh, &AtlasOptions { max_size: 64, gutter: 3, texel: Some(0.001) }).unwrap_err().to_string();
        assert!(e.contains("do not fit"), "{e}");
        assert!(build(&Mesh { vertices: vec![], faces: vec![] }, &AtlasOptions::default()).is_err());
    }

    #[test]
    fn texel_fragments_name_the_face_and_point_under_each_texel() {
        let mesh = boxed(3, Vec3::new(2.0, 1.0, 1.5));
        let a = build(&mesh, &AtlasOptions { max_size: 128, gutter: 2, texel: None }).unwrap();
        let frags = a.texel_fragments();
        let mut hits = 0;
        for (i, f) in frags.iter().enumerate().filter(|(_, f)| f.hit()) {
            hits += 1;
            // The barycentric uv is the texel's centre.
            let t = uv_tri(&a, f.face as usize);
            let q = (1.0 - f.b1 - f.b2) * t[0] + f.b1 * t[1] + f.b2 * t[2];
            let centre = Vec2::new((i as u32 % a.width) as f32 + 0.5, (i as u32 / a.width) as f32 + 0.5);
            assert!((q - centre).length() < 1e-3, "texel {i}: {q} against {centre}");
            // Inside the face, or no more than half a texel's share outside.
            assert!(f.b1 > -0.5 && f.b2 > -0.5 && f.b1 + f.b2 < 1.5, "texel {i}: {f:?}");
        }
        // Each chart's texels tile its surface: about area / texel^2 of them.
        let area = 2.0 * (2.0 * 1.0 + 2.0 * 1.5 + 1.0 * 1.5);
        let expect = area / (a.texel * a.texel);
        assert!(hits as f32 > expect && (hits as f32) < 1.6 * expect, "{hits} texels for {expect}");
    }

    #[test]
    fn coverage_and_dilation_fill_the_gutters_from_the_chart() {
        let mesh = boxed(2, Vec3::new(1.0, 1.0, 1.0));
        let a = build(&mesh, &AtlasOptions { max_size: 64, gutter: 2, texel: None }).unwrap();
        let mut cov = a.coverage();
        let covered = cov.iter().filter(|&&c| c).count();
        assert!(covered > 0 && covered < cov.len());
        let mut tex = Texture::new(a.width, a.height, 2);
        for (i, &c) in cov.iter().enumerate() {
            if c {
                tex.data[2 * i] = 1.0;
                tex.data[2 * i + 1] = 0.25;
            }
        }
        // A chart's far gutter is up to one texel wider than the gutter.
        dilate(&mut tex, &mut cov, 3).unwrap();
        // Every texel within a chart's rectangle is now filled with its colour.
        for ch in &a.charts {
            for y in ch.offset[1]..ch.offset[1] + ch.size[1] {
                for x in ch.offset[0]..ch.offset[0] + ch.size[0] {
                    let i = (y * a.width + x) as usize;
                    assert!(cov[i], "texel ({x}, {y}) of a chart was left empty");
                    assert!((tex.data[2 * i] - 1.0).abs() < 1e-6 && (tex.data[2 * i + 1] - 0.25).abs() < 1e-6);
                }
            }
        }
        assert!(dilate(&mut tex, &mut cov[1..].to_vec(), 1).is_err());
    }
}
