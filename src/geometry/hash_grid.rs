//! Multiresolution hash encoding (Instant-NGP) of points in the scene's
//! bounds: `wgsl/hash_encode.wgsl` (forward) and the backward scatter of
//! gradients into the table, `wgsl/hash_encode_backward_fixed64.wgsl` and
//! `_fixed.wgsl` (deterministic fixed point in one u64 atomic or two u32
//! ones, what training uses), `_backward.wgsl` (float
//! atomics) and `_backward_cas.wgsl` (compare-and-swap; see
//! `gpu::scatter`), with their CPU references. The shared indexing is
//! `wgsl/common/hash_grid.wgsl`.
//!
//! Levels grow geometrically from `base_resolution` to `max_resolution`
//! cells per axis; a level whose grid points fit its share of the table is
//! indexed densely (no collisions), finer ones through the spatial hash
//! `x ^ 2654435761 y ^ 805459861 z` modulo the table size.

use crate::gpu::{buffer, Access, GpuContext, Kernel, KernelSpec, Profiler, ScatterTarget, Workgroups};
use anyhow::{bail, Result};
use glam::Vec3;

/// Features per table entry (fixed: the kernels read them as a `vec2`).
pub const FEATURES: usize = 2;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HashGridConfig {
    pub levels: u32,
    /// Table entries per level are at most `2^log2_table`.
    pub log2_table: u32,
    pub base_resolution: u32,
    pub max_resolution: u32,
}

impl Default for HashGridConfig {
    /// The paper's setting: 16 levels x 2 features, 2^19 entries per level,
    /// resolutions from 16 to 2048.
    fn default() -> Self {
        Self { levels: 16, log2_table: 19, base_resolution: 16, max_resolution: 2048 }
    }
}

/// One level's place in the table (`HashLevel` in the WGSL).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Level {
    pub resolution: u32,
    pub offset: u32,
    pub size: u32,
    pub hashed: u32,
}

impl HashGridConfig {
    pub fn check(&self) -> Result<()> {
        if self.levels == 0 || self.levels > MAX_LEVELS {
            bail!("hash grid: {} levels; use 1 to {MAX_LEVELS}", self.levels);
        }
        if !(4..=24).contains(&self.log2_table) {
            bail!("hash grid: 2^{} table entries per level; use 2^4 to 2^24", self.log2_table);
        }
        if self.base_resolution == 0 || self.max_resolution < self.base_resolution {
            bail!("hash grid: resolutions {} to {} must be positive and increasing", self.base_resolution, self.max_resolution);
        }
        Ok(())
    }

    /// Per-level resolution, offset and size.
    pub fn levels(&self) -> Vec<Level> {
        let t = 1u64 << self.log2_table;
        let growth = if self.levels > 1 {
            ((self.max_resolution as f64).ln() - (self.base_resolution as f64).ln()) / (self.levels - 1) as f64
        } else {
            0.0
        }
        .exp();
        let mut offset = 0u32;
        (0..self.levels)
            .map(|l| {
                let resolution = ((self.base_resolution as f64 * growth.powi(l as i32)) + 1e-9).floor().max(1.0) as u32;
                let points = (resolution as u64 + 1).pow(3);
                let (size, hashed) = if points <= t { (points as u32, 0) } else { (t as u32, 1) };
                let lv = Level { resolution, offset, size, hashed };
                offset += size;
                lv
            })
            .collect()
    }

    pub fn table_entries(&self) -> usize {
        self.levels().iter().map(|l| l.size as usize).sum()
    }

    /// Encoded features per point.
    pub fn output_dim(&self) -> usize {
        self.levels as usize * FEATURES
    }
}

/// The scene box the grid spans; points outside are clamped onto it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    pub min: Vec3,
    pub size: Vec3,
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub n_points: u32,
        pub levels: u32,
        pub _pad0: [u32; 2],
        pub bbox_min: [f32; 3],
        pub _pad1: u32,
        pub bbox_size: [f32; 3],
        pub _pad2: u32,
    }
}

pub use crate::gpu::Scatter;

pub struct HashEncode;
pub struct HashEncodeBackward;
pub struct HashEncodeBackwardCas;
pub struct HashEncodeBackwardFixed;
pub struct HashEncodeBackwardFixed64;

/// The level table, a uniform block, then positions, features or their
/// gradients, and the table or its gradient.
const IO: &[Access] = &[Access::Uniform, Access::Read, Access::Read, Access::ReadWrite];

/// Levels the kernels' uniform level table holds (`HASH_MAX_LEVELS`).
pub const MAX_LEVELS: u32 = 32;

