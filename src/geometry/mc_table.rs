//! The marching-cubes case table, derived rather than typed in.
//!
//! Corner `i` of a cell sits at offset `(i & 1, (i >> 1) & 1, (i >> 2) & 1)`.
//! Edge `e` joins corners `EDGES[e].0 < EDGES[e].1`, which differ in one
//! bit: the edge's axis. A corner is inside when its value is below the
//! level.
//!
//! For each of the 256 sign patterns, every cube face whose corners change
//! sign contributes iso-line segments, each joining the two crossings that
//! bound one run of inside corners along the face (so a face with four
//! crossings separates its two inside corners). The rule depends only on the
//! face's four signs, so two cells that share a face draw the same segments
//! on it: the surface is closed wherever the field is. Segments are directed
//! (exit crossing to entry crossing, walking the face counter-clockwise from
//! outside), they chain into loops, and each loop becomes a triangle fan
//! whose winding puts the outside (values above the level) on the front.

/// Corner pairs of the 12 cell edges.
pub const EDGES: [(u8, u8); 12] = {
    let mut e = [(0u8, 0u8); 12];
    let mut n = 0;
    let mut a = 0u8;
    while a < 8 {
        let mut bit = 0;
        while bit < 3 {
            if a & (1 << bit) == 0 {
                e[n] = (a, a | (1 << bit));
                n += 1;
            }
            bit += 1;
        }
        a += 1;
    }
    e
};

/// The most triangles one case produces (checked by `table`).
pub const MAX_TRIANGLES: usize = 12;

/// Triangles (as edge indices) of each case.
#[derive(Clone, Debug)]
pub struct CaseTable {
    pub triangles: Vec<Vec<[u8; 3]>>,
}

fn corner(i: u8) -> [i32; 3] {
    [(i & 1) as i32, ((i >> 1) & 1) as i32, ((i >> 2) & 1) as i32]
}

fn edge_index(a: u8, b: u8) -> usize {
    let (a, b) = if a < b { (a, b) } else { (b, a) };
    EDGES.iter().position(|&e| e == (a, b)).expect("adjacent corners")
}

/// The six faces, each as four corners counter-clockwise seen from outside.
fn faces() -> Vec<[u8; 4]> {
    let mut out = vec![];
    for axis in 0..3 {
        for side in 0..2 {
            let mut c: Vec<u8> = (0..8u8).filter(|&i| corner(i)[axis] == side).collect();
            let n = {
                let mut n = [0.0f64; 3];
                n[axis] = if side == 1 { 1.0 } else { -1.0 };
                n
            };
            let centre = [0.5f64; 3];
            let rel = |i: u8| {
                let p = corner(i);
                [p[0] as f64 - centre[0], p[1] as f64 - centre[1], p[2] as f64 - centre[2]]
            };
            // Angle around the outward normal in a right-handed face basis.
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let sign = n[axis];
            c.sort_by(|&a, &b| {
                let ang = |i: u8| {
                    let r = rel(i);
                    (sign * r[v]).atan2(r[u])
                };
                ang(a).total_cmp(&ang(b))
            });
            out.push([c[0], c[1], c[2], c[3]]);
        }
    }
    out
}

/// Directed segments (from edge, to edge) of one face for the inside mask.
fn face_segments(face: &[u8; 4], inside: u8) -> Vec<(usize, usize)> {
    let is_in = |c: u8| inside & (1 << c) != 0;
    let mut exits = vec![];
    let mut entries = vec![];
    for k in 0..4 {
        let (a, b) = (face[k], face[(k + 1) % 4]);
        match (is_in(a), is_in(b)) {
            (true, false) => exits.push((k, edge_index(a, b))),
            (false, true) => entries.push((k, edge_index(a, b))),
            _ => {}
        }
    }
    // Each inside run is entered, then left, walking counter-clockwise; its
    // segment runs from where it is left back to where it was entered.
    exits
        .iter()
        .map(|&(k, ex)| {
            let run_entry =
                entries.iter().min_by_key(|&&(j, _)| (k + 4 - j) % 4).map(|&(_, en)| en).expect("a run that is left was entered");
            (ex, run_entry)
        })
        .collect()
}

/// Faces (as bit masks of the 6) that the grid edge `e` lies on.
fn edge_faces(e: u8) -> u8 {
    let (a, b) = EDGES[e as usize];
    let (pa, pb) = (corner(a), corner(b));
    let mut m = 0;
    for axis in 0..3 {
        if pa[axis] == pb[axis] {
            m |= 1 << (2 * axis + pa[axis] as usize);
        }
    }
    m
}

