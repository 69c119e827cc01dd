//! The command line: each subcommand parses its flags into a stage's
//! options (`im360::pipeline`), runs the stage and prints its report.

pub mod bench;
pub mod cubemap;
pub mod eval;
pub mod info;
pub mod interrupt;
pub mod stages;

use im360::gpu::GpuOptions;
use im360::pipeline::{interrupt::Interrupt, Context};
use std::path::Path;

/// What every subcommand shares: the global flags, and the interruption a
/// signal handler holds.
pub struct Globals {
    pub gpu: GpuOptions,
    pub interrupt: Interrupt,
}

impl Globals {
    /// A stage's context writing into `out`, with progress bars.
    pub fn context(&self, out: &Path) -> Context {
        Context::new(out).with_gpu_options(self.gpu.clone()).with_progress(true).with_interrupt(self.interrupt.clone())
    }
}
