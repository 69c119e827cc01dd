// How a fragment's diffuse lookup changes as its hit slides on its face's
// plane along the fragment's ray (the pose and the vertex gradients,
// wgsl/texture_pose_grad.wgsl and texture_vertex_grad_fixed.wgsl; CPU
// twin: `pixel_jacobian` in src/texture/pose_grad.rs). The importing
// kernel declares `params` (width, height, levels of K_d's chain, center
// of the view, lod_bias), `face_uv` (six a face), `face_verts` (nine a
// face: v0, e1 = v1 - v0, e2 = v2 - v0), `texels` (RGB, the chain's
// levels one after the other) and `lod` (a level of detail per pixel).
#import texel

fn corner(face: u32, k: u32) -> vec3<f32> {
    let b = 9u * face + 3u * k;
    return vec3<f32>(face_verts[b], face_verts[b + 1u], face_verts[b + 2u]);
}

fn corner_uv(face: u32, k: u32) -> vec2<f32> {
    let b = 6u * face + 2u * k;
    return vec2<f32>(face_uv[b], face_uv[b + 1u]);
}

// d(rgb)/du and d(rgb)/dv of a lookup.
struct UvGrad {
    du: vec3<f32>,
    dv: vec3<f32>,
}

fn texel3(i: u32) -> vec3<f32> {
    let b = 3u * i;
    return vec3<f32>(texels[b], texels[b + 1u], texels[b + 2u]);
}

// The bilinear lookup's derivative at level k, times scale.
fn level_uv_grad(uv: vec2<f32>, k: u32, scale: f32) -> UvGrad {
    let l = mip_level(params.width, params.height, k);
    let t = bilinear_taps(uv, l.width, l.height);
    let fx = t.weight.y + t.weight.w;
    let fy = t.weight.z + t.weight.w;
    let a = texel3(t.idx.x + l.offset);
    let b = texel3(t.idx.y + l.offset);
    let d = texel3(t.idx.z + l.offset);
    let e = texel3(t.idx.w + l.offset);
    let du = ((1.0 - fy) * (b - a) + fy * (e - d)) * (f32(l.width) * scale);
    let dv = ((1.0 - fx) * (d - a) + fx * (e - b)) * (f32(l.height) * scale);
    return UvGrad(du, dv);
}

fn uv_grad(uv: vec2<f32>, lod_i: f32) -> UvGrad {
    if params.levels <= 1u {
        return level_uv_grad(uv, 0u, 1.0);
    }
    let top = f32(params.levels - 1u);
    let l = select(0.0, clamp(lod_i + params.lod_bias, 0.0, top), lod_i >= 0.0);
    let k0 = min(u32(floor(l)), params.levels - 1u);
    let f = l - f32(k0);
    if k0 + 1u >= params.levels || f == 0.0 {
        return level_uv_grad(uv, k0, 1.0);
    }
    let lo = level_uv_grad(uv, k0, 1.0 - f);
    let hi = level_uv_grad(uv, k0 + 1u, f);
    return UvGrad(lo.du + hi.du, lo.dv + hi.dv);
}

// How a motion x of the hit moves the uv: along the ray back onto the
// plane (B x = x - dir (n . x) / nd), then onto the face's corners.
struct Slide {
    dir: vec3<f32>,
    n_over_nd: vec3<f32>,
    du1: vec2<f32>,
    du2: vec2<f32>,
    m1: vec3<f32>,
    m2: vec3<f32>,
}

fn column(s: Slide, g: UvGrad, x: vec3<f32>) -> vec3<f32> {
    let p = x - s.dir * dot(s.n_over_nd, x);
    let duv = s.du1 * dot(s.m1, p) + s.du2 * dot(s.m2, p);
    return g.du * duv.x + g.dv * duv.y;
}

// A fragment's slide: where its hit is (q, from the view's centre), how a
// motion of the hit moves the uv, and the lookup's uv gradient; `ok` is
// false where the ray runs along the face's plane (its hit would slide
// without bound).
struct HitSlide {
    ok: bool,
    q: vec3<f32>,
    slide: Slide,
    grad: UvGrad,
}

fn hit_slide(i: u32, face: u32, b1: f32, b2: f32) -> HitSlide {
    let v0 = corner(face, 0u);
    let e1 = corner(face, 1u);
    let e2 = corner(face, 2u);
    let nrm = cross(e1, e2);
    let nn = dot(nrm, nrm);
    let q = v0 + b1 * e1 + b2 * e2 - params.center;
    let dir = normalize(q);
    let nd = dot(nrm, dir);
    let z = vec3<f32>(0.0);
    let z2 = vec2<f32>(0.0);
    if !(nn > 0.0 && abs(nd) > 1e-4 * sqrt(nn)) {
        return HitSlide(false, q, Slide(z, z, z2, z2, z, z), UvGrad(z, z));
    }
    let m1 = cross(e2, nrm) / nn;
    let m2 = cross(nrm, e1) / nn;
    let uv0 = corner_uv(face, 0u);
    let du1 = corner_uv(face, 1u) - uv0;
    let du2 = corner_uv(face, 2u) - uv0;
    var l = 0.0;
    if params.levels > 1u {
        l = lod[i];
    }
    let g = uv_grad(fragment_uv(face, b1, b2), l);
    return HitSlide(true, q, Slide(dir, nrm / nd, du1, du2, m1, m2), g);
}
