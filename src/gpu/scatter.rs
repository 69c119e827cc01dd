//! How a backward kernel adds gradients into a shared buffer (a hash table,
//! a texture). Four ways, each its own WGSL file:
//!
//! - `NAME_fixed64.wgsl`: a 64-bit fixed-point integer add
//!   (`wgsl/common/fixed_point.wgsl`) in one `atomic<u64>` add
//!   (SHADER_INT64_ATOMIC_ALL_OPS; lavapipe and recent desktop GPUs have it).
//! - `NAME_fixed.wgsl`: the same integers added in two u32 atomics with a
//!   carry, on any adapter. Both leave the same bits in the same layout
//!   (each value's low word, then its high word), which
//!   `wgsl/fixed_resolve.wgsl` turns back into f32 or `adam_fixed` reads
//!   directly. Integer adds commute, so the result does not depend on the
//!   order the invocations run in: training is bit-for-bit repeatable,
//!   which the float adds are not (their rounding follows the scheduler,
//!   and over hundreds of Adam steps that grows into different meshes).
//!   What training uses (`Scatter::deterministic`).
//! - `NAME.wgsl`: `atomicAdd` on `atomic<f32>` (SHADER_FLOAT32_ATOMIC).
//! - `NAME_cas.wgsl`: a compare-and-swap loop on the f32's bits, any adapter.
//!
//! The last two stay for `bench`, to show what determinism costs.

use super::{buffer, Access, GpuBuffer, GpuContext, GpuError, Kernel, KernelSpec, Profiler, Workgroups};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scatter {
    /// Fixed-point integers in two u32 atomics: deterministic, any adapter.
    FixedPoint,
    /// The same integers in one u64 atomic (SHADER_INT64_ATOMIC_ALL_OPS):
    /// the same bits as `FixedPoint`, in one operation.
    FixedPoint64,
    /// `atomicAdd` on `atomic<f32>` (SHADER_FLOAT32_ATOMIC).
    FloatAtomics,
    /// A compare-and-swap loop on the f32's bits: any adapter.
    CompareAndSwap,
}

impl Scatter {
    /// The deterministic scatter training uses: one u64 atomic where the
    /// adapter has them, else two u32 ones. The sums are the same bits.
    pub fn deterministic(ctx: &GpuContext) -> Self {
        if ctx.features.contains(wgpu::Features::SHADER_INT64 | wgpu::Features::SHADER_INT64_ATOMIC_ALL_OPS) {
            Scatter::FixedPoint64
        } else {
            Scatter::FixedPoint
        }
    }

    /// The fastest float scatter the adapter has (not deterministic).
    pub fn fastest_float(ctx: &GpuContext) -> Self {
        if ctx.features.contains(wgpu::Features::SHADER_FLOAT32_ATOMIC) {
            Scatter::FloatAtomics
        } else {
            Scatter::CompareAndSwap
        }
    }

    /// Every scatter this adapter runs.
    pub fn available(ctx: &GpuContext) -> Vec<Self> {
        let mut v = vec![Scatter::FixedPoint];
        if Self::deterministic(ctx) == Scatter::FixedPoint64 {
            v.push(Scatter::FixedPoint64);
        }
        v.push(Scatter::CompareAndSwap);
        if Self::fastest_float(ctx) == Scatter::FloatAtomics {
            v.push(Scatter::FloatAtomics);
        }
        v
    }

    /// Whether the kernels add fixed-point integers (into `ScatterTarget`'s sums).
    pub fn is_fixed_point(self) -> bool {
        matches!(self, Scatter::FixedPoint | Scatter::FixedPoint64)
    }

    /// The file-name suffix of this scatter's kernels.
    pub fn suffix(self) -> &'static str {
        match self {
            Scatter::FixedPoint => "_fixed",
            Scatter::FixedPoint64 => "_fixed64",
            Scatter::FloatAtomics => "",
            Scatter::CompareAndSwap => "_cas",
        }
    }
}

