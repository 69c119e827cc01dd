//! `wgsl/iota.wgsl`: `out[i] = a * (base + i) + b`. The smallest kernel,
//! used to exercise dispatch folding past 65535 workgroups and the chunked
//! binding of buffers larger than one storage binding.

use super::{buffer, Access, GpuContext, GpuError, Kernel, KernelSpec, Workgroups};

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub n: u32,
        pub a: u32,
        pub b: u32,
        pub base: u32,
    }
}

pub struct Iota;

impl Kernel for Iota {
    const SPEC: KernelSpec = KernelSpec { name: "iota", entry: "main", storage: &[Access::ReadWrite], workgroup: None, bindings: &["out"] };
    type Params = Params;
}

/// GPU: `n` words, in chunks of at most `chunk_words` per binding (each
/// chunk its own buffer), so outputs larger than one binding still work.
pub fn gpu(ctx: &GpuContext, n: u32, a: u32, b: u32, chunk_words: Option<u32>) -> Result<Vec<u32>, GpuError> {
    let max_words = (ctx.max_binding_size() / 4).min(u32::MAX as u64) as u32;
    let chunk = chunk_words.unwrap_or(max_words).clamp(1, max_words);
    let mut out = Vec::with_capacity(n as usize);
    let group = ctx.pipeline::<Iota>()?.group_size();
    let mut base = 0u32;
    // One pass even for n = 0: an empty dispatch must be harmless.
    loop {
        let len = chunk.min(n - base);
        let buf = buffer::storage_zeroed(ctx, "iota", len as u64 * 4)?;
        let params = Params { n: len, a, b, base };
        ctx.run::<Iota>(&params, &[&buf], Workgroups::for_items(len as u64, group))?;
        out.extend(buffer::readback_words(ctx, &buf)?);
        base += len;
        if base >= n {
            break;
        }
    }
    Ok(out)
}

/// CPU reference.
pub fn cpu(n: u32, a: u32, b: u32) -> Vec<u32> {
    (0..n).map(|i| a.wrapping_mul(i).wrapping_add(b)).collect()
}
