// Layout of one observation's bundle-adjustment block (f32 words), written
// by ba_linearize and summed by ba_reduce_cameras and ba_reduce_points;
// mirrored in src/sfm/bundle/linearize.rs. The camera terms (JCC, GC) and
// the point terms (JPP, GP, COST) are each contiguous, so that one
// reduction sums each, and each part starts on a vec4: the kernels move
// whole vec4s (a storage access on lavapipe is a loop over the lanes, so a
// vec4 costs about what an f32 does). Unlisted words are zero.
const JCC: u32 = 0u;   // camera-camera, upper triangle by rows (21)
const GC: u32 = 21u;   // camera gradient J_c^T w r (6)
const JPP: u32 = 28u;  // point-point, upper triangle (6)
const GP: u32 = 34u;   // point gradient J_p^T w r (3)
const COST: u32 = 37u; // robust cost of the observation
const JCP: u32 = 40u;  // camera-point, 6x3 by rows (18)
const BLOCK: u32 = 60u;
const CAMERA_WORDS: u32 = 28u; // JCC..GC and one zero
const POINT_WORDS: u32 = 12u;  // JPP..COST and two zeros
// The same in vec4s.
const BLOCK4: u32 = 15u;
const CAMERA4: u32 = 7u;
const POINT4: u32 = 3u;
const JPP4: u32 = 7u;