/// Fraction bits of the fixed-point sums (`FIXED_FRAC_BITS` in the WGSL).
pub const FIXED_FRAC_BITS: i32 = 40;
const TWO32: f32 = 4294967296.0;
const FIXED_MAX: f32 = 4611686018427387904.0;

/// CPU twin of `fixed_encode`: `v` in units of 2^-40 as a two's-complement
/// 64-bit integer, rounded to nearest in magnitude, saturating at 2^62.
pub fn fixed_encode(v: f32) -> u64 {
    let a = (v.abs() * 2f32.powi(FIXED_FRAC_BITS)).min(FIXED_MAX);
    let m = if a < TWO32 {
        a.round_ties_even() as u64
    } else {
        let h = (a / TWO32).floor();
        ((h as u64) << 32) | (a - h * TWO32) as u64
    };
    if v < 0.0 {
        m.wrapping_neg()
    } else {
        m
    }
}

/// CPU twin of `fixed_decode`.
pub fn fixed_decode(w: u64) -> f32 {
    let negative = (w >> 63) != 0;
    let m = if negative { w.wrapping_neg() } else { w };
    let mag = ((m >> 32) as u32 as f32) * 2f32.powi(32 - FIXED_FRAC_BITS) + (m as u32 as f32) * 2f32.powi(-FIXED_FRAC_BITS);
    if negative {
        -mag
    } else {
        mag
    }
}

/// CPU reference of a fixed-point scatter followed by its resolve: the
/// values added to each slot, in any order, as the GPU's f32 result.
pub fn fixed_sum(adds: impl IntoIterator<Item = f32>) -> f32 {
    fixed_decode(adds.into_iter().fold(0u64, |s, v| s.wrapping_add(fixed_encode(v))))
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct ResolveParams {
        pub n: u32,
        pub _pad: [u32; 3],
    }
}

pub struct FixedResolve;

impl Kernel for FixedResolve {
    const SPEC: KernelSpec = KernelSpec {
        name: "fixed_resolve",
        entry: "main",
        storage: &[Access::Read, Access::ReadWrite],
        workgroup: None,
        bindings: &["sums", "values"],
    };
    type Params = ResolveParams;
}

/// A gradient of `n` f32 that backward kernels scatter into: `values` is
/// what the next stage reads (the optimiser, a gather), and for
/// the fixed-point scatters the kernels add into `sums` (the low and high
/// words of each value side by side: twice the values' size), which
/// `encode_resolve` turns into `values` (or Adam reads directly, and then
/// `sums_only` saves the f32 copy).
pub struct ScatterTarget {
    pub scatter: Scatter,
    pub n: u32,
    /// `None` only for `sums_only`.
    values: Option<GpuBuffer>,
    sums: Option<GpuBuffer>,
}

impl ScatterTarget {
    /// `bytes`: the size of `values` (at least `4 n`: optimisers read
    /// padded vec4s, and the padding stays zero).
    pub fn new(ctx: &GpuContext, label: &str, n: u32, bytes: u64, scatter: Scatter) -> Result<Self, GpuError> {
        let values = buffer::storage_zeroed(ctx, label, bytes.max(4 * n as u64))?;
        let sums = if scatter.is_fixed_point() { Some(Self::fixed_sums(ctx, label, values.size)?) } else { None };
        Ok(Self { scatter, n, values: Some(values), sums })
    }

    /// Fixed-point sums without the f32 values, for a consumer that decodes
    /// the sums itself (`adam_fixed`): the hash table's gradient would
    /// otherwise carry an f32 copy nothing reads (49 MB at the default table).
    pub fn sums_only(ctx: &GpuContext, label: &str, n: u32, bytes: u64, scatter: Scatter) -> Result<Self, GpuError> {
        if !scatter.is_fixed_point() {
            return Err(GpuError::Wgpu {
                what: label.into(),
                message: format!("{scatter:?} adds f32s; only a fixed-point scatter holds sums"),
            });
        }
        let sums = Self::fixed_sums(ctx, label, bytes.max(4 * n as u64))?;
        Ok(Self { scatter, n, values: None, sums: Some(sums) })
    }

