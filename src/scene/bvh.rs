//! A triangle BVH built on the host by obvhs and flattened for the GPU
//! (`wgsl/common/bvh.wgsl`). Triangles are reordered so that every leaf's
//! triangles are contiguous. The CPU traversal here is the shader's twin:
//! same node order, same slab and Moller-Trumbore arithmetic in f32.
//! `nearest` (closest point on the mesh) serves camera clearance checks and
//! the geometry metrics.

use glam::{Vec3, Vec3A};

/// A triangle and its material's index (the synthetic scenes' materials;
/// 0 where a mesh has none).
#[derive(Clone, Copy, Debug)]
pub struct Tri {
    pub v: [Vec3; 3],
    pub material: u32,
}

/// `Node` in `wgsl/common/bvh.wgsl`: inner nodes have `count == 0` and
/// children `first` and `first + 1`; leaves hold triangles `first..first+count`.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Node {
    pub min: [f32; 3],
    pub count: u32,
    pub max: [f32; 3],
    pub first: u32,
}

/// `Tri` in `wgsl/common/bvh.wgsl`: a vertex, two edges and the material.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuTri {
    pub v0: [f32; 3],
    pub material: u32,
    pub e1: [f32; 3],
    pub _p0: u32,
    pub e2: [f32; 3],
    pub _p1: u32,
}

pub struct Bvh {
    pub nodes: Vec<Node>,
    pub tris: Vec<GpuTri>,
}

/// A `Bvh` as the kernels read it (`wgsl/common/bvh.wgsl`): nodes and
/// triangles as textures (`Access::Texture`), since the lanes of a group
/// walk different nodes.
#[derive(Clone)]
pub struct GpuBvh {
    pub nodes: crate::gpu::GpuTexture,
    pub tris: crate::gpu::GpuTexture,
}

/// Most triangles a `GpuBvh` holds on `ctx`: its nodes (up to two a
/// triangle, two texels each) fill `TEXEL_ROW`-wide rows up to the
/// adapter's texture side.
pub fn gpu_capacity(ctx: &crate::gpu::GpuContext) -> usize {
    (crate::gpu::buffer::TEXEL_ROW as u64 * ctx.limits.max_texture_dimension_2d as u64 / 4) as usize
}

impl Bvh {
    pub fn upload(&self, ctx: &crate::gpu::GpuContext) -> Result<GpuBvh, crate::gpu::GpuError> {
        use crate::gpu::buffer::upload_texels;
        Ok(GpuBvh {
            nodes: upload_texels(ctx, "bvh nodes", bytemuck::cast_slice(&self.nodes))?,
            tris: upload_texels(ctx, "bvh triangles", bytemuck::cast_slice(&self.tris))?,
        })
    }
}

/// Traversal stack depth of the shader; `build` checks the tree fits.
pub const STACK: usize = 64;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub t: f32,
    /// Index into `Bvh::tris`.
    pub tri: u32,
}

/// Zero direction components become tiny ones, so 1/d is finite and the
/// slab test never sees 0 * inf. The shader does the same.
pub fn safe_inverse(d: Vec3) -> Vec3 {
    let fix = |x: f32| {
        if x.abs() < 1e-20 {
            if x < 0.0 {
                -1e-20
            } else {
                1e-20
            }
        } else {
            x
        }
    };
    Vec3::ONE / Vec3::new(fix(d.x), fix(d.y), fix(d.z))
}

fn slab(o: Vec3, inv: Vec3, n: &Node, t_max: f32) -> Option<f32> {
    let t0 = (Vec3::from(n.min) - o) * inv;
    let t1 = (Vec3::from(n.max) - o) * inv;
    let tn = t0.min(t1);
    let tf = t0.max(t1);
    let enter = tn.x.max(tn.y).max(tn.z).max(0.0);
    let exit = tf.x.min(tf.y).min(tf.z).min(t_max);
    (enter <= exit).then_some(enter)
}

