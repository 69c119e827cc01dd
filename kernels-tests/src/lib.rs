//! Shared harness for the kernel tests: one GPU context per test binary,
//! seeded random inputs, and comparisons with stated tolerances.
//!
//! Tolerances (GPU against the CPU reference):
//! * 8-bit data: at most 1/255 per channel (one rounding step).
//! * float data: relative error at most 1e-5 per element. Float inputs are
//!   smooth random fields on the sphere with values in [0.5, 1.5], so the
//!   bound measures the kernel, not the conditioning of sampling white noise
//!   (where one ulp of a coordinate moves the result by a full value).

use glam::DVec3;
use im360::gpu::{GpuContext, GpuOptions, Scatter};
use im360::raster::{PixelFormat, Raster};
use im360::scene::camera::{CubeFace, Erp, CUBE_FACES};
use rand::{Rng, SeedableRng};
use std::sync::{Arc, OnceLock};

pub const U8_TOL: f32 = 1.0 / 255.0 + 1e-6;
pub const F32_REL_TOL: f32 = 1e-5;
/// Masked float resampling: alpha is the coverage of a binary mask, a step
/// function, so it moves with the f32 sample position itself (about 1e-5 px
/// on lavapipe); it gets an absolute bound instead of a relative one.
pub const COVERAGE_ABS_TOL: f32 = 2e-4;

/// The adapter wgpu picks (lavapipe in CI). There is no silent skip: a
/// machine without one fails here, with the error saying what to install.
pub fn ctx() -> Arc<GpuContext> {
    static CTX: OnceLock<Arc<GpuContext>> = OnceLock::new();
    CTX.get_or_init(|| match GpuContext::new(&GpuOptions::default()) {
        Ok(c) => {
            eprintln!("kernels-tests on {}", c.adapter_description());
            c
        }
        Err(e) => panic!("kernels-tests need a GPU adapter: {e}"),
    })
    .clone()
}

/// Every gradient scatter the adapter runs (`Scatter::available`). CI runs
/// on lavapipe, which has 64-bit atomics: there the `_fixed64` kernels must
/// be among them, so their tests cannot pass by skipping them.
pub fn scatters(ctx: &GpuContext) -> Vec<Scatter> {
    let s = Scatter::available(ctx);
    if ctx.info.name.contains("llvmpipe") {
        assert!(s.contains(&Scatter::FixedPoint64), "lavapipe has SHADER_INT64_ATOMIC_ALL_OPS; features {:?}", ctx.features);
    }
    s
}

/// The deterministic scatters: two u32 atomics first, then one u64 where
/// the adapter has them (always on lavapipe, see `scatters`).
pub fn fixed_scatters(ctx: &GpuContext) -> Vec<Scatter> {
    let s: Vec<Scatter> = scatters(ctx).into_iter().filter(|s| s.is_fixed_point()).collect();
    assert_eq!(s[0], Scatter::FixedPoint);
    s
}

pub fn rng(seed: u64) -> rand_pcg::Pcg64 {
    rand_pcg::Pcg64::seed_from_u64(seed)
}

pub fn noise(width: u32, height: u32, format: PixelFormat, seed: u64) -> Raster {
    let mut r = rng(seed);
    let mut img = Raster::new(width, height, format);
    for w in img.words.iter_mut() {
        *w = match format {
            PixelFormat::Rgba8 => r.random::<u32>(),
            PixelFormat::F32 { .. } => r.random_range(0.0f32..1.0).to_bits(),
        };
    }
    img
}

/// A random mask in the alpha channel (about `frac` of pixels invalid),
/// made of blobs rather than salt, like a tripod or a car roof.
pub fn with_blob_mask(mut img: Raster, frac: f64, seed: u64) -> Raster {
    let mut r = rng(seed);
    let erp = Erp::new(img.width, img.height);
    let centres: Vec<DVec3> =
        (0..6).map(|_| DVec3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)).normalize()).collect();
    let cos_r = 1.0 - 2.0 * frac / centres.len() as f64;
    for y in 0..img.height {
        for x in 0..img.width {
            let d = erp.pixel_center_bearing(x, y);
            let hidden = centres.iter().any(|c| c.dot(d) > cos_r);
            let mut v = img.fetch(x, y);
            v[3] = if hidden { 0.0 } else { 1.0 };
            img.store(x, y, v);
        }
    }
    img
}

/// A smooth random function of direction, with values in [0.5, 1.5] per channel.
pub struct SmoothField {
    waves: Vec<[(DVec3, f64, f64); 4]>,
}

