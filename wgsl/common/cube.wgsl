// Cube faces, ordered +X, -X, +Y, -Y, +Z, -Z; twin: src/scene/camera/cube.rs.
// Columns of face_axes are the face's right, down and forward in the panorama frame.

fn face_axes(f: u32) -> mat3x3<f32> {
    switch f {
        case 0u: { return mat3x3<f32>(vec3<f32>(0.0, 0.0, -1.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(1.0, 0.0, 0.0)); }
        case 1u: { return mat3x3<f32>(vec3<f32>(0.0, 0.0, 1.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(-1.0, 0.0, 0.0)); }
        case 2u: { return mat3x3<f32>(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 0.0, -1.0), vec3<f32>(0.0, 1.0, 0.0)); }
        case 3u: { return mat3x3<f32>(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 0.0, 1.0), vec3<f32>(0.0, -1.0, 0.0)); }
        case 4u: { return mat3x3<f32>(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, 1.0)); }
        default: { return mat3x3<f32>(vec3<f32>(-1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, -1.0)); }
    }
}

// Panorama-frame direction (not normalised) of continuous face pixel
// coordinates: face_axes(f) * (u, v, 1), written out with selects so that a
// per-lane face does not diverge (see dir_to_face). Exact, as on the CPU.
fn face_pixel_dir(f: u32, x: f32, y: f32, size: f32) -> vec3<f32> {
    let h = 0.5 * size;
    let u = x / h - 1.0;
    let v = y / h - 1.0;
    let sg = select(-1.0, 1.0, (f & 1u) == 0u);
    let axis = f >> 1u;
    let on_z = vec3<f32>(sg * u, v, sg);
    let on_y = vec3<f32>(u, sg, -sg * v);
    let on_x = vec3<f32>(sg, v, -sg * u);
    return select(select(on_z, on_y, axis == 1u), on_x, axis == 0u);
}

struct FacePoint {
    face: u32,
    p: vec2<f32>,
}

// The face a direction falls on (largest axis; ties to x, then y) and its
// pixel coordinates. Written out per axis rather than through face_axes: a
// switch on a per-pixel face diverges across SIMD lanes. The arithmetic is
// the same as src/scene/camera/cube.rs (dots with unit axes are exact).
fn dir_to_face(d: vec3<f32>, size: f32) -> FacePoint {
    let a = abs(d);
    var f: u32;
    var uv: vec2<f32>;
    var depth: f32;
    if a.x >= a.y && a.x >= a.z {
        f = select(1u, 0u, d.x >= 0.0);
        uv = vec2<f32>(select(d.z, -d.z, d.x >= 0.0), d.y);
        depth = a.x;
    } else if a.y >= a.z {
        f = select(3u, 2u, d.y >= 0.0);
        uv = vec2<f32>(d.x, select(d.z, -d.z, d.y >= 0.0));
        depth = a.y;
    } else {
        f = select(5u, 4u, d.z >= 0.0);
        uv = vec2<f32>(select(-d.x, d.x, d.z >= 0.0), d.y);
        depth = a.z;
    }
    let h = 0.5 * size;
    return FacePoint(f, (uv / depth + 1.0) * h);
}
