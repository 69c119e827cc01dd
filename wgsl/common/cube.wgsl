// Cube faces, ordered +X, -X, +Y, -Y, +Z, -Z; twin: src/camera/cube.rs.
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

// Panorama-frame direction (not normalised) of continuous face pixel coordinates.
fn face_pixel_dir(f: u32, x: f32, y: f32, size: f32) -> vec3<f32> {
    let h = 0.5 * size;
    return face_axes(f) * vec3<f32>(x / h - 1.0, y / h - 1.0, 1.0);
}

struct FacePoint {
    face: u32,
    p: vec2<f32>,
}

// The face a direction falls on (largest axis; ties to x, then y) and its pixel coordinates.
fn dir_to_face(d: vec3<f32>, size: f32) -> FacePoint {
    let a = abs(d);
    var f: u32;
    if a.x >= a.y && a.x >= a.z {
        f = select(1u, 0u, d.x >= 0.0);
    } else if a.y >= a.z {
        f = select(3u, 2u, d.y >= 0.0);
    } else {
        f = select(5u, 4u, d.z >= 0.0);
    }
    let m = face_axes(f);
    // The transpose maps panorama directions into the face frame.
    let q = transpose(m) * d;
    let h = 0.5 * size;
    return FacePoint(f, vec2<f32>((q.x / q.z + 1.0) * h, (q.y / q.z + 1.0) * h));
}
