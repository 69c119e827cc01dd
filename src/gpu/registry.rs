//! Kernel registry: source -> `#import` -> naga parse and validate ->
//! interface check -> pipeline, cached by kernel name.
//!
//! naga runs before wgpu sees the text, so every shader error, embedded or
//! overridden, surfaces as one `file:line:column: message` line instead of a
//! wgpu panic.

use super::error::{GpuError, Result};
use super::kernel::{Access, Bind, Constants, Kernel, KernelSpec, Workgroups};
use super::profiler::Profiler;
use super::source::{Preprocessed, ShaderSources};
use super::GpuContext;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

pub struct Pipeline {
    pub spec: KernelSpec,
    pub constants: Constants,
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
    /// From the shader's own `@workgroup_size`.
    pub workgroup_size: [u32; 3],
}

impl Pipeline {
    pub fn group_size(&self) -> u32 {
        self.workgroup_size.iter().product()
    }
}

/// File name, entry point, constants' key.
type PipelineKey = (&'static str, &'static str, String);

pub struct KernelRegistry {
    sources: ShaderSources,
    /// By file, entry point and constants: one file may hold several kernels.
    cache: Mutex<HashMap<PipelineKey, Arc<Pipeline>>>,
}

/// naga's validator configured for what the device can do.
pub fn validator_for(features: wgpu::Features) -> naga::valid::Validator {
    use naga::valid::{Capabilities, ShaderStages, SubgroupOperationSet, ValidationFlags, Validator};
    let mut caps = Capabilities::empty();
    if features.contains(wgpu::Features::SHADER_FLOAT32_ATOMIC) {
        caps |= Capabilities::SHADER_FLOAT32_ATOMIC;
    }
    if features.contains(wgpu::Features::SUBGROUP) {
        caps |= Capabilities::SUBGROUP;
    }
    if features.contains(wgpu::Features::SUBGROUP_BARRIER) {
        caps |= Capabilities::SUBGROUP_BARRIER;
    }
    if features.contains(wgpu::Features::SHADER_INT64) {
        caps |= Capabilities::SHADER_INT64;
    }
    if features.contains(wgpu::Features::SHADER_INT64_ATOMIC_ALL_OPS) {
        caps |= Capabilities::SHADER_INT64_ATOMIC_ALL_OPS;
    }
    let mut v = Validator::new(ValidationFlags::all(), caps);
    if features.contains(wgpu::Features::SUBGROUP) {
        v.subgroup_stages(ShaderStages::COMPUTE);
        v.subgroup_operations(SubgroupOperationSet::all());
    }
    v
}

/// Parse and validate; errors point at the original file and line.
pub fn validate(src: &Preprocessed, features: wgpu::Features) -> Result<naga::Module> {
    let shader_err = |loc: Option<naga::SourceLocation>, message: String| {
        let (line, column) = loc.map(|l| (l.line_number, l.line_position)).unwrap_or((1, 1));
        let (file, line) = src.origin(line);
        GpuError::Shader { file, line, column, message }
    };
    let module = naga::front::wgsl::parse_str(&src.text).map_err(|e| {
        let mut message = e.message().to_string();
        if let Some((_, label)) = e.labels().next() {
            if !label.is_empty() && label != message {
                message = format!("{message} ({label})");
            }
        }
        shader_err(e.location(&src.text), message)
    })?;
    validator_for(features).validate(&module).map_err(|e| {
        let mut message = e.as_inner().to_string();
        let mut source: Option<&dyn std::error::Error> = std::error::Error::source(e.as_inner());
        while let Some(s) = source {
            message = format!("{message}: {s}");
            source = s.source();
        }
        shader_err(e.location(&src.text), message)
    })?;
    Ok(module)
}

/// Check the module's entry point and bindings against the Rust declaration.
/// Where a kernel's `Params` and its shader's uniform disagree (`uniform::mismatch`).
pub type ParamsCheck = fn(&naga::Module, naga::Handle<naga::Type>) -> Option<String>;