impl Kernel for HashEncode {
    const SPEC: KernelSpec = KernelSpec {
        name: "hash_encode",
        entry: "main",
        storage: IO,
        workgroup: None,
        bindings: &["levels", "positions", "table", "features"],
    };
    type Params = Params;
}

impl Kernel for HashEncodeBackward {
    const SPEC: KernelSpec =
        KernelSpec { name: "hash_encode_backward", bindings: &["levels", "positions", "d_features", "d_table"], ..HashEncode::SPEC };
    type Params = Params;
}

impl Kernel for HashEncodeBackwardCas {
    const SPEC: KernelSpec =
        KernelSpec { name: "hash_encode_backward_cas", bindings: &["levels", "positions", "d_features", "cas_sums"], ..HashEncode::SPEC };
    type Params = Params;
}

impl Kernel for HashEncodeBackwardFixed {
    const SPEC: KernelSpec = KernelSpec {
        name: "hash_encode_backward_fixed",
        bindings: &["levels", "positions", "d_features", "fixed_sums"],
        ..HashEncode::SPEC
    };
    type Params = Params;
}

impl Kernel for HashEncodeBackwardFixed64 {
    const SPEC: KernelSpec = KernelSpec {
        name: "hash_encode_backward_fixed64",
        bindings: &["levels", "positions", "d_features", "fixed_sums"],
        ..HashEncode::SPEC
    };
    type Params = Params;
}

/// Table entries and trilinear weights of the 8 corners around `x` at one
/// level: the CPU twin of `hash_corners`, with the same f32 operations.
pub fn corners(b: &Bounds, lv: &Level, x: Vec3) -> ([u32; 8], [f32; 8]) {
    let unit = ((x - b.min) / b.size).clamp(Vec3::ZERO, Vec3::ONE);
    let s = unit * lv.resolution as f32;
    let cell = s.floor().to_array().map(|v| (v as u32).min(lv.resolution - 1));
    let f = [s.x - cell[0] as f32, s.y - cell[1] as f32, s.z - cell[2] as f32];
    let side = lv.resolution + 1;
    let mut entry = [0u32; 8];
    let mut weight = [0f32; 8];
    for c in 0..8u32 {
        let d = [c & 1, (c >> 1) & 1, (c >> 2) & 1];
        let g = [cell[0] + d[0], cell[1] + d[1], cell[2] + d[2]];
        let idx = if lv.hashed == 0 {
            g[0] + side * (g[1] + side * g[2])
        } else {
            (g[0] ^ g[1].wrapping_mul(2654435761) ^ g[2].wrapping_mul(805459861)) & (lv.size - 1)
        };
        entry[c as usize] = lv.offset + idx;
        let w = |k: usize| if d[k] == 1 { f[k] } else { 1.0 - f[k] };
        weight[c as usize] = w(0) * w(1) * w(2);
    }
    (entry, weight)
}

fn check_inputs(cfg: &HashGridConfig, table: &[f32], b: &Bounds) -> Result<()> {
    cfg.check()?;
    if table.len() != cfg.table_entries() * FEATURES {
        bail!("hash grid: the table holds {} floats, the configuration needs {}", table.len(), cfg.table_entries() * FEATURES);
    }
    if !b.size.is_finite() || !b.min.is_finite() || b.size.min_element() <= 0.0 {
        bail!("hash grid: bounds {:?} + {:?} must be finite with a positive size", b.min, b.size);
    }
    Ok(())
}

/// CPU reference of the forward pass: `[point][level][feature]`.
pub fn encode_cpu(cfg: &HashGridConfig, b: &Bounds, table: &[f32], positions: &[Vec3]) -> Result<Vec<f32>> {
    check_inputs(cfg, table, b)?;
    let levels = cfg.levels();
    let mut out = Vec::with_capacity(positions.len() * cfg.output_dim());
    for x in positions {
        for lv in &levels {
            let (e, w) = corners(b, lv, *x);
            let mut acc = [0f32; FEATURES];
            for k in 0..8 {
                for (f, a) in acc.iter_mut().enumerate() {
                    *a += w[k] * table[e[k] as usize * FEATURES + f];
                }
            }
            out.extend_from_slice(&acc);
        }
    }
    Ok(out)
}

