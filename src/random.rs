//! The CPU twins of `wgsl/common/random.wgsl`, which kernels and their
//! references draw the same numbers with.

/// Twin of `pcg_hash` in `wgsl/common/random.wgsl`.
pub fn pcg_hash(v: u32) -> u32 {
    let state = v.wrapping_mul(747796405).wrapping_add(2891336453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277803737);
    (word >> 22) ^ word
}
