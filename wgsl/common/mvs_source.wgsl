// A source view of the multi-view stereo kernels (mvs_sweep,
// mvs_consistency): cam_src_from_cam_ref as rows of R, then t, and where
// its data starts in the kernel's image or depth array. Host twin:
// `GpuSource` in src/geometry/mvs.rs.
struct Source {
    rot0: vec4<f32>,
    rot1: vec4<f32>,
    rot2: vec4<f32>,
    trans: vec4<f32>,
    base: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}
