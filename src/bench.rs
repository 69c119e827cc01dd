//! `im360-gpu bench`: every registered kernel on a stated problem size.
//! The cases live beside their kernels (`<module>/bench_cases.rs`); this
//! module times and reports them.
//! GPU time is the median of per-pass timestamp queries (wall clock when the
//! adapter has none); the CPU time is the median of the single-threaded
//! reference on the same input. Ratio = CPU / GPU.

use crate::eval::median;
use crate::gpu::Kernel;
use crate::gpu::{GpuContext, Profiler, Timing};
use crate::raster::{PixelFormat, Raster};
use crate::resample::ImageJob;
use anyhow::Result;
use serde::Serialize;
use std::time::{Duration, Instant};

#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    pub kernel: String,
    pub size: String,
    pub gpu_median_ms: f64,
    pub gpu_timing: &'static str,
    pub cpu_median_ms: f64,
    /// CPU reference time over GPU time.
    pub speedup: f64,
    pub throughput: f64,
    pub throughput_unit: &'static str,
    pub gpu_reps: usize,
    pub cpu_reps: usize,
}

#[derive(Clone, Debug)]
pub struct BenchOptions {
    pub gpu_reps: usize,
    pub cpu_reps: usize,
    /// Only kernels whose name contains this.
    pub filter: Option<String>,
    /// Divide every linear problem dimension by this (for quick checks).
    pub shrink: u32,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self { gpu_reps: 15, cpu_reps: 3, filter: None, shrink: 1 }
    }
}

/// A deterministic noise image (content does not change these kernels' cost).
pub fn noise_rgba8(width: u32, height: u32, seed: u64) -> Raster {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut r = Raster::new(width, height, PixelFormat::Rgba8);
    for w in r.words.iter_mut() {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        *w = (s >> 32) as u32 | 0xFF00_0000;
    }
    r
}

pub fn time_gpu<K: Kernel>(ctx: &GpuContext, job: &ImageJob<K>, reps: usize) -> Result<(f64, Timing)> {
    time_encoded(ctx, reps, 1, |enc, prof| job.encode(ctx, enc, Some(prof)))
}

/// Median GPU time of what `encode` records (all its timed passes summed).
/// The first run is dropped: it includes pipeline JIT on some drivers.
pub fn time_encoded(
    ctx: &GpuContext,
    reps: usize,
    passes: u32,
    mut encode: impl FnMut(&mut wgpu::CommandEncoder, &mut Profiler) -> Result<()>,
) -> Result<(f64, Timing)> {
    let mut profiler = Profiler::new(ctx, passes);
    let mut times = Vec::new();
    for i in 0..reps + 1 {
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        encode(&mut enc, &mut profiler)?;
        let passes_t = profiler.submit_and_read(ctx, enc)?;
        log::debug!("passes: {passes_t:?}");
        let t: Duration = passes_t.iter().map(|(_, d)| *d).sum();
        if i > 0 {
            times.push(t.as_secs_f64() * 1e3);
        }
    }
    Ok((median(times), profiler.timing()))
}

pub fn time_cpu(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let mut times = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(times))
}

pub fn result(
    kernel: &str,
    size: String,
    gpu: (f64, Timing),
    cpu_ms: f64,
    items: f64,
    unit: &'static str,
    o: &BenchOptions,
) -> BenchResult {
    BenchResult {
        kernel: kernel.to_string(),
        size,
        gpu_median_ms: gpu.0,
        gpu_timing: match gpu.1 {
            Timing::Gpu => "timestamp",
            Timing::Wall => "wall",
        },
        cpu_median_ms: cpu_ms,
        speedup: cpu_ms / gpu.0,
        throughput: items / (gpu.0 * 1e-3) / 1e6,
        throughput_unit: unit,
        gpu_reps: o.gpu_reps,
        cpu_reps: o.cpu_reps,
    }
}

