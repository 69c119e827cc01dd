//! `wgsl/scan_blocks.wgsl` + `wgsl/scan_add.wgsl`: exclusive prefix sums of
//! u32 words on the GPU, the compaction step of marching cubes (and of any
//! kernel that writes a variable number of outputs per item).
//!
//! Blocks of 1024 words are scanned in one workgroup each; their totals are
//! scanned recursively the same way and added back. Integer sums, so the
//! result is exact and independent of the block size.

use super::{buffer, Access, GpuBuffer, GpuContext, GpuError, Kernel, KernelSpec, Profiler, Workgroups};

/// Words per workgroup of `scan_blocks` (256 invocations x 4 words).
pub const BLOCK: u32 = 1024;

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub n: u32,
        pub _pad: [u32; 3],
    }
}

pub struct ScanBlocks;

impl Kernel for ScanBlocks {
    const SPEC: KernelSpec = KernelSpec {
        name: "scan_blocks",
        entry: "main",
        storage: &[Access::ReadWrite, Access::ReadWrite],
        workgroup: Some([256, 1, 1]),
        bindings: &["data", "block_sums"],
    };
    type Params = Params;
}

pub struct ScanAdd;

impl Kernel for ScanAdd {
    const SPEC: KernelSpec = KernelSpec {
        name: "scan_add",
        entry: "main",
        storage: &[Access::ReadWrite, Access::Read],
        workgroup: None,
        bindings: &["data", "block_offsets"],
    };
    type Params = Params;
}

/// Record an in-place exclusive scan of the first `n` words of `data`.
/// Returns the block-sum buffers, which must outlive the submission.
pub fn encode_exclusive(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    data: &wgpu::Buffer,
    n: u32,
    mut prof: Option<&mut Profiler>,
) -> Result<Vec<GpuBuffer>, GpuError> {
    let mut keep = vec![];
    if n == 0 {
        return Ok(keep);
    }
    let blocks = n.div_ceil(BLOCK);
    let sums = buffer::storage_zeroed(ctx, "scan block sums", blocks as u64 * 4)?;
    let p = Params { n, _pad: [0; 3] };
    ctx.dispatch::<ScanBlocks>(enc, &p, &[data, &sums], Workgroups(blocks as u64), prof.as_deref_mut())?;
    if blocks > 1 {
        keep.extend(encode_exclusive(ctx, enc, &sums, blocks, prof.as_deref_mut())?);
        let group = ctx.pipeline::<ScanAdd>()?.group_size();
        ctx.dispatch::<ScanAdd>(enc, &p, &[data, &sums], Workgroups::for_items(n as u64, group), prof)?;
    }
    keep.push(sums);
    Ok(keep)
}

/// Exclusive scan of `words` on the GPU (upload, scan, readback).
pub fn gpu(ctx: &GpuContext, words: &[u32]) -> Result<Vec<u32>, GpuError> {
    let buf = buffer::upload_words(ctx, "scan", words)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let _keep = encode_exclusive(ctx, &mut enc, &buf, words.len() as u32, None)?;
    ctx.submit_checked("scan", enc)?;
    buffer::readback_words(ctx, &buf)
}

/// CPU reference (wrapping, as the shader's u32 adds are).
pub fn cpu(words: &[u32]) -> Vec<u32> {
    let mut run = 0u32;
    words
        .iter()
        .map(|&w| {
            let r = run;
            run = run.wrapping_add(w);
            r
        })
        .collect()
}