fn check_interface(spec: &KernelSpec, params: ParamsCheck, module: &naga::Module, file: &str) -> Result<[u32; 3]> {
    let err = |message: String| GpuError::ShaderInterface { file: file.to_string(), message };
    let ep = module
        .entry_points
        .iter()
        .find(|e| e.name == spec.entry && e.stage == naga::ShaderStage::Compute)
        .ok_or_else(|| err(format!("no @compute entry point named `{}`", spec.entry)))?;
    for (_, var) in module.global_variables.iter() {
        let Some(b) = &var.binding else { continue };
        let name = var.name.clone().unwrap_or_default();
        if b.group != 0 {
            return Err(err(format!("`{name}` uses @group({}); kernels use group 0 only", b.group)));
        }
        if let (0, naga::AddressSpace::Uniform) = (b.binding, var.space) {
            if let Some(why) = params(module, var.ty) {
                return Err(err(format!("`{name}` at @binding(0) does not match the host's parameters: {why}")));
            }
        }
        let i = b.binding as usize;
        if i >= 1 && spec.bindings.get(i - 1).is_some_and(|want| *want != name) {
            return Err(err(format!(
                "`{name}` is at @binding({i}), where the host binds `{}` (the host's bindings 1..: {:?})",
                spec.bindings[i - 1],
                spec.bindings
            )));
        }
        let ok = match (b.binding, var.space) {
            (0, naga::AddressSpace::Uniform) => true,
            (0, _) => false,
            (i, naga::AddressSpace::Storage { access }) => match spec.storage.get(i as usize - 1) {
                Some(Access::Read) => !access.contains(naga::StorageAccess::STORE),
                Some(Access::ReadWrite) => true,
                _ => false,
            },
            (i, naga::AddressSpace::Uniform) => spec.storage.get(i as usize - 1) == Some(&Access::Uniform),
            (i, naga::AddressSpace::Handle) => {
                spec.storage.get(i as usize - 1) == Some(&Access::Texture) && is_u32_texture_array(&module.types[var.ty].inner)
            }
            _ => false,
        };
        if !ok {
            return Err(err(format!(
                "`{name}` at @binding({}) does not match the host's layout: binding 0 is the params uniform, \
                 then {} bindings ({:?})",
                b.binding,
                spec.storage.len(),
                spec.storage
            )));
        }
    }
    if let Some(wg) = spec.workgroup {
        if ep.workgroup_size != wg {
            return Err(err(format!(
                "`{}` has @workgroup_size{:?}, but the host maps one {:?} workgroup to one output tile; keep that size (TILE in common/dispatch.wgsl)",
                spec.entry, ep.workgroup_size, wg
            )));
        }
    }
    Ok(ep.workgroup_size)
}

/// `texture_2d_array<u32>`, the one texture type `Access::Texture` binds.
fn is_u32_texture_array(t: &naga::TypeInner) -> bool {
    matches!(
        t,
        naga::TypeInner::Image {
            dim: naga::ImageDimension::D2,
            arrayed: true,
            class: naga::ImageClass::Sampled { kind: naga::ScalarKind::Uint, multi: false }
        }
    )
}

/// The layout entry of `KernelSpec::storage[i]`.
fn layout_entry(i: usize, a: Access) -> wgpu::BindGroupLayoutEntry {
    let buffer = |ty| wgpu::BindingType::Buffer { ty, has_dynamic_offset: false, min_binding_size: None };
    let ty = match a {
        Access::Uniform => buffer(wgpu::BufferBindingType::Uniform),
        Access::Read | Access::ReadWrite => buffer(wgpu::BufferBindingType::Storage { read_only: a == Access::Read }),
        Access::Texture => wgpu::BindingType::Texture {
            sample_type: wgpu::TextureSampleType::Uint,
            view_dimension: wgpu::TextureViewDimension::D2Array,
            multisampled: false,
        },
    };
    wgpu::BindGroupLayoutEntry { binding: i as u32 + 1, visibility: wgpu::ShaderStages::COMPUTE, ty, count: None }
}

