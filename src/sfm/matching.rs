//! `wgsl/match_descriptors.wgsl`: brute-force nearest neighbours between
//! two descriptor sets, then mutual-nearest and ratio tests on the host.
//!
//! Descriptors are 128 bytes (for example RootSIFT scaled to 0..255), packed
//! four to a `u32`. Squared distances are exact integers on both paths.

use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Workgroups};
use anyhow::{bail, Result};

pub const DESC_BYTES: usize = 128;
pub const DESC_WORDS: usize = DESC_BYTES / 4;
pub const NONE: u32 = u32::MAX;

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub n_a: u32,
        /// Descriptors in the bound block of `b`, and the index of its first.
        pub n_block: u32,
        pub first: u32,
        /// 1: continue the previous block's results.
        pub carry: u32,
    }
}

/// Descriptors of `b` per uniform block (`BLOCK` in the kernel).
pub const BLOCK: usize = 512;

/// `Nearest` in the shader: best index and the two smallest squared distances.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Nearest {
    pub best: u32,
    pub d1: u32,
    pub d2: u32,
    pub _pad: u32,
}

pub struct MatchDescriptors;

impl Kernel for MatchDescriptors {
    const SPEC: KernelSpec = KernelSpec {
        name: "match_descriptors",
        entry: "main",
        storage: &[Access::Read, Access::Uniform, Access::ReadWrite],
        workgroup: Some([64, 1, 1]),
        bindings: &["a", "block", "out"],
    };
    type Params = Params;
}

/// A descriptor set on the GPU, as queries (one storage buffer) and as the
/// searched set (uniform blocks of `BLOCK`).
pub struct GpuDescriptors {
    pub len: usize,
    all: gpu::GpuBuffer,
    blocks: Vec<(gpu::GpuBuffer, u32)>,
}

impl GpuDescriptors {
    pub fn new(ctx: &GpuContext, d: &Descriptors) -> Result<Self> {
        check(d)?;
        let words = d.words();
        let blocks = gpu::buffer::upload_uniform_blocks(ctx, "descriptor block", &words, DESC_WORDS, BLOCK)?;
        Ok(Self { len: d.len(), all: gpu::buffer::upload_array(ctx, "descriptors", &words)?, blocks })
    }

    /// Uniform blocks: the dispatches (and timed passes) of a search in this set.
    pub fn blocks(&self) -> usize {
        self.blocks.len()
    }
}

/// Record the search of `b` for each descriptor of `a` into `out` (16
/// bytes per descriptor of `a`): one dispatch per block of `b`. `b` must
/// not be empty (`nearest_gpu` answers that case itself).
pub fn encode_nearest(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    a: &GpuDescriptors,
    b: &GpuDescriptors,
    out: &gpu::GpuBuffer,
    mut profiler: Option<&mut gpu::Profiler>,
) -> Result<()> {
    let groups = Workgroups::for_items(a.len as u64, 64);
    for (k, (block, n)) in b.blocks.iter().enumerate() {
        let params = Params { n_a: a.len as u32, n_block: *n, first: (k * BLOCK) as u32, carry: (k > 0) as u32 };
        ctx.dispatch::<MatchDescriptors>(enc, &params, &[&a.all, block, out], groups, profiler.as_deref_mut())?;
    }
    Ok(())
}

/// A descriptor set: `len` descriptors of `DESC_BYTES` bytes.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Descriptors {
    pub bytes: Vec<u8>,
}

impl Descriptors {
    pub fn len(&self) -> usize {
        self.bytes.len() / DESC_BYTES
    }

    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    pub fn get(&self, i: usize) -> &[u8] {
        &self.bytes[i * DESC_BYTES..(i + 1) * DESC_BYTES]
    }

    pub fn words(&self) -> Vec<u32> {
        self.bytes.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
    }
}

fn dist2(a: &[u8], b: &[u8]) -> u32 {
    a.iter().zip(b).map(|(&x, &y)| (x as i32 - y as i32).pow(2) as u32).sum()
}

/// CPU reference: for each descriptor of `a`, its nearest in `b` (lowest index on ties).
pub fn nearest_cpu(a: &Descriptors, b: &Descriptors) -> Vec<Nearest> {
    (0..a.len())
        .map(|i| {
            let mut n = Nearest { best: NONE, d1: u32::MAX, d2: u32::MAX, _pad: 0 };
            for j in 0..b.len() {
                let d = dist2(a.get(i), b.get(j));
                if d < n.d1 {
                    n.d2 = n.d1;
                    n.d1 = d;
                    n.best = j as u32;
                } else if d < n.d2 {
                    n.d2 = d;
                }
            }
            n
        })
        .collect()
}

fn check(d: &Descriptors) -> Result<()> {
    if !d.bytes.len().is_multiple_of(DESC_BYTES) {
        bail!("descriptor buffer of {} bytes is not a whole number of {DESC_BYTES}-byte descriptors", d.bytes.len());
    }
    Ok(())
}

/// GPU: for each descriptor of `a`, its nearest in `b`.
pub fn nearest_gpu(ctx: &GpuContext, a: &Descriptors, b: &Descriptors) -> Result<Vec<Nearest>> {
    nearest_gpu_on(ctx, &GpuDescriptors::new(ctx, a)?, &GpuDescriptors::new(ctx, b)?)
}

