//! Typed kernels, after brush: one Rust type per WGSL file, carrying its
//! parameter struct and its bindings in declared order.
//!
//! Binding convention (group 0): binding 0 is the kernel's `Params` uniform;
//! bindings 1.. follow `KernelSpec::storage`: storage buffers, uniform
//! blocks for small tables that every invocation walks in step
//! (`Access::Uniform`), or read-only textures for images sampled at
//! scattered places (`Access::Texture`).
//! The registry checks the WGSL's own declarations against this at load, so
//! a swapped-in shader with the wrong interface is refused with a message,
//! not a driver crash.

use bytemuck::Pod;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Access {
    Read,
    ReadWrite,
    /// A read-only uniform block of at most the adapter's uniform binding
    /// size (64 KiB on lavapipe). For tables that all invocations read at
    /// the same index at the same time: GPUs broadcast that from their
    /// constant cache, and llvmpipe turns it into a branch-free gather,
    /// where every storage load inside a loop is a per-lane scalar loop
    /// with a branch per lane (Mesa 22, `emit_load_mem`), which was 95% of
    /// `p3p_score`'s time.
    Uniform,
    /// A read-only `texture_2d_array<u32>` (`Rgba32Uint` texels, see
    /// `buffer::GpuTexture`), read with `textureLoad`. For images that every
    /// lane samples somewhere else: llvmpipe fetches texels with a
    /// branch-free gather, where a storage load is the per-lane loop above
    /// (the patch matchers' images: 94% of `dense_epipolar`'s time was its
    /// storage loads). GPUs cache textures for 2D locality too.
    Texture,
}

/// What a dispatch binds at one of `KernelSpec::storage`'s slots.
#[derive(Clone, Copy)]
pub enum Bind<'a> {
    Buffer(&'a wgpu::Buffer),
    Texture(&'a wgpu::TextureView),
}

impl<'a> From<&'a wgpu::Buffer> for Bind<'a> {
    fn from(b: &'a wgpu::Buffer) -> Self {
        Bind::Buffer(b)
    }
}

impl<'a> From<&'a super::GpuBuffer> for Bind<'a> {
    fn from(b: &'a super::GpuBuffer) -> Self {
        Bind::Buffer(&b.buffer)
    }
}

impl<'a> From<&'a super::buffer::GpuTexture> for Bind<'a> {
    fn from(t: &'a super::buffer::GpuTexture) -> Self {
        Bind::Texture(&t.view)
    }
}

#[derive(Clone, Copy, Debug)]
pub struct KernelSpec {
    /// The file stem in `wgsl/`, also the override file name.
    pub name: &'static str,
    pub entry: &'static str,
    pub storage: &'static [Access],
    /// The WGSL names of bindings 1.. (`storage`'s), which the registry
    /// checks, so that a shader whose bindings were renumbered is refused
    /// rather than handed the wrong buffers.
    pub bindings: &'static [&'static str],
    /// A workgroup size the host depends on (tile kernels map one group
    /// to one tile), or `None` when the host reads it from the shader.
    pub workgroup: Option<[u32; 3]>,
}

pub trait Kernel {
    const SPEC: KernelSpec;
    type Params: Pod + super::uniform::UniformLayout;
}

/// Values for a kernel's WGSL `override` declarations. Each distinct set is
/// its own pipeline (specialised by the driver), cached like any other.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Constants(Vec<(&'static str, f64)>);

impl Constants {
    pub fn new(values: &[(&'static str, f64)]) -> Self {
        let mut v = values.to_vec();
        v.sort_by(|a, b| a.0.cmp(b.0));
        Self(v)
    }

    pub fn as_slice(&self) -> &[(&'static str, f64)] {
        &self.0
    }

    /// A cache key: names and exact bit patterns.
    pub fn key(&self) -> String {
        self.0.iter().map(|(k, v)| format!("{k}={:x}", v.to_bits())).collect::<Vec<_>>().join(",")
    }
}

/// How many workgroups a dispatch needs, in one linear count.
///
/// Kernels index workgroups linearly as `wid.x + wid.y * nwg.x` (see
/// `wgsl/common/dispatch.wgsl`), so the host is free to fold the count into
/// two dimensions when it exceeds the per-dimension limit (65535 on most
/// adapters). Shaders bound-check against their own item counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Workgroups(pub u64);

impl Workgroups {
    /// Enough groups for `items` invocations of `group_size` each.
    pub fn for_items(items: u64, group_size: u32) -> Self {
        Self(items.div_ceil(group_size as u64))
    }

    /// Fold into `(x, y, 1)` with `x, y <= max_per_dim`; `None` if even that cannot hold it.
    pub fn fold(self, max_per_dim: u32) -> Option<[u32; 3]> {
        let max = max_per_dim.max(1) as u64;
        if self.0 == 0 {
            return Some([0, 1, 1]);
        }
        if self.0 <= max {
            return Some([self.0 as u32, 1, 1]);
        }
        let y = self.0.div_ceil(max);
        let x = self.0.div_ceil(y);
        (y <= max).then_some([x as u32, y as u32, 1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fold_covers_every_group_without_exceeding_limits() {
        for &n in &[0u64, 1, 65535, 65536, 70000, 65535 * 3 + 1, 1 << 31] {
            let [x, y, z] = Workgroups(n).fold(65535).unwrap();
            assert!(x <= 65535 && y <= 65535 && z == 1);
            assert!(x as u64 * y as u64 >= n, "{n}");
            // No more than one partial row of waste.
            assert!((x as u64 * y as u64) < n + x as u64 || n == 0);
        }
        assert!(Workgroups(65536 * 65536).fold(65535).is_none());
        assert_eq!(Workgroups::for_items(65, 64).0, 2);
    }
}
