//! Holes in an extracted mesh: its boundary loops, and patches that close
//! the ones no camera sees through.
//!
//! A marching-cubes mesh is closed except where the bounds clip it and
//! where unseen faces were removed. A camera that sees a hole's patch
//! looked through that opening at something the field put further away
//! (a window, the outside, past the bounds): the opening is measured, and
//! stays. A patch that no camera sees replaces surface the field never had
//! a view of, such as a wall's strip behind furniture; closing it keeps the
//! textured mesh free of gaps that a new viewpoint would look through.

use super::mesh::seen_among;
use crate::scene::Mesh;
use glam::Vec3;
use std::collections::HashMap;

/// What `fill_unseen` did.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct HoleFill {
    /// Boundary loops found.
    pub holes: usize,
    /// Loops closed: their patch no camera sees.
    pub filled: usize,
    pub faces_added: usize,
    /// The closed patches' area, square scene units.
    pub area_added: f32,
}

/// The share of a patch's area that cameras may see and it still closes:
/// the faces at an opening's rim graze the surface around it.
pub const MAX_SEEN: f32 = 0.05;

/// Loops longer than this stay open: the bounds' clip, not a hole.
pub const MAX_LOOP: usize = 4096;

/// The mesh's boundary loops, each a vertex cycle in the direction of its
/// faces' boundary edges (`v[i] -> v[i+1]` is some face's edge with no
/// face on its other side). Chains that do not close (at non-manifold
/// vertices) are left out. Deterministic: loops start at their smallest
/// unused edge in face order.
pub fn boundary_loops(m: &Mesh) -> Vec<Vec<u32>> {
    let mut count: HashMap<(u32, u32), u32> = HashMap::new();
    for f in m.faces.iter().filter(|f| f[0] != f[1] && f[1] != f[2] && f[0] != f[2]) {
        for k in 0..3 {
            *count.entry((f[k], f[(k + 1) % 3])).or_default() += 1;
        }
    }
    let is_boundary = |a: u32, b: u32| count.get(&(a, b)) == Some(&1) && !count.contains_key(&(b, a));
    // Outgoing boundary edges per vertex, in face order.
    let mut next: HashMap<u32, Vec<u32>> = HashMap::new();
    let mut order = Vec::new();
    for f in &m.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            if a != b && is_boundary(a, b) {
                next.entry(a).or_default().push(b);
                order.push((a, b));
            }
        }
    }
    let mut used: HashMap<(u32, u32), bool> = order.iter().map(|&e| (e, false)).collect();
    let mut loops = Vec::new();
    for &(a0, b0) in &order {
        if used[&(a0, b0)] {
            continue;
        }
        used.insert((a0, b0), true);
        let mut cycle = vec![a0];
        let mut at = b0;
        let closed = loop {
            if at == a0 {
                break true;
            }
            let Some(&b) = next[&at].iter().find(|&&b| !used[&(at, b)]) else { break false };
            used.insert((at, b), true);
            cycle.push(at);
            at = b;
            if cycle.len() > MAX_LOOP {
                break false;
            }
        };
        if closed {
            loops.extend(simple_loops(cycle));
        }
    }
    loops
}

/// A cycle that passes a vertex twice (two holes meeting at a corner) as
/// the simple loops it is made of, so that no patch face repeats a vertex.
fn simple_loops(cycle: Vec<u32>) -> Vec<Vec<u32>> {
    let mut out = Vec::new();
    let mut stack: Vec<u32> = Vec::with_capacity(cycle.len());
    for v in cycle {
        if let Some(j) = stack.iter().position(|&u| u == v) {
            out.push(stack.split_off(j));
        }
        stack.push(v);
    }
    out.push(stack);
    out.retain(|l| l.len() >= 3);
    out
}

/// Triangles that close `cycle` (a boundary loop as `boundary_loops` gives
/// it), wound to match the faces around it, and no new vertices: ears are
/// clipped smallest interior angle first, the angles measured about the
/// loop's mean normal, so a roughly planar hole is cut like a polygon and
/// a bent one still closes.
pub fn close_loop(vertices: &[Vec3], cycle: &[u32]) -> Vec<[u32; 3]> {
    let p = |i: u32| vertices[i as usize];
    // Newell's normal of the loop; its sign follows the boundary's
    // direction, which runs clockwise seen from the faces' outside.
    let mut n = Vec3::ZERO;
    for (k, &a) in cycle.iter().enumerate() {
        let b = cycle[(k + 1) % cycle.len()];
        n += p(a).cross(p(b));
    }
    let n = n.normalize_or_zero();
    let mut ring: Vec<u32> = cycle.to_vec();
    let mut faces = Vec::with_capacity(cycle.len().saturating_sub(2));
    // Interior angle at ring[i]: the patch lies to the left of the
    // reversed boundary, that is turning about -n.
    let angle = |ring: &[u32], i: usize| {
        let len = ring.len();
        let (a, v, b) = (p(ring[(i + len - 1) % len]), p(ring[i]), p(ring[(i + 1) % len]));
        let (u, w) = (a - v, b - v);
        let s = -n.dot(u.cross(w));
        let c = u.dot(w);
        let t = s.atan2(c);
        if t < 0.0 {
            t + std::f32::consts::TAU
        } else {
            t
        }
    };
    while ring.len() > 3 {
        let best = (0..ring.len()).min_by(|&i, &j| angle(&ring, i).total_cmp(&angle(&ring, j))).unwrap_or(0);
        let len = ring.len();
        let (a, v, b) = (ring[(best + len - 1) % len], ring[best], ring[(best + 1) % len]);
        faces.push([b, v, a]);
        ring.remove(best);
    }
    if let [a, v, b] = ring[..] {
        faces.push([b, v, a]);
    }
    faces
}

