use std::path::PathBuf;

/// Everything the GPU host can refuse, each with what to do about it.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error(
        "no GPU adapter found{detail}. Install a Vulkan driver: on Debian or Ubuntu \
         `apt-get install mesa-vulkan-drivers` gives the lavapipe software driver; \
         then select it with WGPU_BACKEND=vulkan"
    )]
    NoAdapter { detail: String },

    #[error("no adapter matches WGPU_ADAPTER_NAME={wanted:?}; available: {available}")]
    AdapterNameNotFound { wanted: String, available: String },

    #[error("could not create a device on {adapter}: {source}")]
    Device { adapter: String, source: wgpu::RequestDeviceError },

    #[error("unknown kernel {name:?}: there is no wgsl/{name}.wgsl (embedded kernels: {known})")]
    UnknownKernel { name: String, known: String },

    #[error("{file}: `#import {import}`: no such shared module (looked for common/{import}.wgsl{hint})")]
    UnknownImport { file: String, import: String, hint: String },

    #[error("cannot read shader override {path}: {source}")]
    OverrideRead { path: PathBuf, source: std::io::Error },

    #[error("--wgsl-dir {path}: not a directory")]
    OverrideDir { path: PathBuf },

    /// One line: `file:line:column: message`, as compilers print it.
    #[error("shader {file}:{line}:{column}: {message}")]
    Shader { file: String, line: u32, column: u32, message: String },

    #[error("shader {file}: {message}")]
    ShaderInterface { file: String, message: String },

    #[error(
        "{kernel}: binding {binding} needs {size} bytes, above this adapter's limit of {limit} bytes per \
         storage binding; use a smaller input (or tiles) for this kernel"
    )]
    BindingTooLarge { kernel: &'static str, binding: u32, size: u64, limit: u64 },

    #[error("{kernel}: expected {expected} bindings after the params uniform, got {got}")]
    BindingCount { kernel: &'static str, expected: usize, got: usize },

    #[error("{what}: {message}")]
    Wgpu { what: String, message: String },

    #[error("buffer readback failed: {0}")]
    Readback(String),
}

pub type Result<T, E = GpuError> = std::result::Result<T, E>;