/// `nearest_gpu` on sets already uploaded.
pub fn nearest_gpu_on(ctx: &GpuContext, a: &GpuDescriptors, b: &GpuDescriptors) -> Result<Vec<Nearest>> {
    if let Some(n) = trivial(a, b) {
        return Ok(n);
    }
    let out = gpu::buffer::storage_zeroed(ctx, "nearest", a.len as u64 * 16)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode_nearest(ctx, &mut enc, a, b, &out, None)?;
    ctx.submit_checked("match_descriptors", enc)?;
    Ok(gpu::buffer::readback_array(ctx, &out)?)
}

/// The search's answer when there is nothing to search: none for an empty
/// `a`, no neighbour for each of `a` in an empty `b`.
fn trivial(a: &GpuDescriptors, b: &GpuDescriptors) -> Option<Vec<Nearest>> {
    (a.len == 0 || b.len == 0)
        .then(|| vec![Nearest { best: NONE, d1: u32::MAX, d2: u32::MAX, _pad: 0 }; if b.len == 0 { a.len } else { 0 }])
}

/// A correspondence between descriptor `a` and descriptor `b`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Match {
    pub a: u32,
    pub b: u32,
    /// Distance ratio best / second best (lower is more distinctive).
    pub ratio: f32,
}

/// Mutual nearest neighbours that pass the ratio test (`ratio` on distances, e.g. 0.8).
pub fn filter_matches(ab: &[Nearest], ba: &[Nearest], ratio: f32) -> Vec<Match> {
    let r2 = ratio as f64 * ratio as f64;
    ab.iter()
        .enumerate()
        .filter_map(|(i, n)| {
            if n.best == NONE {
                return None;
            }
            let mutual = ba.get(n.best as usize).is_some_and(|m| m.best == i as u32);
            let pass = n.d2 == u32::MAX || (n.d1 as f64) < r2 * n.d2 as f64;
            let r = if n.d2 == 0 || n.d2 == u32::MAX { 0.0 } else { ((n.d1 as f64) / (n.d2 as f64)).sqrt() as f32 };
            (mutual && pass).then_some(Match { a: i as u32, b: n.best, ratio: r })
        })
        .collect()
}

/// Match two sets both ways on the GPU and keep mutual, distinctive matches.
pub fn match_gpu(ctx: &GpuContext, a: &Descriptors, b: &Descriptors, ratio: f32) -> Result<Vec<Match>> {
    Ok(match_batch(ctx, &[a, b], &[(0, 1)], ratio)?.remove(0))
}

/// `match_gpu` for many pairs `(i, j)` of `sets`: each set is uploaded
/// once, and every pair's two searches go into one submission with one
/// readback, so that a batch of pairs costs one round trip to the GPU.
pub fn match_batch(ctx: &GpuContext, sets: &[&Descriptors], pairs: &[(usize, usize)], ratio: f32) -> Result<Vec<Vec<Match>>> {
    if let Some(&(i, j)) = pairs.iter().find(|(i, j)| *i >= sets.len() || *j >= sets.len()) {
        bail!("descriptor matching: pair ({i}, {j}) of {} descriptor sets", sets.len());
    }
    let mut gpu_sets: Vec<Option<GpuDescriptors>> = sets.iter().map(|_| None).collect();
    for &(i, j) in pairs {
        for k in [i, j] {
            if gpu_sets[k].is_none() {
                gpu_sets[k] = Some(GpuDescriptors::new(ctx, sets[k])?);
            }
        }
    }
    let set = |k: usize| gpu_sets[k].as_ref().expect("uploaded above");
    // Every search's result: answered here, or the index of its output buffer.
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let mut outs = vec![];
    let mut searches: Vec<Result<usize, Vec<Nearest>>> = vec![];
    for &(i, j) in pairs {
        for (a, b) in [(set(i), set(j)), (set(j), set(i))] {
            if let Some(n) = trivial(a, b) {
                searches.push(Err(n));
                continue;
            }
            let out = gpu::buffer::storage_zeroed(ctx, "nearest", a.len as u64 * 16)?;
            encode_nearest(ctx, &mut enc, a, b, &out, None)?;
            searches.push(Ok(outs.len()));
            outs.push(out);
        }
    }
    if !outs.is_empty() {
        ctx.submit_checked("match_descriptors", enc)?;
    }
    let mut bytes = gpu::buffer::readback_many(ctx, &outs.iter().collect::<Vec<_>>())?;
    let mut nearest: Vec<Vec<Nearest>> = searches
        .into_iter()
        .map(|s| match s {
            Ok(k) => bytemuck::pod_collect_to_vec(&std::mem::take(&mut bytes[k])),
            Err(n) => n,
        })
        .collect();
    Ok((0..pairs.len()).map(|p| filter_matches(&std::mem::take(&mut nearest[2 * p]), &nearest[2 * p + 1], ratio)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutual_and_ratio_filters() {
        let n = |best, d1, d2| Nearest { best, d1, d2, _pad: 0 };
        let ab = vec![n(0, 10, 100), n(1, 50, 60), n(0, 20, 100), n(NONE, u32::MAX, u32::MAX)];
        let ba = vec![n(0, 10, 20), n(1, 50, 55)];
        let m = filter_matches(&ab, &ba, 0.8);
        // 0<->0 is mutual and distinctive; 1<->1 fails the ratio (50/60 > 0.64);
        // 2 -> 0 is not mutual; 3 has no neighbour.
        assert_eq!(m.len(), 1);
        assert_eq!((m[0].a, m[0].b), (0, 0));
        assert!((m[0].ratio - (0.1f32).sqrt()).abs() < 1e-6);
    }
}
