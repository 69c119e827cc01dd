//! The thin GPU host: adapter and device (`context`), shader sources with
//! `#import` and overrides (`source`), naga validation and the pipeline cache
//! (`registry`), typed kernels and dispatch (`kernel`), buffers and textures (`buffer`)
//! timestamp profiling (`profiler`), the shared prefix sum (`scan`), and
//! the gradient scatters, deterministic or not (`scatter`), and kernel
//! parameter structs checked against their shaders (`uniform`).

pub mod bench_cases;
pub mod buffer;
pub mod context;
pub mod error;
pub mod iota;
pub mod kernel;
pub mod profiler;
pub mod registry;
pub mod scan;
pub mod scatter;
pub mod source;
pub mod uniform;

pub use buffer::{readback, readback_words, upload_storage, upload_words, GpuBuffer, GpuTexture};
pub use context::{GpuContext, GpuOptions};
pub use error::GpuError;
pub use kernel::{Access, Bind, Constants, Kernel, KernelSpec, Workgroups};
pub use profiler::{Profiler, Timing};
pub use scatter::{Scatter, ScatterTarget};
