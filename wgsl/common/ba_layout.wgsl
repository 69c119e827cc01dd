// Layout of one observation's bundle-adjustment block (f32 words), written
// by ba_linearize and summed by ba_reduce_cameras and ba_reduce_points;
// mirrored in src/sfm/bundle/linearize.rs. The camera terms (JCC, GC) and
// the point terms (JPP, GP, COST) are each contiguous, so that one
// reduction sums each.
const JCC: u32 = 0u;   // camera-camera, upper triangle by rows (21)
const GC: u32 = 21u;   // camera gradient J_c^T w r (6)
const JPP: u32 = 27u;  // point-point, upper triangle (6)
const GP: u32 = 33u;   // point gradient J_p^T w r (3)
const COST: u32 = 36u; // robust cost of the observation
const JCP: u32 = 37u;  // camera-point, 6x3 by rows (18)
const BLOCK: u32 = 56u; // 55 used
const CAMERA_WORDS: u32 = 27u; // JCC..GC
const POINT_WORDS: u32 = 10u;  // JPP..COST