impl SmoothField {
    pub fn new(seed: u64) -> Self {
        let mut r = rng(seed);
        let waves = (0..4)
            .map(|_| {
                std::array::from_fn(|_| {
                    let k = DVec3::new(r.random_range(-3.0..3.0), r.random_range(-3.0..3.0), r.random_range(-3.0..3.0));
                    (k, r.random_range(0.0..std::f64::consts::TAU), r.random_range(0.02..0.12))
                })
            })
            .collect();
        Self { waves }
    }

    pub fn eval(&self, d: DVec3) -> [f32; 4] {
        let d = d.normalize();
        let mut out = [1.0f32; 4];
        for (c, w) in self.waves.iter().enumerate() {
            out[c] = (1.0 + w.iter().map(|(k, p, a)| a * (k.dot(d) + p).sin()).sum::<f64>()) as f32;
        }
        out
    }

    pub fn erp(&self, width: u32, height: u32, channels: u32) -> Raster {
        let erp = Erp::new(width, height);
        let mut img = Raster::new(width, height, PixelFormat::F32 { channels });
        for y in 0..height {
            for x in 0..width {
                img.store(x, y, self.eval(erp.pixel_center_bearing(x, y)));
            }
        }
        img
    }

    /// Six stacked faces, `size x 6*size`.
    pub fn cube(&self, size: u32, channels: u32) -> Raster {
        let mut img = Raster::new(size, 6 * size, PixelFormat::F32 { channels });
        for f in CUBE_FACES {
            for y in 0..size {
                for x in 0..size {
                    let d = f.pixel_to_dir(size, x as f64 + 0.5, y as f64 + 0.5);
                    img.store(x, f.index() as u32 * size + y, self.eval(d));
                }
            }
        }
        img
    }
}

fn check_shapes(gpu: &Raster, cpu: &Raster) {
    assert_eq!((gpu.width, gpu.height, gpu.format), (cpu.width, cpu.height, cpu.format), "GPU and CPU outputs differ in shape");
}

/// The worst per-channel difference, for reporting.
pub fn worst(gpu: &Raster, cpu: &Raster, rel: bool) -> (f32, u32, u32, usize) {
    check_shapes(gpu, cpu);
    let mut w = (0.0f32, 0, 0, 0);
    for y in 0..gpu.height {
        for x in 0..gpu.width {
            let (a, b) = (gpu.fetch(x, y), cpu.fetch(x, y));
            for c in 0..gpu.format.channels() as usize {
                let d = (a[c] - b[c]).abs() / if rel { b[c].abs().max(1e-6) } else { 1.0 };
                if d > w.0 || d.is_nan() {
                    w = (d, x, y, c);
                }
            }
        }
    }
    w
}

/// Masked outputs: colour as `assert_matches`, coverage (alpha) to `COVERAGE_ABS_TOL` for floats.
pub fn assert_matches_masked(what: &str, gpu: &Raster, cpu: &Raster) {
    if gpu.format == PixelFormat::Rgba8 {
        return assert_matches(what, gpu, cpu);
    }
    check_shapes(gpu, cpu);
    let strip = |r: &Raster, alpha: bool| {
        let mut o = r.clone();
        for y in 0..r.height {
            for x in 0..r.width {
                let mut v = r.fetch(x, y);
                if alpha {
                    v = [v[3], 0.0, 0.0, 0.0];
                } else {
                    v[3] = 1.0;
                }
                o.store(x, y, v);
            }
        }
        o
    };
    assert_matches(&format!("{what} (colour)"), &strip(gpu, false), &strip(cpu, false));
    let (d, x, y, _) = worst(&strip(gpu, true), &strip(cpu, true), false);
    assert!(d <= COVERAGE_ABS_TOL, "{what}: coverage differs by {d:e} (tolerance {COVERAGE_ABS_TOL:e}) at ({x}, {y})");
}

/// GPU against CPU with the tolerance of the format.
pub fn assert_matches(what: &str, gpu: &Raster, cpu: &Raster) {
    let (rel, tol) = match gpu.format {
        PixelFormat::Rgba8 => (false, U8_TOL),
        PixelFormat::F32 { .. } => (true, F32_REL_TOL),
    };
    let (d, x, y, c) = worst(gpu, cpu, rel);
    assert!(
        d <= tol,
        "{what}: GPU differs from the CPU reference by {d:e} (tolerance {tol:e}) at ({x}, {y}) channel {c}: gpu {:?} cpu {:?}",
        gpu.fetch(x, y),
        cpu.fetch(x, y)
    );
}

pub fn face_dir(face: usize, size: u32, x: u32, y: u32) -> DVec3 {
    CubeFace::from_index(face).pixel_to_dir(size, x as f64 + 0.5, y as f64 + 0.5)
}
