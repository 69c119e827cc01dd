// Layout of the bundle-adjustment terms (f32 words), written by
// ba_linearize and summed by ba_reduce_cameras and ba_reduce_points;
// mirrored in src/sfm/bundle/linearize.rs. Every part is whole vec4s,
// because the kernels move whole vec4s (a storage access on lavapipe is a
// loop over the lanes, so a vec4 costs about what an f32 does). Unlisted
// words are zero.
//
// Per lane (RUN observation slots of one camera), summed: the camera terms
//   JCC camera-camera, upper triangle by rows (21), GC camera gradient (6).
// Per observation slot: the point terms
//   JPP point-point, upper triangle (6), GP point gradient (3), COST (1),
// and the camera-point terms JCP, 6x3 by rows (18).
const RUN: u32 = 16u;    // observation slots per lane, all of one camera
const CAMERA4: u32 = 7u; // JCC, GC and one zero
const POINT4: u32 = 3u;  // JPP, GP, COST and two zeros
const JCP4: u32 = 5u;    // JCP and two zeros
const PADDING: u32 = 0xffffffffu; // the point index of an empty slot