/// What every bench case is given: the GPU, the options, and the shared
/// input sizes (each divided by `--shrink`).
pub struct Bench<'a> {
    pub ctx: &'a GpuContext,
    pub o: &'a BenchOptions,
    /// The shrink factor.
    pub k: u32,
    /// The test panorama's size, and a cube face's.
    pub w: u32,
    pub h: u32,
    pub face: u32,
    /// A `w x h` noise panorama.
    pub erp: Raster,
}

impl Bench<'_> {
    /// Whether the options ask for the row of kernel `name`.
    pub fn wants(&self, name: &str) -> bool {
        self.o.filter.as_deref().is_none_or(|f| name.contains(f))
    }
}

/// One bench case, beside its kernels: the rows it reports (by kernel
/// name), and a run that makes its inputs, times the GPU kernels and their
/// CPU references, and states each row's throughput. A module lists its
/// cases in `BENCH`; `bench` only iterates over those lists.
pub trait BenchCase: Sync {
    /// The kernel names of the rows it reports (`bench --filter` matches these).
    fn kernels(&self) -> &'static [&'static str];
    fn run(&self, b: &Bench) -> Result<Vec<BenchResult>>;
}

/// The usual case: a list of names and a function.
pub struct Case {
    pub kernels: &'static [&'static str],
    pub run: fn(&Bench) -> Result<Vec<BenchResult>>,
}

impl BenchCase for Case {
    fn kernels(&self) -> &'static [&'static str] {
        self.kernels
    }
    fn run(&self, b: &Bench) -> Result<Vec<BenchResult>> {
        (self.run)(b)
    }
}

/// Every module's cases; a new kernel adds its case to its own module's list.
fn registry() -> impl Iterator<Item = &'static dyn BenchCase> {
    [
        crate::resample::bench_cases::BENCH,
        crate::synthetic::bench_cases::BENCH,
        crate::texture::bench_cases::BENCH,
        crate::sfm::bench_cases::BENCH,
        crate::geometry::bench_cases::BENCH,
        crate::nn::bench_cases::BENCH,
        crate::gpu::bench_cases::BENCH,
    ]
    .into_iter()
    .flatten()
    .copied()
}

/// The names of every kernel with a bench row.
pub fn kernels() -> Vec<&'static str> {
    registry().flat_map(|c| c.kernels().iter().copied()).collect()
}

pub fn run(ctx: &GpuContext, o: &BenchOptions, mut progress: impl FnMut(&str)) -> Result<Vec<BenchResult>> {
    let k = o.shrink.max(1);
    let (w, h) = (2048 / k, 1024 / k);
    let b = Bench { ctx, o, k, w, h, face: 512 / k, erp: noise_rgba8(w, h, 1) };
    let mut out = Vec::new();
    for case in registry().filter(|c| c.kernels().iter().any(|n| b.wants(n))) {
        progress(case.kernels()[0]);
        out.extend(case.run(&b)?);
    }
    Ok(out)
}

pub fn format_table(adapter: &str, rows: &[BenchResult]) -> String {
    let mut s = format!("adapter: {adapter}\n");
    s.push_str(&format!("{:<20} {:<36} {:>10} {:>10} {:>9} {:>14}\n", "kernel", "size", "gpu ms", "cpu ms", "cpu/gpu", "throughput"));
    for r in rows {
        let gpu = format!("{:.3}{}", r.gpu_median_ms, if r.gpu_timing == "wall" { "*" } else { "" });
        s.push_str(&format!(
            "{:<20} {:<36} {:>10} {:>10} {:>9} {:>9.1} {}\n",
            r.kernel,
            r.size,
            gpu,
            if r.cpu_median_ms.is_nan() { "-".to_string() } else { format!("{:.3}", r.cpu_median_ms) },
            if r.speedup.is_nan() { "-".to_string() } else { format!("{:.1}x", r.speedup) },
            r.throughput,
            r.throughput_unit
        ));
    }
    if rows.iter().any(|r| r.gpu_timing == "wall") {
        s.push_str("* wall clock: the row includes upload and readback, or the adapter has no timestamp queries\n");
    }
    s
}