/// CPU reference of the backward pass: the table gradient of
/// `sum(d_features * features)`, accumulated in f64.
pub fn backward_cpu(cfg: &HashGridConfig, b: &Bounds, positions: &[Vec3], d_features: &[f32]) -> Result<Vec<f32>> {
    cfg.check()?;
    let levels = cfg.levels();
    let dim = cfg.output_dim();
    if d_features.len() != positions.len() * dim {
        bail!("hash grid: {} feature gradients for {} points of {dim}", d_features.len(), positions.len());
    }
    let mut grad = vec![0f64; cfg.table_entries() * FEATURES];
    for (p, x) in positions.iter().enumerate() {
        for (l, lv) in levels.iter().enumerate() {
            let (e, w) = corners(b, lv, *x);
            for k in 0..8 {
                for f in 0..FEATURES {
                    grad[e[k] as usize * FEATURES + f] += (w[k] * d_features[(p * levels.len() + l) * FEATURES + f]) as f64;
                }
            }
        }
    }
    Ok(grad.into_iter().map(|g| g as f32).collect())
}

/// A table on the GPU with its level layout and bounds.
pub struct GpuHashGrid {
    pub config: HashGridConfig,
    pub bounds: Bounds,
    levels: buffer::GpuBuffer,
    pub table: buffer::GpuBuffer,
}

impl GpuHashGrid {
    pub fn new(ctx: &GpuContext, config: HashGridConfig, bounds: Bounds, table: &[f32]) -> Result<Self> {
        check_inputs(&config, table, &bounds)?;
        Ok(Self {
            config,
            bounds,
            levels: buffer::upload_uniform(
                ctx,
                "hash levels",
                bytemuck::cast_slice(&config.levels()),
                (MAX_LEVELS as usize * std::mem::size_of::<Level>()) as u64,
            )?,
            // Padded to whole vec4s for Adam (`adam::padded`); the padding is never hashed to.
            table: buffer::upload_array(ctx, "hash table", &crate::nn::adam::pad(table))?,
        })
    }

    fn params(&self, n: u32) -> Params {
        Params {
            n_points: n,
            levels: self.config.levels,
            _pad0: [0; 2],
            bbox_min: self.bounds.min.to_array(),
            _pad1: 0,
            bbox_size: self.bounds.size.to_array(),
            _pad2: 0,
        }
    }

    fn groups(&self, ctx: &GpuContext, n: u32) -> Result<Workgroups> {
        let group = ctx.pipeline::<HashEncode>()?.group_size();
        Ok(Workgroups::for_items(n as u64 * self.config.levels as u64, group))
    }

    /// Record the forward pass for `n` points (`positions`: 3 f32 each)
    /// into `features` (`n * output_dim` f32).
    pub fn encode_forward(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        n: u32,
        positions: &wgpu::Buffer,
        features: &wgpu::Buffer,
        prof: Option<&mut Profiler>,
    ) -> Result<()> {
        let g = self.groups(ctx, n)?;
        ctx.dispatch::<HashEncode>(enc, &self.params(n), &[&self.levels, positions, &self.table, features], g, prof)?;
        Ok(())
    }

    /// A table gradient for `scatter` to add into.
    pub fn gradient(&self, ctx: &GpuContext, scatter: Scatter) -> Result<ScatterTarget> {
        let n = (self.config.table_entries() * FEATURES) as u32;
        Ok(ScatterTarget::new(ctx, "hash d_table", n, self.table.size, scatter)?)
    }

    /// A fixed-point table gradient with no f32 copy, for training, where
    /// `adam_fixed` reads the sums.
    pub fn gradient_sums(&self, ctx: &GpuContext, scatter: Scatter) -> Result<ScatterTarget> {
        let n = (self.config.table_entries() * FEATURES) as u32;
        Ok(ScatterTarget::sums_only(ctx, "hash d_table", n, self.table.size, scatter)?)
    }

    /// Record the backward pass: adds the table gradient of
    /// `sum(d_features * features)` into `d_table` (clear it first for a
    /// fresh gradient, resolve it after for its f32 values).
    #[allow(clippy::too_many_arguments)]
    pub fn encode_backward(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        n: u32,
        positions: &wgpu::Buffer,
        d_features: &wgpu::Buffer,
        d_table: &ScatterTarget,
        prof: Option<&mut Profiler>,
    ) -> Result<()> {
        let g = self.groups(ctx, n)?;
        let p = self.params(n);
        let s: [&wgpu::Buffer; 4] = [&self.levels, positions, d_features, d_table.target()];
        match d_table.scatter {
            Scatter::FixedPoint => ctx.dispatch::<HashEncodeBackwardFixed>(enc, &p, &s, g, prof)?,
            Scatter::FixedPoint64 => ctx.dispatch::<HashEncodeBackwardFixed64>(enc, &p, &s, g, prof)?,
            Scatter::FloatAtomics => ctx.dispatch::<HashEncodeBackward>(enc, &p, &s, g, prof)?,
            Scatter::CompareAndSwap => ctx.dispatch::<HashEncodeBackwardCas>(enc, &p, &s, g, prof)?,
        }
        Ok(())
    }