/// Moller-Trumbore, both faces; the hit distance if in `(t_min, t_max)`.
pub fn intersect(o: Vec3, d: Vec3, tri: &GpuTri, t_min: f32, t_max: f32) -> Option<f32> {
    let e1 = Vec3::from(tri.e1);
    let e2 = Vec3::from(tri.e2);
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-12 {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - Vec3::from(tri.v0);
    let u = s.dot(p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(e1);
    let v = d.dot(q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = e2.dot(q) * inv;
    (t > t_min && t < t_max).then_some(t)
}

impl Bvh {
    pub fn build(tris: &[Tri]) -> Self {
        if tris.is_empty() {
            return Self { nodes: vec![Node { min: [0.0; 3], count: 0, max: [0.0; 3], first: u32::MAX }], tris: vec![] };
        }
        let otris: Vec<obvhs::triangle::Triangle> = tris
            .iter()
            .map(|t| obvhs::triangle::Triangle { v0: Vec3A::from(t.v[0]), v1: Vec3A::from(t.v[1]), v2: Vec3A::from(t.v[2]) })
            .collect();
        let bvh = obvhs::bvh2::builder::build_bvh2_from_tris(&otris, obvhs::BvhBuildParams::medium_build(), &mut Default::default());
        let nodes: Vec<Node> = bvh
            .nodes
            .iter()
            .map(|n| Node { min: n.aabb.min.to_array(), count: n.prim_count, max: n.aabb.max.to_array(), first: n.first_index })
            .collect();
        let gtris = bvh
            .primitive_indices
            .iter()
            .map(|&i| {
                let t = &tris[i as usize];
                GpuTri {
                    v0: t.v[0].to_array(),
                    material: t.material,
                    e1: (t.v[1] - t.v[0]).to_array(),
                    _p0: 0,
                    e2: (t.v[2] - t.v[0]).to_array(),
                    _p1: 0,
                }
            })
            .collect();
        let out = Self { nodes, tris: gtris };
        assert!(out.depth() < STACK, "BVH depth {} exceeds the traversal stack", out.depth());
        out
    }

    pub fn depth(&self) -> usize {
        fn rec(nodes: &[Node], i: usize) -> usize {
            let n = &nodes[i];
            if n.count > 0 || n.first == u32::MAX {
                1
            } else {
                1 + rec(nodes, n.first as usize).max(rec(nodes, n.first as usize + 1))
            }
        }
        rec(&self.nodes, 0)
    }

    /// Closest hit in `(t_min, t_max)`, in the shader's traversal order.
    pub fn closest(&self, o: Vec3, d: Vec3, t_min: f32, t_max: f32) -> Option<Hit> {
        self.traverse(o, d, t_min, t_max, false)
    }

    /// Whether anything lies in `(t_min, t_max)` (shadow rays).
    pub fn occluded(&self, o: Vec3, d: Vec3, t_min: f32, t_max: f32) -> bool {
        self.traverse(o, d, t_min, t_max, true).is_some()
    }

    fn traverse(&self, o: Vec3, d: Vec3, t_min: f32, t_max: f32, any: bool) -> Option<Hit> {
        if self.tris.is_empty() {
            return None;
        }
        let inv = safe_inverse(d);
        let mut best: Option<Hit> = None;
        let mut t_best = t_max;
        let mut stack = [0u32; STACK];
        let mut sp = 1usize;
        slab(o, inv, &self.nodes[0], t_best)?;
        while sp > 0 {
            sp -= 1;
            let n = &self.nodes[stack[sp] as usize];
            if n.count > 0 {
                for k in n.first..n.first + n.count {
                    if let Some(t) = intersect(o, d, &self.tris[k as usize], t_min, t_best) {
                        t_best = t;
                        best = Some(Hit { t, tri: k });
                        if any {
                            return best;
                        }
                    }
                }
                continue;
            }
            let (l, r) = (n.first, n.first + 1);
            let tl = slab(o, inv, &self.nodes[l as usize], t_best);
            let tr = slab(o, inv, &self.nodes[r as usize], t_best);
            match (tl, tr) {
                (Some(a), Some(b)) => {
                    // Push the far child first so the near one pops next.
                    let (near, far) = if a <= b { (l, r) } else { (r, l) };
                    stack[sp] = far;
                    stack[sp + 1] = near;
                    sp += 2;
                }
                (Some(_), None) => {
                    stack[sp] = l;
                    sp += 1;
                }
                (None, Some(_)) => {
                    stack[sp] = r;
                    sp += 1;
                }
                (None, None) => {}
            }
        }
        best
    }

    /// The unit geometric normal of triangle `k` (not oriented).
    pub fn normal(&self, k: u32) -> Vec3 {
        let t = &self.tris[k as usize];
        Vec3::from(t.e1).cross(Vec3::from(t.e2)).normalize_or_zero()
    }

    /// Distance from `p` to the nearest point on any triangle (infinite when empty).
    pub fn nearest(&self, p: Vec3) -> f32 {
        if self.tris.is_empty() {
            return f32::INFINITY;
        }
        let box_dist2 = |n: &Node| {
            let q = p.clamp(Vec3::from(n.min), Vec3::from(n.max));
            (q - p).length_squared()
        };
        let mut best = f32::INFINITY;
        let mut stack = vec![0u32];
        while let Some(i) = stack.pop() {
            let n = &self.nodes[i as usize];
            if box_dist2(n) >= best {
                continue;
            }
            if n.count > 0 {
                for k in n.first..n.first + n.count {
                    let t = &self.tris[k as usize];
                    let a = Vec3::from(t.v0);
                    let q = closest_on_triangle(p, a, a + Vec3::from(t.e1), a + Vec3::from(t.e2));
                    best = best.min((q - p).length_squared());
                }
            } else {
                let (l, r) = (n.first, n.first + 1);
                let (dl, dr) = (box_dist2(&self.nodes[l as usize]), box_dist2(&self.nodes[r as usize]));
                if dl <= dr {
                    stack.push(r);
                    stack.push(l);
                } else {
                    stack.push(l);
                    stack.push(r);
                }
            }
        }
        best.sqrt()
    }
}

/// Closest point on triangle `abc` to `p` (Ericson, Real-Time Collision Detection 5.1.5).
pub fn closest_on_triangle(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> Vec3 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube_tris() -> Vec<Tri> {
        // A unit cube's six faces as 12 triangles, plus a far quad.
        let p = |x: f32, y: f32, z: f32| Vec3::new(x, y, z);
        let q = |a, b, c, d| [Tri { v: [a, b, c], material: 0 }, Tri { v: [a, c, d], material: 0 }];
        let mut t = vec![];
        t.extend(q(p(0., 0., 0.), p(1., 0., 0.), p(1., 1., 0.), p(0., 1., 0.)));
        t.extend(q(p(0., 0., 1.), p(1., 0., 1.), p(1., 1., 1.), p(0., 1., 1.)));
        t.extend(q(p(0., 0., 0.), p(0., 1., 0.), p(0., 1., 1.), p(0., 0., 1.)));
        t.extend(q(p(1., 0., 0.), p(1., 1., 0.), p(1., 1., 1.), p(1., 0., 1.)));
        t.extend(q(p(0., 0., 0.), p(1., 0., 0.), p(1., 0., 1.), p(0., 0., 1.)));
        t.extend(q(p(0., 1., 0.), p(1., 1., 0.), p(1., 1., 1.), p(0., 1., 1.)));
        t
    }

    #[test]
    fn rays_hit_the_near_face_and_brute_force_agrees() {
        let tris = cube_tris();
        let bvh = Bvh::build(&tris);
        let h = bvh.closest(Vec3::new(0.5, 0.5, -2.0), Vec3::Z, 0.0, 100.0).unwrap();
        assert!((h.t - 2.0).abs() < 1e-6);
        // From inside, every direction hits at distance <= sqrt(3)/2 + eps.
        for i in 0..200 {
            let a = i as f32 * 0.731;
            let d = Vec3::new(a.cos() * (a * 0.3).sin(), (a * 0.3).cos(), a.sin() * (a * 0.3).sin()).normalize();
            let o = Vec3::splat(0.5);
            let got = bvh.closest(o, d, 0.0, 100.0).unwrap().t;
            let brute = bvh.tris.iter().filter_map(|t| intersect(o, d, t, 0.0, 100.0)).fold(f32::INFINITY, f32::min);
            assert_eq!(got, brute);
            assert!(bvh.occluded(o, d, 0.0, 100.0));
            assert!(!bvh.occluded(o, d, 0.0, got * 0.5));
        }
        assert!(bvh.closest(Vec3::new(5.0, 5.0, 5.0), Vec3::X, 0.0, 100.0).is_none());
    }

    #[test]
    fn nearest_point_distance() {
        let bvh = Bvh::build(&cube_tris());
        assert!((bvh.nearest(Vec3::new(0.5, 0.5, 0.5)) - 0.5).abs() < 1e-6);
        assert!((bvh.nearest(Vec3::new(0.5, 0.5, 3.0)) - 2.0).abs() < 1e-6);
        assert!((bvh.nearest(Vec3::new(2.0, 2.0, 0.5)) - 2f32.sqrt()).abs() < 1e-5);
        assert_eq!(Bvh::build(&[]).nearest(Vec3::ZERO), f32::INFINITY);
    }
}
