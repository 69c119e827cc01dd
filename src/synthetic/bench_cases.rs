//! The bench cases of these kernels (`im360-gpu bench`): each makes its
//! inputs, times the kernel on the GPU and its CPU reference on the same
//! input, and reports a throughput.

use crate::bench::{result, time_cpu, Bench, BenchCase, BenchResult, Case};
use crate::eval::median;
use crate::gpu::Profiler;
use anyhow::Result;
use std::time::Instant;

/// Every case of this module, for the bench registry.
pub const BENCH: &[&dyn BenchCase] = &[&Case { kernels: &["trace_erp"], run: trace_erp }];

/// `trace_erp`.
fn trace_erp(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let mut out = Vec::new();
    let scene = crate::synthetic::generate::Scene::build(crate::synthetic::spec::SceneSpec::preset("tiny")?)?;
    let data = scene.data();
    let gpu = crate::synthetic::trace::GpuScene::upload(ctx, &data)?;
    let pose = scene.views[0].pose();
    let (tw, ss) = (512 / k, 2);
    let mut profiler = Profiler::new(ctx, 1);
    let mut times = Vec::new();
    for i in 0..o.gpu_reps.min(5) + 1 {
        let t = Instant::now();
        let (_, gpu_time) = gpu.render_timed(ctx, &pose, tw, ss, Some(&mut profiler))?;
        if i > 0 {
            times.push(gpu_time.unwrap_or_else(|| t.elapsed()).as_secs_f64() * 1e3);
        }
    }
    let g = (median(times), profiler.timing());
    let c = time_cpu(o.cpu_reps.min(2), || crate::synthetic::trace::cpu(&data, &pose, tw, ss).map(drop))?;
    let rays = (tw * tw / 2 * ss * ss) as f64;
    out.push(result(
        "trace_erp",
        format!("tiny scene {tw}x{} {ss}x{ss} spp, {} tris", tw / 2, scene.bvh.tris.len()),
        g,
        c,
        rays,
        "Mray/s",
        o,
    ));
    Ok(out)
}
