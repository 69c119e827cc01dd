use anyhow::Result;
use im360::bench::{self, BenchOptions};
use im360::gpu::{GpuContext, GpuOptions};

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// GPU repetitions per kernel (the median is reported).
    #[arg(long, default_value_t = 15)]
    reps: usize,
    /// CPU-reference repetitions per kernel.
    #[arg(long, default_value_t = 3)]
    cpu_reps: usize,
    /// Only kernels whose name contains this.
    #[arg(long)]
    kernel: Option<String>,
    /// Divide problem sizes by this factor per dimension (quick smoke runs).
    #[arg(long, default_value_t = 1)]
    shrink: u32,
}

pub fn run(gpu: &GpuOptions, a: BenchArgs) -> Result<()> {
    let ctx = GpuContext::new(gpu)?;
    let opts = BenchOptions { gpu_reps: a.reps.max(1), cpu_reps: a.cpu_reps.max(1), filter: a.kernel, shrink: a.shrink };
    let rows = bench::run(&ctx, &opts, |k| log::info!("bench {k}"))?;
    if a.json {
        let v = serde_json::json!({ "adapter": ctx.adapter_description(), "results": rows });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!("{}", bench::format_table(&ctx.adapter_description(), &rows));
    }
    Ok(())
}
