//! The bench cases of these kernels (`im360-gpu bench`): each makes its
//! inputs, times the kernel on the GPU and its CPU reference on the same
//! input, and reports a throughput.

use crate::bench::{result, time_cpu, time_encoded, Bench, BenchCase, BenchResult, Case};
use crate::gpu::iota;
use anyhow::Result;

/// Every case of this module, for the bench registry.
pub const BENCH: &[&dyn BenchCase] = &[&Case { kernels: &["scan"], run: scan }, &Case { kernels: &["iota"], run: iota }];

/// `scan`.
fn scan(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let mut out = Vec::new();
    let n = (1u32 << 22) / (k * k);
    let words: Vec<u32> = (0..n).map(|i| i % 4).collect();
    let buf = crate::gpu::buffer::upload_words(ctx, "scan bench", &words)?;
    let g = time_encoded(ctx, o.gpu_reps, 8, |enc, prof| {
        crate::gpu::scan::encode_exclusive(ctx, enc, &buf, n, Some(prof))?;
        Ok(())
    })?;
    let c = time_cpu(o.cpu_reps, || {
        std::hint::black_box(crate::gpu::scan::cpu(&words));
        Ok(())
    })?;
    out.push(result("scan", format!("exclusive prefix sum of {n} u32"), g, c, n as f64, "Mword/s", o));
    Ok(out)
}

/// `iota`.
fn iota(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let mut out = Vec::new();
    let n = (1u32 << 24) / (k * k);
    let buf = crate::gpu::buffer::storage_zeroed(ctx, "iota", n as u64 * 4)?;
    let params = iota::Params { n, a: 3, b: 1, base: 0 };
    let groups = crate::gpu::Workgroups::for_items(n as u64, ctx.pipeline::<iota::Iota>()?.group_size());
    let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| {
        ctx.dispatch::<iota::Iota>(enc, &params, &[&buf], groups, Some(prof))?;
        Ok(())
    })?;
    let c = time_cpu(o.cpu_reps, || {
        std::hint::black_box(iota::cpu(n, 3, 1));
        Ok(())
    })?;
    out.push(result("iota", format!("{n} u32 writes"), g, c, n as f64 * 4.0 / 1e3, "GB/s", o));
    Ok(out)
}
