//! Automatic pair selection by image retrieval: a visual vocabulary learnt
//! by k-means on the capture's own descriptors, one VLAD vector per image
//! (`wgsl/vlad_aggregate.wgsl`, with descriptor-to-word assignment by the
//! brute-force matcher `match_descriptors`), and the most similar images of
//! each image as candidate pairs. Candidates are then verified
//! geometrically by the matcher (`matcher`), which is what makes a pair.

// Index loops here read as the maths they implement.
#![allow(clippy::needless_range_loop)]

use super::matching::{self, Descriptors, DESC_BYTES};
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Workgroups};
use anyhow::{ensure, Result};

pub const DIMS: usize = DESC_BYTES;

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub n: u32,
        pub clusters: u32,
        pub _pad: [u32; 2],
    }
}

pub struct VladAggregate;

impl Kernel for VladAggregate {
    const SPEC: KernelSpec = KernelSpec {
        name: "vlad_aggregate",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::Read, Access::Read, Access::ReadWrite],
        workgroup: Some([128, 1, 1]),
        bindings: &["desc", "members", "starts", "centroids", "out"],
    };
    type Params = Params;
}

/// The kernel sums residuals in f32, exact while 255 x n stays below 2^24.
pub const MAX_DESCRIPTORS: usize = 65_536;

fn check(desc: &Descriptors, assign: &[u32], centroids: &Descriptors) -> Result<()> {
    ensure!(desc.len() == assign.len(), "VLAD: {} descriptors but {} assignments", desc.len(), assign.len());
    ensure!(desc.len() <= MAX_DESCRIPTORS, "VLAD: {} descriptors is more than the {MAX_DESCRIPTORS} one image may have", desc.len());
    ensure!(!centroids.is_empty(), "VLAD: empty vocabulary");
    ensure!(assign.iter().all(|&a| (a as usize) < centroids.len()), "VLAD: an assignment names a word past the vocabulary");
    Ok(())
}

/// CPU reference of the kernel: the intra-normalised, power-normalised VLAD
/// blocks (`clusters x 128`, not globally normalised).
pub fn vlad_cpu(desc: &Descriptors, assign: &[u32], centroids: &Descriptors) -> Result<Vec<f32>> {
    check(desc, assign, centroids)?;
    let k = centroids.len();
    let mut sums = vec![0i64; k * DIMS];
    for (i, &a) in assign.iter().enumerate() {
        let (d, c) = (desc.get(i), centroids.get(a as usize));
        for j in 0..DIMS {
            sums[a as usize * DIMS + j] += d[j] as i64 - c[j] as i64;
        }
    }
    let mut out = vec![0f32; k * DIMS];
    for c in 0..k {
        let v: Vec<f64> = sums[c * DIMS..(c + 1) * DIMS].iter().map(|&s| (s as f64).signum() * (s as f64).abs().sqrt()).collect();
        let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if n > 0.0 {
            for j in 0..DIMS {
                out[c * DIMS + j] = (v[j] / n) as f32;
            }
        }
    }
    Ok(out)
}

/// Descriptors grouped by word (a counting sort): `members[starts[k]..starts[k + 1]]` chose word k.
pub fn group_by_word(assign: &[u32], words: usize) -> (Vec<u32>, Vec<u32>) {
    let mut starts = vec![0u32; words + 1];
    for &a in assign {
        starts[a as usize + 1] += 1;
    }
    for k in 0..words {
        starts[k + 1] += starts[k];
    }
    let mut fill = starts.clone();
    let mut members = vec![0u32; assign.len()];
    for (i, &a) in assign.iter().enumerate() {
        members[fill[a as usize] as usize] = i as u32;
        fill[a as usize] += 1;
    }
    (members, starts)
}

