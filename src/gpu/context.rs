//! Adapter and device. Honours `WGPU_BACKEND` (via wgpu's own env parsing)
//! and `WGPU_ADAPTER_NAME`, requests the adapter's own limits and every
//! optional feature we can use, and never lets a wgpu error panic.

use super::error::{GpuError, Result};
use super::registry::KernelRegistry;
use super::source::ShaderSources;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Clone, Debug, Default)]
pub struct GpuOptions {
    /// Override kernels by file name (`--wgsl-dir`, `IM360_WGSL_DIR`).
    pub wgsl_dir: Option<PathBuf>,
}

/// Optional features we use when the adapter has them.
pub const WANTED_FEATURES: wgpu::Features = wgpu::Features::TIMESTAMP_QUERY
    .union(wgpu::Features::TIMESTAMP_QUERY_INSIDE_PASSES)
    .union(wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS)
    .union(wgpu::Features::SHADER_FLOAT32_ATOMIC)
    .union(wgpu::Features::SUBGROUP)
    .union(wgpu::Features::SUBGROUP_BARRIER)
    .union(wgpu::Features::SHADER_INT64)
    .union(wgpu::Features::SHADER_INT64_ATOMIC_ALL_OPS);

pub struct GpuContext {
    pub adapter: wgpu::Adapter,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub features: wgpu::Features,
    pub limits: wgpu::Limits,
    pub registry: KernelRegistry,
}

fn type_rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    format!("{} ({:?}, {:?}, driver {} {})", info.name, info.backend, info.device_type, info.driver, info.driver_info)
}

impl GpuContext {
    pub fn new(opts: &GpuOptions) -> Result<Arc<Self>> {
        let wgsl_dir = opts.wgsl_dir.clone().or_else(|| std::env::var_os("IM360_WGSL_DIR").map(PathBuf::from));
        let sources = ShaderSources::new(wgsl_dir)?;
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let mut adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        // Compute needs nothing GL-only; prefer real GPUs, then Vulkan over GL for the same device.
        adapters.sort_by_key(|a| {
            let i = a.get_info();
            (type_rank(i.device_type), i.backend != wgpu::Backend::Vulkan)
        });
        let available = adapters.iter().map(|a| describe(&a.get_info())).collect::<Vec<_>>();
        let adapter = match std::env::var("WGPU_ADAPTER_NAME") {
            Ok(wanted) if !wanted.is_empty() => {
                let w = wanted.to_lowercase();
                let pos = adapters.iter().position(|a| a.get_info().name.to_lowercase().contains(&w));
                match pos {
                    Some(i) => adapters.swap_remove(i),
                    None => {
                        return Err(GpuError::AdapterNameNotFound {
                            wanted,
                            available: if available.is_empty() { "none".into() } else { available.join("; ") },
                        })
                    }
                }
            }
            _ => {
                if adapters.is_empty() {
                    let backends = std::env::var("WGPU_BACKEND").map(|b| format!(" for WGPU_BACKEND={b}")).unwrap_or_default();
                    return Err(GpuError::NoAdapter { detail: backends });
                }
                adapters.remove(0)
            }
        };
        let info = adapter.get_info();
        log::info!("adapter: {}", describe(&info));
        let features = adapter.features() & WANTED_FEATURES;
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("im360"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|source| GpuError::Device { adapter: info.name.clone(), source })?;
        // wgpu's default handler panics; we report errors through scopes and log the rest.
        device.on_uncaptured_error(Arc::new(|e: wgpu::Error| log::error!("wgpu: {e}")));
        log::debug!("features: {features:?}");
        let registry = KernelRegistry::new(sources);
        Ok(Arc::new(Self { adapter, device, queue, info, features, limits, registry }))
    }

    pub fn adapter_description(&self) -> String {
        describe(&self.info)
    }

    pub fn has_timestamps(&self) -> bool {
        self.features.contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// Block until all submitted work is done.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| GpuError::Wgpu { what: "waiting for the GPU".into(), message: e.to_string() })
    }

    pub fn max_binding_size(&self) -> u64 {
        self.limits.max_storage_buffer_binding_size
    }

    pub fn check_buffer_size(&self, label: &str, size: u64) -> Result<()> {
        if size > self.limits.max_buffer_size {
            return Err(GpuError::Wgpu {
                what: format!("buffer {label}"),
                message: format!("{size} bytes exceeds this adapter's max buffer size of {}", self.limits.max_buffer_size),
            });
        }
        Ok(())
    }
}