/// The mesh with every hole closed whose patch no camera at `centres`
/// sees (at most `max_seen` of its area seen, for the faces that graze
/// the opening's rim), and what was closed.
pub fn fill_unseen(m: &Mesh, centres: &[Vec3], max_seen: f32) -> (Mesh, HoleFill) {
    let loops = boundary_loops(m);
    let mut all = m.clone();
    let mut patches = Vec::with_capacity(loops.len());
    for cycle in &loops {
        let first = all.faces.len();
        all.faces.extend(close_loop(&m.vertices, cycle));
        patches.push(first..all.faces.len());
    }
    let base = m.faces.len();
    let seen = seen_among(&all, centres, base);
    let area = |f: usize| {
        let [a, b, c] = all.faces[f].map(|i| all.vertices[i as usize]);
        0.5 * (b - a).cross(c - a).length()
    };
    let mut keep = vec![true; all.faces.len()];
    let mut fill = HoleFill { holes: loops.len(), ..Default::default() };
    for r in patches {
        let total: f32 = r.clone().map(area).sum();
        let seen_area: f32 = r.clone().filter(|&f| seen[f - base]).map(area).sum();
        let closes = seen_area <= max_seen * total;
        for f in r.clone() {
            keep[f] = closes;
        }
        if closes {
            fill.filled += 1;
            fill.faces_added += r.len();
            fill.area_added += total;
        }
    }
    // Vertices are all kept (patches add none), so the indices stand.
    all.faces = all.faces.into_iter().zip(&keep).filter(|(_, &k)| k).map(|(f, _)| f).collect();
    (all, fill)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::mesh::topology;

    /// A closed box of `n` x `n` quads a side, centred at the origin with
    /// half-size 1, faces wound outwards; `open` drops the +x side's quads
    /// whose centres are within `r` of the side's centre.
    fn box_mesh(n: usize, open: f32) -> Mesh {
        let mut tris = Vec::new();
        for axis in 0..3 {
            for sign in [-1.0f32, 1.0] {
                let frame = |u: f32, v: f32| {
                    let mut q = [0.0f32; 3];
                    q[axis] = sign;
                    q[(axis + 1) % 3] = u;
                    q[(axis + 2) % 3] = v;
                    Vec3::from(q)
                };
                for i in 0..n {
                    for j in 0..n {
                        let s = |k: usize| -1.0 + 2.0 * k as f32 / n as f32;
                        let (u0, u1, v0, v1) = (s(i), s(i + 1), s(j), s(j + 1));
                        if axis == 0 && sign > 0.0 && (0.5 * (u0 + u1)).hypot(0.5 * (v0 + v1)) < open {
                            continue;
                        }
                        let (a, b, c, d) = (frame(u0, v0), frame(u1, v0), frame(u1, v1), frame(u0, v1));
                        if sign > 0.0 {
                            tris.extend([[a, b, c], [a, c, d]]);
                        } else {
                            tris.extend([[a, c, b], [a, d, c]]);
                        }
                    }
                }
            }
        }
        Mesh::from_triangles(tris)
    }

    #[test]
    fn a_hole_nobody_sees_is_closed_and_the_box_is_whole_again() {
        let m = box_mesh(8, 0.6);
        assert!(crate::geometry::mesh::signed_volume(&box_mesh(8, 0.0)) > 0.0, "the box winds outwards");
        let loops = boundary_loops(&m);
        assert_eq!(loops.len(), 1, "{loops:?}");
        assert_eq!(topology(&m).boundary_edges, loops[0].len());
        // A camera at the far side, outside, behind the box: the -x wall
        // hides the hole in +x.
        let (closed, fill) = fill_unseen(&m, &[Vec3::new(-3.0, 0.1, 0.2)], 0.05);
        assert_eq!((fill.holes, fill.filled), (1, 1), "{fill:?}");
        assert_eq!(fill.faces_added, loops[0].len() - 2);
        let t = topology(&closed);
        assert!(t.is_watertight(), "{t:?}");
        // The patch lies in the x = 1 plane it replaces, with its area.
        let removed = box_mesh(8, 0.0).area() - m.area();
        assert!((fill.area_added - removed).abs() < 1e-4 * removed, "{} vs {removed}", fill.area_added);
        let vol = crate::geometry::mesh::signed_volume(&closed);
        assert!((vol - 8.0).abs() < 1e-4, "{vol}");
    }

    #[test]
    fn a_hole_a_camera_looks_through_stays_open() {
        let m = box_mesh(8, 0.6);
        for c in [Vec3::ZERO, Vec3::new(3.0, 0.1, -0.1)] {
            let (out, fill) = fill_unseen(&m, &[Vec3::new(-3.0, 0.0, 0.0), c], 0.05);
            assert_eq!((fill.holes, fill.filled, fill.faces_added), (1, 0, 0), "camera at {c}: {fill:?}");
            assert_eq!(out.faces, m.faces);
        }
    }

    #[test]
    fn non_convex_and_bent_loops_close_without_flipped_faces() {
        // An L-shaped hole: two arms of quads removed from the top side.
        let mut m = box_mesh(6, 0.0);
        let top: Vec<usize> = (0..m.faces.len())
            .filter(|&f| {
                let [a, b, c] = m.faces[f].map(|i| m.vertices[i as usize]);
                let q = (a + b + c) / 3.0;
                (q.z - 1.0).abs() < 1e-6 && ((q.x > 0.0 && q.y.abs() < 0.3) || (q.y > 0.0 && q.x.abs() < 0.3))
            })
            .collect();
        m.faces = m.faces.iter().enumerate().filter(|(f, _)| !top.contains(f)).map(|(_, f)| *f).collect();
        let (closed, fill) = fill_unseen(&m, &[Vec3::new(0.0, 0.0, -3.0)], 0.05);
        assert_eq!(fill.filled, 1, "{fill:?}");
        let t = topology(&closed);
        assert!(t.is_watertight(), "{t:?}");
        // Every patch face faces up, as the top it replaces.
        for f in &closed.faces[m.faces.len()..] {
            let [a, b, c] = f.map(|i| closed.vertices[i as usize]);
            assert!((b - a).cross(c - a).z > 0.0, "a flipped patch face {f:?}");
        }
        // A hole bent over an edge of the box (a strip around the +x, +z
        // edge) closes too.
        let mut m = box_mesh(6, 0.0);
        let strip = |q: Vec3| q.x > 0.3 && q.z > 0.3 && q.y.abs() < 0.34;
        m.faces.retain(|f| !f.iter().all(|&i| strip(m.vertices[i as usize])));
        let (closed, fill) = fill_unseen(&m, &[Vec3::new(-3.0, 0.0, -3.0)], 0.05);
        assert_eq!(fill.filled, 1, "{fill:?}");
        assert!(topology(&closed).is_watertight(), "{:?}", topology(&closed));
    }

    #[test]
    fn a_loop_through_a_vertex_twice_is_two_loops() {
        assert_eq!(simple_loops(vec![0, 1, 2, 3, 4, 2, 5]), vec![vec![2, 3, 4], vec![0, 1, 2, 5]]);
        // Two square holes that share a corner vertex close into two fans
        // with no face repeating a vertex.
        let mut m = box_mesh(4, 0.0);
        // Centroids in the quadrants' quads (0, 0.5)^2 and (-0.5, 0)^2 of the top.
        let hole = |q: Vec3| (q.z - 1.0).abs() < 1e-6 && q.x * q.y > 0.0 && q.x.abs() < 0.5 && q.y.abs() < 0.5;
        m.faces.retain(|f| !hole(f.map(|i| m.vertices[i as usize]).iter().sum::<Vec3>() / 3.0));
        let loops = boundary_loops(&m);
        assert_eq!(loops.len(), 2, "{loops:?}");
        let (closed, fill) = fill_unseen(&m, &[Vec3::new(0.0, 0.0, -3.0)], 0.05);
        assert_eq!(fill.filled, 2);
        let t = topology(&closed);
        assert!(t.is_watertight() && t.degenerate_faces == 0, "{t:?}");
    }

    #[test]
    fn a_closed_or_empty_mesh_has_no_holes() {
        assert!(boundary_loops(&box_mesh(3, 0.0)).is_empty());
        assert!(boundary_loops(&Mesh::default()).is_empty());
        let (m, fill) = fill_unseen(&Mesh::default(), &[Vec3::ZERO], 0.05);
        assert_eq!((m.faces.len(), fill), (0, HoleFill::default()));
        assert!(close_loop(&[Vec3::ZERO, Vec3::X, Vec3::Y], &[0, 1, 2]) == vec![[2, 1, 0]]);
    }
}
