// One pose of a batch of patch-matching work (dense_epipolar,
// patch_refine): many poses, and the panoramas of many pairs, go into one
// dispatch, so that a large GPU is not left waiting on the host between
// small ones. Each query names its job by the index in its vec4's w.
// Twin: `PoseJob` in src/sfm/dense.rs.

struct PoseJob {
    rot0: vec4<f32>,    // rows of R of cam2_from_cam1
    rot1: vec4<f32>,
    rot2: vec4<f32>,
    trans: vec4<f32>,   // t of cam2_from_cam1 (any scale)
    layers: vec4<u32>,  // x: image 1's layer of `images`, y: image 2's
}