/// Triangulate a loop without a diagonal between two vertices on one cube
/// face. Such a diagonal would lie in the face, where the neighbouring cell
/// may draw the same one: four triangles on one edge. Diagonals between
/// edges with no common face run through the cell's interior, so no other
/// cell has them and the mesh stays manifold.
fn triangulate(lp: &[u8], out: &mut Vec<[u8; 3]>) -> bool {
    let n = lp.len();
    if n < 3 {
        return n == 0;
    }
    if n == 3 {
        out.push([lp[0], lp[1], lp[2]]);
        return true;
    }
    let ok = |i: usize, j: usize| {
        let adjacent = (i + 1) % n == j || (j + 1) % n == i;
        adjacent || edge_faces(lp[i]) & edge_faces(lp[j]) == 0
    };
    // The triangle on the side (0, 1) has its apex at some k; the loop
    // splits into the parts before and after it.
    for k in 2..n {
        if !ok(1, k) || !ok(k, 0) {
            continue;
        }
        let mark = out.len();
        out.push([lp[0], lp[1], lp[k]]);
        let right: Vec<u8> = lp[1..=k].to_vec();
        let left: Vec<u8> = lp[k..].iter().chain(std::iter::once(&lp[0])).copied().collect();
        if (right.len() < 3 || triangulate(&right, out)) && (left.len() < 3 || triangulate(&left, out)) {
            return true;
        }
        out.truncate(mark);
    }
    false
}

/// Build the table for all 256 cases.
pub fn table() -> CaseTable {
    let faces = faces();
    let mut triangles = Vec::with_capacity(256);
    for case in 0..=255u8 {
        let mut next: [Option<usize>; 12] = [None; 12];
        for f in &faces {
            for (from, to) in face_segments(f, case) {
                debug_assert!(next[from].is_none());
                next[from] = Some(to);
            }
        }
        let mut seen = [false; 12];
        let mut tris = vec![];
        for start in 0..12 {
            if seen[start] || next[start].is_none() {
                continue;
            }
            let mut lp = vec![];
            let mut e = start;
            while !seen[e] {
                seen[e] = true;
                lp.push(e as u8);
                e = next[e].expect("segments close into loops");
            }
            // The chain runs clockwise around the inside seen from the
            // outside; reverse so the front faces the outside.
            lp.reverse();
            let mut out = vec![];
            if !triangulate(&lp, &mut out) {
                panic!("case {case}: loop {lp:?} has no triangulation inside the cell");
            }
            tris.extend(out);
        }
        assert!(tris.len() <= MAX_TRIANGLES, "case {case}: {} triangles", tris.len());
        triangles.push(tris);
    }
    CaseTable { triangles }
}

impl CaseTable {
    /// Flat layout for the GPU: per case, a count word, then
    /// `MAX_TRIANGLES` triangles of three edge indices.
    pub fn words(&self) -> Vec<u32> {
        let stride = 1 + 3 * MAX_TRIANGLES;
        let mut w = vec![0u32; 256 * stride];
        for (c, tris) in self.triangles.iter().enumerate() {
            w[c * stride] = tris.len() as u32;
            for (k, t) in tris.iter().enumerate() {
                for j in 0..3 {
                    w[c * stride + 1 + 3 * k + j] = t[j] as u32;
                }
            }
        }
        w
    }
}

/// Words per case in `CaseTable::words`.
pub const CASE_WORDS: usize = 1 + 3 * MAX_TRIANGLES;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faces_are_counter_clockwise_from_outside() {
        for f in faces() {
            let p: Vec<[i32; 3]> = f.iter().map(|&c| corner(c)).collect();
            let d = |a: [i32; 3], b: [i32; 3]| [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let (e1, e2) = (d(p[0], p[1]), d(p[1], p[2]));
            let n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
            let centre: Vec<f64> = (0..3).map(|k| p.iter().map(|q| q[k] as f64).sum::<f64>() / 4.0 - 0.5).collect();
            let dot: f64 = (0..3).map(|k| n[k] as f64 * centre[k]).sum();
            assert!(dot > 0.0, "face {f:?} winds inwards");
        }
    }

    #[test]
    fn single_corner_cases_are_one_triangle_facing_away_from_the_corner() {
        let t = table();
        assert!(t.triangles[0].is_empty() && t.triangles[255].is_empty());
        for c in 0..8u8 {
            let tris = &t.triangles[1 << c];
            assert_eq!(tris.len(), 1, "corner {c}");
            let mid = |e: u8| {
                let (a, b) = EDGES[e as usize];
                let (pa, pb) = (corner(a), corner(b));
                [0, 1, 2].map(|k| (pa[k] + pb[k]) as f64 / 2.0)
            };
            let [a, b, cc] = tris[0].map(mid);
            let (u, v) = ([0, 1, 2].map(|k| b[k] - a[k]), [0, 1, 2].map(|k| cc[k] - a[k]));
            let n = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
            let p = corner(c);
            // The normal points from the inside corner towards the rest of the cube.
            let away: f64 = (0..3).map(|k| n[k] * (0.5 - p[k] as f64)).sum();
            assert!(away > 0.0, "corner {c}: normal {n:?}");
        }
    }

    #[test]
    fn complementary_cases_use_the_same_edges() {
        let t = table();
        for c in 0..=255usize {
            let edges = |tris: &Vec<[u8; 3]>| {
                let mut e: Vec<u8> = tris.iter().flatten().copied().collect();
                e.sort();
                e.dedup();
                e
            };
            assert_eq!(edges(&t.triangles[c]), edges(&t.triangles[255 - c]), "case {c}");
        }
    }
}
