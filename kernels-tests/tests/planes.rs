//! gray_from_rgba8, gaussian_blur and downsample2 against their CPU
//! references on stacked planes of odd sizes (not multiples of the tile or
//! of the blur's runs; a radius longer than the plane),
//! one-pixel planes and the largest supported radius. Tolerance: relative
//! 1e-5 for the blur (same operation order on both paths), exact for the
//! others.

use im360::sfm::features::planes::{self, GpuPlanes, Planes};
use kernels_tests::{ctx, rng};
use rand::Rng;

fn random_planes(w: u32, h: u32, l: u32, seed: u64) -> Planes {
    let mut r = rng(seed);
    let mut p = Planes::new(w, h, l);
    for v in p.data.iter_mut() {
        *v = r.random_range(0.0f32..1.0);
    }
    p
}

fn run<T>(ctx: &im360::gpu::GpuContext, f: impl FnOnce(&mut wgpu::CommandEncoder) -> T) -> T {
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let out = f(&mut enc);
    ctx.submit_checked("test", enc).unwrap();
    out
}

#[test]
fn gray_from_rgba8_matches_cpu() {
    let ctx = ctx();
    let mut r = rng(1);
    let (w, h, l) = (37u32, 21u32, 6u32);
    let words: Vec<u32> = (0..w * h * l).map(|_| r.random()).collect();
    let buf = im360::gpu::upload_words(&ctx, "rgba", &words).unwrap();
    let (g, v) = run(&ctx, |enc| planes::gray_gpu(&ctx, enc, &buf, w, h, l).unwrap());
    let (gc, vc) = planes::gray_cpu(&words, w, h, l);
    let (g, v) = (g.read(&ctx).unwrap(), v.read(&ctx).unwrap());
    assert_eq!(v, vc);
    let worst = g.data.iter().zip(&gc.data).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 1e-6, "gray differs by {worst}");
}

#[test]
fn gaussian_blur_matches_cpu() {
    let ctx = ctx();
    for (k, &(w, h, l, sigma)) in
        [(1u32, 1u32, 1u32, 1.0f32), (37, 21, 6, 1.6), (64, 48, 2, 3.2), (19, 70, 1, 10.0), (101, 67, 3, 2.5)].iter().enumerate()
    {
        let src = random_planes(w, h, l, 10 + k as u64);
        let g = GpuPlanes::upload(&ctx, &src).unwrap();
        let out = run(&ctx, |enc| planes::blur_gpu(&ctx, enc, &g, sigma).unwrap()).read(&ctx).unwrap();
        let cpu = planes::blur_cpu(&src, sigma).unwrap();
        let worst = out.data.iter().zip(&cpu.data).map(|(a, b)| (a - b).abs() / b.abs().max(1e-3)).fold(0.0f32, f32::max);
        assert!(worst <= 1e-5, "{w}x{h}x{l} sigma {sigma}: relative error {worst}");
    }
    // A blurred constant stays constant (weights sum to one), also at the borders.
    let mut c = Planes::new(30, 20, 1);
    c.data.iter_mut().for_each(|v| *v = 0.25);
    let b = planes::blur_cpu(&c, 2.0).unwrap();
    assert!(b.data.iter().all(|v| (v - 0.25).abs() < 1e-6));
    assert!(planes::gaussian_weights(11.0).is_err(), "radius beyond the kernel's limit");
    // A shared scratch stack gives the same blur, and one of another size is refused.
    let src = random_planes(45, 33, 2, 3);
    let g = GpuPlanes::upload(&ctx, &src).unwrap();
    let tmp = GpuPlanes::zeroed(&ctx, 45, 33, 2).unwrap();
    let via = run(&ctx, |enc| planes::blur_gpu_via(&ctx, enc, &g, &tmp, 1.3).unwrap()).read(&ctx).unwrap();
    let own = run(&ctx, |enc| planes::blur_gpu(&ctx, enc, &g, 1.3).unwrap()).read(&ctx).unwrap();
    assert_eq!(via, own);
    let wrong = GpuPlanes::zeroed(&ctx, 44, 33, 2).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    assert!(planes::blur_gpu_via(&ctx, &mut enc, &g, &wrong, 1.3).is_err(), "a scratch stack of another size must be refused");
}

#[test]
fn downsample2_matches_cpu() {
    let ctx = ctx();
    for &(w, h) in &[(1u32, 1u32), (37, 21), (64, 64)] {
        let src = random_planes(w, h, 3, 7);
        let g = GpuPlanes::upload(&ctx, &src).unwrap();
        let out = run(&ctx, |enc| planes::downsample2_gpu(&ctx, enc, &g).unwrap()).read(&ctx).unwrap();
        assert_eq!(out, planes::downsample2_cpu(&src));
        assert_eq!((out.width, out.height), (w.div_ceil(2), h.div_ceil(2)));
    }
}

/// The shader's run length and window are the host's, which sizes the
/// dispatch by them.
#[test]
fn gaussian_blur_shader_constants_are_the_hosts() {
    let src = include_str!("../../wgsl/gaussian_blur.wgsl");
    assert!(src.contains(&format!("const SEG: u32 = {}u;", planes::BLUR_RUN)), "SEG differs from planes::BLUR_RUN");
    let window = planes::BLUR_RUN + 2 * planes::MAX_RADIUS;
    assert!(src.contains(&format!("const WINDOW: u32 = {window}u;")), "WINDOW differs from BLUR_RUN + 2 MAX_RADIUS");
}
