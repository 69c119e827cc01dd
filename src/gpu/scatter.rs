//! How a backward kernel adds gradients into a shared buffer (a hash table,
//! a texture): hardware float atomics where the adapter has them, else a
//! compare-and-swap loop. Each such kernel comes as a pair of WGSL files,
//! `NAME.wgsl` and `NAME_cas.wgsl`.

use super::GpuContext;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scatter {
    /// `atomicAdd` on `atomic<f32>` (SHADER_FLOAT32_ATOMIC).
    FloatAtomics,
    /// A compare-and-swap loop on the f32's bits: any adapter.
    CompareAndSwap,
}

impl Scatter {
    /// Float atomics where the adapter has them.
    pub fn best(ctx: &GpuContext) -> Self {
        if ctx.features.contains(wgpu::Features::SHADER_FLOAT32_ATOMIC) {
            Scatter::FloatAtomics
        } else {
            Scatter::CompareAndSwap
        }
    }
}