    /// Twice the values' size, padding included, so that Adam can read them as vec4s.
    fn fixed_sums(ctx: &GpuContext, label: &str, value_bytes: u64) -> Result<GpuBuffer, GpuError> {
        buffer::storage_zeroed(ctx, &format!("{label} (fixed point)"), 2 * value_bytes)
    }

    /// The f32 gradient: the float scatters' target, or where
    /// `encode_resolve` puts the fixed-point sums. An error for `sums_only`.
    pub fn values(&self) -> Result<&GpuBuffer, GpuError> {
        self.values.as_ref().ok_or_else(|| GpuError::Wgpu {
            what: "scatter target".into(),
            message: "this gradient holds only fixed-point sums (ScatterTarget::sums_only); read them with a kernel that decodes them"
                .into(),
        })
    }

    /// The fixed-point sums (`None` for the float scatters).
    pub fn sums(&self) -> Option<&GpuBuffer> {
        self.sums.as_ref()
    }

    /// The buffer the scatter kernels add into: the fixed-point sums, or
    /// the f32 values.
    pub fn target(&self) -> &wgpu::Buffer {
        match (&self.sums, &self.values) {
            (Some(sums), _) => sums,
            (None, Some(values)) => values,
            (None, None) => unreachable!("a float scatter target always has values"),
        }
    }

    /// Write fixed-point sums (`fixed_encode`'s integers) directly, for
    /// tests of the kernels that read them.
    pub fn write_sums(&self, ctx: &GpuContext, sums: &[u64]) -> anyhow::Result<()> {
        let Some(buf) = &self.sums else {
            anyhow::bail!("write_sums: a float scatter's gradient holds no fixed-point sums");
        };
        if sums.len() > self.n as usize {
            anyhow::bail!("write_sums: {} sums for a gradient of {}", sums.len(), self.n);
        }
        let words: Vec<u32> = sums.iter().flat_map(|&s| [s as u32, (s >> 32) as u32]).collect();
        ctx.queue.write_buffer(buf, 0, bytemuck::cast_slice(&words));
        Ok(())
    }

    /// Record zeroing what the scatter adds into, for a fresh gradient.
    pub fn encode_clear(&self, enc: &mut wgpu::CommandEncoder) {
        enc.clear_buffer(self.target(), 0, None);
    }

    /// Record turning the fixed-point sums into `values` (nothing for the
    /// float scatters, which add into `values` directly).
    pub fn encode_resolve(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, prof: Option<&mut Profiler>) -> Result<(), GpuError> {
        if let Some(sums) = &self.sums {
            let group = ctx.pipeline::<FixedResolve>()?.group_size();
            let p = ResolveParams { n: self.n, _pad: [0; 3] };
            ctx.dispatch::<FixedResolve>(enc, &p, &[sums, self.values()?], Workgroups::for_items(self.n as u64, group), prof)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_point_round_trips_and_sums_exactly() {
        for v in [0.0f32, 1.0, -1.0, 0.1, -0.1, 3.5e-12, -7.0e-13, 1234.567, -4.0e6, 1e-30] {
            let back = fixed_decode(fixed_encode(v));
            assert!((back - v).abs() <= v.abs() * 1e-7 + 2f32.powi(-41), "{v} -> {back}");
        }
        // Below half a unit rounds to zero; a sign change of zero is zero.
        assert_eq!(fixed_encode(2f32.powi(-42)), 0);
        assert_eq!(fixed_encode(-0.0), 0);
        // Order does not matter, and cancellation is exact.
        let adds = [0.3f32, -1e-9, 2.5, -0.3, 1e-9, -2.5, 7.25];
        let mut rev = adds;
        rev.reverse();
        assert_eq!(fixed_sum(adds).to_bits(), fixed_sum(rev).to_bits());
        assert_eq!(fixed_sum(adds), 7.25);
        // Saturation instead of wrapping into the sign.
        assert!(fixed_decode(fixed_encode(f32::MAX)) > 4e6);
        assert!(fixed_decode(fixed_encode(f32::MIN)) < -4e6);
    }
}
