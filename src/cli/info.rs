use anyhow::Result;
use im360::gpu::{GpuContext, GpuOptions};

#[derive(clap::Args)]
pub struct InfoArgs {
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(gpu: &GpuOptions, a: InfoArgs) -> Result<()> {
    let ctx = GpuContext::new(gpu)?;
    let i = &ctx.info;
    let l = &ctx.limits;
    let feats: Vec<String> = ctx.features.iter_names().map(|(n, _)| n.to_string()).collect();
    let limits = [
        ("max_storage_buffer_binding_size", l.max_storage_buffer_binding_size),
        ("max_buffer_size", l.max_buffer_size),
        ("max_storage_buffers_per_shader_stage", l.max_storage_buffers_per_shader_stage as u64),
        ("max_compute_workgroup_storage_size", l.max_compute_workgroup_storage_size as u64),
        ("max_compute_invocations_per_workgroup", l.max_compute_invocations_per_workgroup as u64),
        ("max_compute_workgroups_per_dimension", l.max_compute_workgroups_per_dimension as u64),
        ("max_uniform_buffer_binding_size", l.max_uniform_buffer_binding_size),
        ("min_subgroup_size", ctx.adapter.get_info().subgroup_min_size as u64),
        ("max_subgroup_size", ctx.adapter.get_info().subgroup_max_size as u64),
    ];
    if a.json {
        let v = serde_json::json!({
            "adapter": i.name, "backend": format!("{:?}", i.backend), "device_type": format!("{:?}", i.device_type),
            "driver": i.driver, "driver_info": i.driver_info, "vendor": i.vendor, "device": i.device,
            "features": feats, "timestamp_period_ns": ctx.queue.get_timestamp_period(),
            "limits": limits.iter().map(|(k, v)| (k.to_string(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!("adapter:      {}", i.name);
    println!("backend:      {:?} ({:?})", i.backend, i.device_type);
    println!("driver:       {} {}", i.driver, i.driver_info);
    println!("vendor/device: {:#06x}/{:#06x}", i.vendor, i.device);
    println!("features:     {}", if feats.is_empty() { "none of the optional ones".into() } else { feats.join(", ") });
    println!(
        "timestamps:   {}",
        if ctx.has_timestamps() {
            format!("yes, period {} ns", ctx.queue.get_timestamp_period())
        } else {
            "no (wall-clock fallback)".into()
        }
    );
    println!("limits:");
    for (k, v) in limits {
        println!("  {k:<40} {v}");
    }
    Ok(())
}