/// The kernel's inputs on the GPU: parameters, then descriptors, members, starts and centroids.
pub fn vlad_buffers(
    ctx: &GpuContext,
    desc: &Descriptors,
    assign: &[u32],
    centroids: &Descriptors,
) -> Result<(Params, [gpu::GpuBuffer; 4])> {
    check(desc, assign, centroids)?;
    let (members, starts) = group_by_word(assign, centroids.len());
    let bufs = [
        gpu::buffer::upload_array(ctx, "vlad descriptors", &desc.words())?,
        gpu::buffer::upload_array(ctx, "vlad members", &members)?,
        gpu::buffer::upload_array(ctx, "vlad starts", &starts)?,
        gpu::buffer::upload_array(ctx, "vlad centroids", &centroids.words())?,
    ];
    Ok((Params { n: desc.len() as u32, clusters: centroids.len() as u32, _pad: [0; 2] }, bufs))
}

/// The kernel (see `vlad_cpu`).
pub fn vlad_gpu(ctx: &GpuContext, desc: &Descriptors, assign: &[u32], centroids: &Descriptors) -> Result<Vec<f32>> {
    let k = centroids.len();
    let (p, [db, mb, sb, cb]) = vlad_buffers(ctx, desc, assign, centroids)?;
    let out = gpu::buffer::storage_zeroed(ctx, "vlad", (k * DIMS * 4) as u64)?;
    ctx.run::<VladAggregate>(&p, &[&db, &mb, &sb, &cb, &out], Workgroups::for_items(k as u64, 1))?;
    Ok(bytemuck::pod_collect_to_vec(&gpu::readback(ctx, &out, out.size)?))
}

/// Nearest visual word of each descriptor (exact integer distances, GPU).
pub fn assign_gpu(ctx: &GpuContext, desc: &Descriptors, centroids: &Descriptors) -> Result<Vec<u32>> {
    Ok(matching::nearest_gpu(ctx, desc, centroids)?.iter().map(|n| n.best).collect())
}

/// A vocabulary of `k` words by k-means over (a deterministic subsample of)
/// `sets`. Initialisation is k-means++ with a fixed seed; centroids are
/// rounded to bytes so that assignment stays exact on the GPU.
pub fn vocabulary(ctx: &GpuContext, sets: &[&Descriptors], k: usize, iterations: usize, seed: u32) -> Result<Descriptors> {
    let total: usize = sets.iter().map(|d| d.len()).sum();
    ensure!(total > 0, "no descriptors to learn a vocabulary from");
    let cap = 20_000usize;
    let stride = total.div_ceil(cap).max(1);
    let mut sample = Descriptors::default();
    let mut idx = 0usize;
    for d in sets {
        for i in 0..d.len() {
            if idx.is_multiple_of(stride) {
                sample.bytes.extend_from_slice(d.get(i));
            }
            idx += 1;
        }
    }
    let n = sample.len();
    let k = k.min(n).max(1);
    // k-means++: each next centre drawn with probability ~ squared distance.
    let dist2 = |a: &[u8], b: &[u8]| a.iter().zip(b).map(|(&x, &y)| (x as f64 - y as f64).powi(2)).sum::<f64>();
    let mut rng = seed ^ 0x9e37_79b9;
    let mut next = || {
        rng = crate::random::pcg_hash(rng);
        rng as f64 / (u32::MAX as f64 + 1.0)
    };
    let mut centroids = Descriptors { bytes: sample.get((next() * n as f64) as usize).to_vec() };
    let mut best: Vec<f64> = (0..n).map(|i| dist2(sample.get(i), centroids.get(0))).collect();
    while centroids.len() < k {
        let sum: f64 = best.iter().sum();
        let mut target = next() * sum;
        let mut pick = n - 1;
        for (i, &b) in best.iter().enumerate() {
            if target < b {
                pick = i;
                break;
            }
            target -= b;
        }
        centroids.bytes.extend_from_slice(sample.get(pick));
        let c = centroids.len() - 1;
        for (i, b) in best.iter_mut().enumerate() {
            *b = b.min(dist2(sample.get(i), centroids.get(c)));
        }
    }
    for _ in 0..iterations {
        let assign = assign_gpu(ctx, &sample, &centroids)?;
        let mut sums = vec![0u64; k * DIMS];
        let mut counts = vec![0u64; k];
        for (i, &a) in assign.iter().enumerate() {
            counts[a as usize] += 1;
            for (j, &v) in sample.get(i).iter().enumerate() {
                sums[a as usize * DIMS + j] += v as u64;
            }
        }
        for c in 0..k {
            if counts[c] > 0 {
                for j in 0..DIMS {
                    centroids.bytes[c * DIMS + j] = ((sums[c * DIMS + j] as f64 / counts[c] as f64).round()).clamp(0.0, 255.0) as u8;
                }
            }
        }
    }
    Ok(centroids)
}

