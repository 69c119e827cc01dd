// RGBA8 packing as src/raster.rs does it: round half up (WGSL's
// pack4x8unorm rounds half to even, which would differ by one level).
fn pack_rgba8(v: vec4<f32>) -> u32 {
    let q = vec4<u32>(floor(clamp(v, vec4<f32>(0.0), vec4<f32>(1.0)) * 255.0 + 0.5));
    return q.x | (q.y << 8u) | (q.z << 16u) | (q.w << 24u);
}