    /// Forward pass with upload and readback.
    pub fn encode(&self, ctx: &GpuContext, positions: &[Vec3]) -> Result<Vec<f32>> {
        let n = positions.len();
        let pos = upload_positions(ctx, positions)?;
        let out = buffer::storage_zeroed(ctx, "hash features", (n * self.config.output_dim() * 4) as u64)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.encode_forward(ctx, &mut enc, n as u32, &pos, &out, None)?;
        ctx.submit_checked("hash_encode", enc)?;
        Ok(buffer::readback_array(ctx, &out)?)
    }

    /// Backward pass with upload and readback: the table gradient.
    pub fn backward(&self, ctx: &GpuContext, positions: &[Vec3], d_features: &[f32], scatter: Scatter) -> Result<Vec<f32>> {
        let n = positions.len();
        if d_features.len() != n * self.config.output_dim() {
            bail!("hash grid: {} feature gradients for {n} points of {}", d_features.len(), self.config.output_dim());
        }
        let pos = upload_positions(ctx, positions)?;
        let d = buffer::upload_array(ctx, "hash d_features", d_features)?;
        let d_table = self.gradient(ctx, scatter)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.encode_backward(ctx, &mut enc, n as u32, &pos, &d, &d_table, None)?;
        d_table.encode_resolve(ctx, &mut enc, None)?;
        ctx.submit_checked("hash_encode_backward", enc)?;
        let mut d: Vec<f32> = buffer::readback_array(ctx, d_table.values()?)?;
        d.truncate(self.config.table_entries() * FEATURES);
        Ok(d)
    }
}

/// Points as the kernels read them: 3 f32 each.
pub fn upload_positions(ctx: &GpuContext, positions: &[Vec3]) -> Result<buffer::GpuBuffer> {
    let flat: Vec<f32> = positions.iter().flat_map(|p| p.to_array()).collect();
    Ok(buffer::upload_array(ctx, "hash positions", &flat)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_levels_span_16_to_2048_and_hash_only_when_dense_does_not_fit() {
        let cfg = HashGridConfig::default();
        let lv = cfg.levels();
        assert_eq!(lv.len(), 16);
        assert_eq!(lv[0].resolution, 16);
        assert_eq!(lv[15].resolution, 2048);
        for w in lv.windows(2) {
            assert!(w[1].resolution > w[0].resolution);
            assert_eq!(w[1].offset, w[0].offset + w[0].size);
        }
        for l in &lv {
            let dense = (l.resolution as u64 + 1).pow(3);
            assert_eq!(l.hashed == 1, dense > 1 << 19, "{l:?}");
            assert!(l.size <= 1 << 19);
        }
    }

    #[test]
    fn weights_sum_to_one_and_corners_hit_their_grid_points() {
        let cfg = HashGridConfig { levels: 3, log2_table: 10, base_resolution: 4, max_resolution: 16 };
        let b = Bounds { min: Vec3::new(-1.0, -2.0, 0.5), size: Vec3::new(2.0, 4.0, 3.0) };
        for lv in cfg.levels() {
            for x in [b.min, b.min + b.size, b.min + 0.37 * b.size, b.min - Vec3::ONE] {
                let (e, w) = corners(&b, &lv, x);
                assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
                assert!(e.iter().all(|&i| i >= lv.offset && i < lv.offset + lv.size));
            }
        }
    }

    #[test]
    fn bad_configurations_are_refused() {
        let b = Bounds { min: Vec3::ZERO, size: Vec3::ONE };
        let cfg = HashGridConfig { levels: 0, ..Default::default() };
        assert!(encode_cpu(&cfg, &b, &[], &[]).unwrap_err().to_string().contains("levels"));
        let cfg = HashGridConfig { levels: 2, log2_table: 8, base_resolution: 2, max_resolution: 4 };
        assert!(encode_cpu(&cfg, &b, &[0.0; 3], &[]).unwrap_err().to_string().contains("table holds 3"));
        let flat = Bounds { min: Vec3::ZERO, size: Vec3::new(1.0, 0.0, 1.0) };
        let t = vec![0.0; cfg.table_entries() * FEATURES];
        assert!(encode_cpu(&cfg, &flat, &t, &[]).unwrap_err().to_string().contains("positive size"));
    }
}