/// One globally L2-normalised VLAD vector per image (empty sets give zeros).
pub fn global_descriptors(ctx: &GpuContext, sets: &[&Descriptors], vocab: &Descriptors) -> Result<Vec<Vec<f32>>> {
    sets.iter()
        .map(|d| {
            if d.is_empty() {
                return Ok(vec![0.0; vocab.len() * DIMS]);
            }
            let assign = assign_gpu(ctx, d, vocab)?;
            let mut v = vlad_gpu(ctx, d, &assign, vocab)?;
            let n = v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
            if n > 0.0 {
                v.iter_mut().for_each(|x| *x = (*x as f64 / n) as f32);
            }
            Ok(v)
        })
        .collect()
}

/// Candidate pairs `(i, j)`, `i < j`: each image with its `k` most similar
/// others (cosine similarity of the global descriptors), with the similarity.
pub fn candidates(global: &[Vec<f32>], k: usize) -> Vec<(usize, usize, f64)> {
    let n = global.len();
    let sim = |i: usize, j: usize| global[i].iter().zip(&global[j]).map(|(a, b)| *a as f64 * *b as f64).sum::<f64>();
    let mut s = vec![vec![0.0; n]; n];
    for i in 0..n {
        for j in i + 1..n {
            let v = sim(i, j);
            s[i][j] = v;
            s[j][i] = v;
        }
    }
    let mut pairs = std::collections::BTreeMap::new();
    for i in 0..n {
        let mut others: Vec<usize> = (0..n).filter(|&j| j != i).collect();
        others.sort_by(|&a, &b| s[i][b].total_cmp(&s[i][a]).then(a.cmp(&b)));
        for &j in others.iter().take(k) {
            pairs.insert((i.min(j), i.max(j)), s[i][j]);
        }
    }
    pairs.into_iter().map(|((i, j), v)| (i, j, v)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_take_each_images_nearest() {
        let g = vec![vec![1.0, 0.0], vec![0.9, 0.436], vec![0.0, 1.0], vec![-1.0, 0.0]];
        let c = candidates(&g, 1);
        let pairs: Vec<(usize, usize)> = c.iter().map(|p| (p.0, p.1)).collect();
        assert_eq!(pairs, vec![(0, 1), (1, 2), (2, 3)]);
    }

    #[test]
    fn vlad_cpu_sums_residuals_per_word() {
        let c = Descriptors { bytes: [vec![10u8; 128], vec![200u8; 128]].concat() };
        let d = Descriptors { bytes: [vec![14u8; 128], vec![6u8; 128], vec![209u8; 128]].concat() };
        let v = vlad_cpu(&d, &[0, 0, 1], &c).unwrap();
        // Word 0: residuals +4 and -4 cancel; word 1: +9 in every dimension.
        assert!(v[..128].iter().all(|&x| x == 0.0));
        assert!(v[128..].iter().all(|&x| (x - 1.0 / (128f32).sqrt()).abs() < 1e-6));
        assert!(vlad_cpu(&d, &[0, 0], &c).is_err());
        assert!(vlad_cpu(&d, &[0, 0, 2], &c).is_err());
    }
}
