// BVH traversal over `nodes` and `tris`, each a `texture_2d_array<u32>`
// declared by the importing kernel: a node is two texels and a triangle
// three, row-major in rows of TEXEL_ROW texels (`gpu::buffer::upload_texels`).
// Textures, not storage buffers: the lanes of a group visit different
// nodes, and on lavapipe such a storage load is a loop over the lanes with
// a branch each, a texel fetch a gather. Twin: src/scene/bvh.rs (same
// node order and arithmetic). Inner nodes: count == 0, children first and
// first + 1; leaves: triangles first .. first + count.

struct Node {
    min: vec3<f32>,
    count: u32,
    max: vec3<f32>,
    first: u32,
}

struct Tri {
    v0: vec3<f32>,
    material: u32,
    e1: vec3<f32>,
    _p0: u32,
    e2: vec3<f32>,
    _p1: u32,
}

struct Hit {
    t: f32,
    // 0xffffffff for a miss
    tri: u32,
}

const NO_HIT: u32 = 0xffffffffu;
const TEXEL_ROW: u32 = 4096u;

fn node_texel(i: u32) -> vec4<u32> {
    return textureLoad(nodes, vec2<u32>(i % TEXEL_ROW, i / TEXEL_ROW), 0, 0);
}

fn tri_texel(i: u32) -> vec4<u32> {
    return textureLoad(tris, vec2<u32>(i % TEXEL_ROW, i / TEXEL_ROW), 0, 0);
}

fn load_node(i: u32) -> Node {
    let a = node_texel(2u * i);
    let b = node_texel(2u * i + 1u);
    return Node(bitcast<vec3<f32>>(a.xyz), a.w, bitcast<vec3<f32>>(b.xyz), b.w);
}

fn load_tri(k: u32) -> Tri {
    let a = tri_texel(3u * k);
    let b = tri_texel(3u * k + 1u);
    let c = tri_texel(3u * k + 2u);
    return Tri(bitcast<vec3<f32>>(a.xyz), a.w, bitcast<vec3<f32>>(b.xyz), b.w, bitcast<vec3<f32>>(c.xyz), c.w);
}
const STACK: u32 = 64u;

fn safe_inverse(d: vec3<f32>) -> vec3<f32> {
    let tiny = select(vec3<f32>(1e-20), vec3<f32>(-1e-20), d < vec3<f32>(0.0));
    return vec3<f32>(1.0) / select(d, tiny, abs(d) < vec3<f32>(1e-20));
}

// Entry distance into the node's box, or -1 for a miss.
fn slab(o: vec3<f32>, inv: vec3<f32>, n: Node, t_max: f32) -> f32 {
    let t0 = (n.min - o) * inv;
    let t1 = (n.max - o) * inv;
    let tn = min(t0, t1);
    let tf = max(t0, t1);
    let enter = max(max(max(tn.x, tn.y), tn.z), 0.0);
    let exit = min(min(min(tf.x, tf.y), tf.z), t_max);
    return select(-1.0, enter, enter <= exit);
}

// Moller-Trumbore, both faces; the distance, or -1.
fn intersect_tri(o: vec3<f32>, d: vec3<f32>, tri: Tri, t_min: f32, t_max: f32) -> f32 {
    let p = cross(d, tri.e2);
    let det = dot(tri.e1, p);
    if abs(det) < 1e-12 {
        return -1.0;
    }
    let inv = 1.0 / det;
    let s = o - tri.v0;
    let u = dot(s, p) * inv;
    if u < 0.0 || u > 1.0 {
        return -1.0;
    }
    let q = cross(s, tri.e1);
    let v = dot(d, q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return -1.0;
    }
    let t = dot(tri.e2, q) * inv;
    return select(-1.0, t, t > t_min && t < t_max);
}

// Closest hit in (t_min, t_max); with `any`, the first hit found.
fn trace(o: vec3<f32>, d: vec3<f32>, t_min: f32, t_max: f32, any: bool, n_tris: u32) -> Hit {
    var best = Hit(t_max, NO_HIT);
    if n_tris == 0u {
        return best;
    }
    let inv = safe_inverse(d);
    var stack: array<u32, STACK>;
    var sp = 0u;
    if slab(o, inv, load_node(0u), t_max) >= 0.0 {
        stack[0] = 0u;
        sp = 1u;
    }
    while sp > 0u {
        sp -= 1u;
        let n = load_node(stack[sp]);
        if n.count > 0u {
            for (var k = n.first; k < n.first + n.count; k++) {
                let t = intersect_tri(o, d, load_tri(k), t_min, best.t);
                if t >= 0.0 {
                    best = Hit(t, k);
                    if any {
                        return best;
                    }
                }
            }
            continue;
        }
        let l = n.first;
        let r = n.first + 1u;
        let tl = slab(o, inv, load_node(l), best.t);
        let tr = slab(o, inv, load_node(r), best.t);
        if tl >= 0.0 && tr >= 0.0 {
            // Far child first, so the near one pops next.
            let near_is_l = tl <= tr;
            stack[sp] = select(l, r, near_is_l);
            stack[sp + 1u] = select(r, l, near_is_l);
            sp += 2u;
        } else if tl >= 0.0 {
            stack[sp] = l;
            sp += 1u;
        } else if tr >= 0.0 {
            stack[sp] = r;
            sp += 1u;
        }
    }
    return best;
}