impl KernelRegistry {
    pub fn new(sources: ShaderSources) -> Self {
        Self { sources, cache: Mutex::new(HashMap::new()) }
    }

    pub fn sources(&self) -> &ShaderSources {
        &self.sources
    }

    pub fn get(&self, ctx: &GpuContext, spec: KernelSpec, params: ParamsCheck, constants: &Constants) -> Result<Arc<Pipeline>> {
        let key = (spec.name, spec.entry, constants.key());
        if let Some(p) = self.cache.lock().unwrap().get(&key) {
            return Ok(p.clone());
        }
        let p = Arc::new(self.build(ctx, spec, params, constants)?);
        self.cache.lock().unwrap().insert(key, p.clone());
        Ok(p)
    }

    fn build(&self, ctx: &GpuContext, spec: KernelSpec, params: ParamsCheck, constants: &Constants) -> Result<Pipeline> {
        let src = self.sources.kernel(spec.name)?;
        let module = validate(&src, ctx.features)?;
        let file = src.origin(1).0;
        let workgroup_size = check_interface(&spec, params, &module, &file)?;
        let device = &ctx.device;
        let mut entries = vec![wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Uniform, has_dynamic_offset: false, min_binding_size: None },
            count: None,
        }];
        entries.extend(spec.storage.iter().enumerate().map(|(i, a)| layout_entry(i, *a)));
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(spec.name), entries: &entries });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(spec.name),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(spec.name),
            source: wgpu::ShaderSource::Wgsl(src.text.clone().into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(spec.name),
            layout: Some(&pl),
            module: &shader,
            entry_point: Some(spec.entry),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants: constants.as_slice(),
                zero_initialize_workgroup_memory: true,
            },
            cache: None,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Wgpu { what: format!("creating pipeline {} from {file}", spec.name), message: e.to_string() });
        }
        log::debug!("pipeline {} [{}] built (workgroup {:?})", spec.name, constants.key(), workgroup_size);
        Ok(Pipeline { spec, constants: constants.clone(), pipeline, layout, workgroup_size })
    }
}

impl GpuContext {
    /// The cached pipeline of kernel `K` with its `override`s at their defaults.
    pub fn pipeline<K: Kernel>(&self) -> Result<Arc<Pipeline>> {
        self.pipeline_with::<K>(&Constants::default())
    }

    /// The cached pipeline of `K` specialised by `constants`, built on first use.
    pub fn pipeline_with<K: Kernel>(&self, constants: &Constants) -> Result<Arc<Pipeline>> {
        self.registry.get(self, K::SPEC, super::uniform::mismatch::<K::Params>, constants)
    }

    /// Record one dispatch of `K` (its own compute pass, so it can be timed).
    pub fn dispatch<K: Kernel>(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        params: &K::Params,
        storage: &[&wgpu::Buffer],
        groups: Workgroups,
        profiler: Option<&mut Profiler>,
    ) -> Result<()> {
        self.dispatch_with::<K>(encoder, &Constants::default(), params, storage, groups, profiler)
    }

    /// `dispatch` with pipeline constants for the kernel's `override`s.
    pub fn dispatch_with<K: Kernel>(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        constants: &Constants,
        params: &K::Params,
        storage: &[&wgpu::Buffer],
        groups: Workgroups,
        profiler: Option<&mut Profiler>,
    ) -> Result<()> {
        let binds: Vec<Bind> = storage.iter().map(|b| Bind::Buffer(b)).collect();
        self.dispatch_bound::<K>(encoder, constants, params, &binds, groups, profiler)
    }

