// Stateless random numbers: the PCG hash of Jarzynski & Olano (2020),
// "Hash Functions for GPU Rendering". Its twin is `pcg_hash` in
// src/sfm/ransac.rs; both must stay bit-identical, because RANSAC samples
// on the GPU and the CPU reference must draw the same points.
fn pcg_hash(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}
