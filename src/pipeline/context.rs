//! What every stage runs in: the output folder, the GPU (opened on first
//! use, so that a stage with nothing for it, such as importing matches,
//! never needs one), progress bars and interruption.

use super::interrupt::Interrupt;
use crate::gpu::{GpuContext, GpuOptions};
use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

pub struct Context {
    out: PathBuf,
    gpu_options: GpuOptions,
    gpu: OnceLock<Arc<GpuContext>>,
    progress: bool,
    interrupt: Interrupt,
    /// The identities of the captures whose every image was decoded whole
    /// in this context: `run` checks first, and its match stage need not again.
    verified: std::sync::Mutex<std::collections::HashSet<String>>,
}

impl Context {
    /// Stages write under `out`; the GPU is the default adapter, progress
    /// bars are hidden and nothing interrupts.
    pub fn new(out: impl Into<PathBuf>) -> Self {
        Self {
            out: out.into(),
            gpu_options: GpuOptions::default(),
            gpu: OnceLock::new(),
            progress: false,
            interrupt: Interrupt::default(),
            verified: Default::default(),
        }
    }

    /// Kernels overridden from a folder (`--wgsl-dir`).
    pub fn with_gpu_options(mut self, o: GpuOptions) -> Self {
        self.gpu_options = o;
        self
    }

    /// Progress bars on the terminal (they draw nothing without one).
    pub fn with_progress(mut self, on: bool) -> Self {
        self.progress = on;
        self
    }

    /// Interruption shared with whoever stops the work (a signal handler).
    pub fn with_interrupt(mut self, i: Interrupt) -> Self {
        self.interrupt = i;
        self
    }

    /// The same stages into another folder, on the same GPU.
    pub fn with_out(mut self, out: impl Into<PathBuf>) -> Self {
        self.out = out.into();
        self
    }

    /// A context like this one (options, progress, interruption) writing
    /// into `out`; it opens its own GPU when it needs one.
    pub fn sibling(&self, out: impl Into<PathBuf>) -> Self {
        Context::new(out).with_gpu_options(self.gpu_options.clone()).with_progress(self.progress).with_interrupt(self.interrupt.clone())
    }

    pub fn out(&self) -> &Path {
        &self.out
    }

    /// Decodes every image of `cap` whole (with a progress bar), once per
    /// capture in this context.
    pub fn verify(&self, cap: &crate::scene::capture::Capture) -> Result<()> {
        if self.verified.lock().is_ok_and(|v| v.contains(&cap.identity)) {
            return Ok(());
        }
        let bar = self.bar(cap.images.len(), "checking images [{bar:30}] {pos}/{len}");
        cap.verify(|k| bar.set_position(k as u64))?;
        bar.finish_and_clear();
        if let Ok(mut v) = self.verified.lock() {
            v.insert(cap.identity.clone());
        }
        Ok(())
    }

    pub fn gpu_options(&self) -> &GpuOptions {
        &self.gpu_options
    }

    /// The GPU, opened the first time a stage asks for it.
    pub fn gpu(&self) -> Result<&Arc<GpuContext>> {
        if let Some(g) = self.gpu.get() {
            return Ok(g);
        }
        let g = GpuContext::new(&self.gpu_options)?;
        Ok(self.gpu.get_or_init(|| g))
    }

    /// Whoever may stop a stage (a signal handler) holds a clone of this.
    pub fn interrupt(&self) -> &Interrupt {
        &self.interrupt
    }

    /// A bar of `len` steps drawn with `template` (indicatif's), or a
    /// hidden one that still counts.
    pub fn bar(&self, len: usize, template: &str) -> ProgressBar {
        if !self.progress {
            return ProgressBar::hidden();
        }
        let style = ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()).progress_chars("=> ");
        ProgressBar::new(len as u64).with_style(style)
    }
}