    /// `dispatch_with` for kernels that bind textures as well as buffers.
    pub fn dispatch_bound<K: Kernel>(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        constants: &Constants,
        params: &K::Params,
        binds: &[Bind],
        groups: Workgroups,
        profiler: Option<&mut Profiler>,
    ) -> Result<()> {
        let spec = K::SPEC;
        let p = self.pipeline_with::<K>(constants)?;
        self.check_binds(spec, binds)?;
        let max = self.limits.max_compute_workgroups_per_dimension;
        let [x, y, z] = groups.fold(max).ok_or_else(|| GpuError::Wgpu {
            what: spec.name.to_string(),
            message: format!("{} workgroups exceed {max} x {max}", groups.0),
        })?;
        use wgpu::util::DeviceExt;
        let ubuf = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(spec.name),
            contents: bytemuck::bytes_of(params),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let mut entries = vec![wgpu::BindGroupEntry { binding: 0, resource: ubuf.as_entire_binding() }];
        for (i, b) in binds.iter().enumerate() {
            let resource = match b {
                Bind::Buffer(b) => b.as_entire_binding(),
                Bind::Texture(v) => wgpu::BindingResource::TextureView(v),
            };
            entries.push(wgpu::BindGroupEntry { binding: i as u32 + 1, resource });
        }
        let bind =
            self.device.create_bind_group(&wgpu::BindGroupDescriptor { label: Some(spec.name), layout: &p.layout, entries: &entries });
        let timestamp_writes = profiler.and_then(|pr| pr.next_pass(spec.name));
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(spec.name), timestamp_writes });
        if x > 0 {
            pass.set_pipeline(&p.pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(x, y, z);
        }
        Ok(())
    }

    /// Counts, kinds and sizes of `binds` against `spec`.
    fn check_binds(&self, spec: KernelSpec, binds: &[Bind]) -> Result<()> {
        if binds.len() != spec.storage.len() {
            return Err(GpuError::BindingCount { kernel: spec.name, expected: spec.storage.len(), got: binds.len() });
        }
        for (i, (b, a)) in binds.iter().zip(spec.storage).enumerate() {
            let limit = match a {
                Access::Uniform => self.limits.max_uniform_buffer_binding_size,
                _ => self.max_binding_size(),
            };
            match (b, a) {
                (Bind::Buffer(b), Access::Read | Access::ReadWrite | Access::Uniform) if b.size() > limit => {
                    return Err(GpuError::BindingTooLarge { kernel: spec.name, binding: i as u32 + 1, size: b.size(), limit });
                }
                (Bind::Buffer(_), Access::Read | Access::ReadWrite | Access::Uniform) | (Bind::Texture(_), Access::Texture) => {}
                _ => {
                    return Err(GpuError::Wgpu {
                        what: spec.name.to_string(),
                        message: format!(
                            "binding {} is {a:?}, and a {} was given",
                            i + 1,
                            if let Bind::Texture(_) = b { "texture" } else { "buffer" }
                        ),
                    })
                }
            }
        }
        Ok(())
    }

    /// Dispatch one kernel, submit and wait.
    pub fn run<K: Kernel>(&self, params: &K::Params, storage: &[&wgpu::Buffer], groups: Workgroups) -> Result<()> {
        let binds: Vec<Bind> = storage.iter().map(|b| Bind::Buffer(b)).collect();
        self.run_bound::<K>(params, &binds, groups)
    }

    /// `run` for kernels that bind textures as well as buffers.
    pub fn run_bound<K: Kernel>(&self, params: &K::Params, binds: &[Bind], groups: Workgroups) -> Result<()> {
        let mut enc = self.device.create_command_encoder(&Default::default());
        self.dispatch_bound::<K>(&mut enc, &Constants::default(), params, binds, groups, None)?;
        self.submit_checked(K::SPEC.name, enc)
    }

    /// Submit and wait, turning validation errors into `GpuError`s.
    pub fn submit_checked(&self, what: &str, enc: wgpu::CommandEncoder) -> Result<()> {
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        crate::timing::count("gpu.submits", 1);
        self.queue.submit([enc.finish()]);
        let err = pollster::block_on(scope.pop());
        self.wait()?;
        match err {
            Some(e) => Err(GpuError::Wgpu { what: what.to_string(), message: e.to_string() }),
            None => Ok(()),
        }
    }
}
