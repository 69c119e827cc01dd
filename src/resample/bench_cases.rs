//! The bench cases of these kernels (`im360-gpu bench`): each makes its
//! inputs, times the kernel on the GPU and its CPU reference on the same
//! input, and reports a throughput.

use crate::bench::{noise_rgba8, result, time_cpu, time_gpu, Bench, BenchCase, BenchResult, Case};
use crate::resample::{cubemap_to_erp, erp_downsample, erp_rotate, erp_to_cubemap, erp_to_perspective};
use crate::scene::camera::Pinhole;
use anyhow::Result;
use glam::{DMat3, DVec3};

/// Every case of this module, for the bench registry.
pub const BENCH: &[&dyn BenchCase] = &[
    &Case { kernels: &["erp_to_cubemap"], run: erp_to_cubemap },
    &Case { kernels: &["erp_to_perspective"], run: erp_to_perspective },
    &Case { kernels: &["cubemap_to_erp"], run: cubemap_to_erp },
    &Case { kernels: &["erp_downsample"], run: erp_downsample },
    &Case { kernels: &["erp_rotate"], run: erp_rotate },
];

/// `erp_to_cubemap`.
fn erp_to_cubemap(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let (w, h) = (b.w, b.h);
    let face = b.face;
    let erp = &b.erp;
    let mut out = Vec::new();
    let job = erp_to_cubemap::job(ctx, erp, face, false)?;
    let g = time_gpu(ctx, &job, o.gpu_reps)?;
    let c = time_cpu(o.cpu_reps, || erp_to_cubemap::cpu(erp, face, false).map(drop))?;
    let px = 6.0 * (face * face) as f64;
    out.push(result("erp_to_cubemap", format!("{w}x{h} rgba8 -> 6x{face}x{face}"), g, c, px, "Mpix/s", o));
    Ok(out)
}

/// `erp_to_perspective`.
fn erp_to_perspective(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let (w, h) = (b.w, b.h);
    let erp = &b.erp;
    let mut out = Vec::new();
    let cam = Pinhole::from_fov(1024 / k, 768 / k, 90f64.to_radians());
    let rot = DMat3::from_axis_angle(DVec3::new(0.2, 1.0, 0.1).normalize(), 2.5);
    let job = erp_to_perspective::job(ctx, erp, &cam, rot, false)?;
    let g = time_gpu(ctx, &job, o.gpu_reps)?;
    let c = time_cpu(o.cpu_reps, || erp_to_perspective::cpu(erp, &cam, rot, false).map(drop))?;
    let px = (cam.width * cam.height) as f64;
    out.push(result("erp_to_perspective", format!("{w}x{h} rgba8 -> {}x{} 90deg", cam.width, cam.height), g, c, px, "Mpix/s", o));
    Ok(out)
}

/// `cubemap_to_erp`.
fn cubemap_to_erp(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let (w, h) = (b.w, b.h);
    let face = b.face;
    let mut out = Vec::new();
    let faces = noise_rgba8(face, 6 * face, 2);
    let job = cubemap_to_erp::job(ctx, &faces, w, h, false)?;
    let g = time_gpu(ctx, &job, o.gpu_reps)?;
    let c = time_cpu(o.cpu_reps, || cubemap_to_erp::cpu(&faces, w, h, false).map(drop))?;
    out.push(result("cubemap_to_erp", format!("6x{face}x{face} rgba8 -> {w}x{h}"), g, c, (w * h) as f64, "Mpix/s", o));
    Ok(out)
}

/// `erp_downsample`.
fn erp_downsample(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let (w, h) = (b.w, b.h);
    let erp = &b.erp;
    let mut out = Vec::new();
    let job = erp_downsample::job(ctx, erp, false)?;
    let g = time_gpu(ctx, &job, o.gpu_reps)?;
    let c = time_cpu(o.cpu_reps, || erp_downsample::cpu(erp, false).map(drop))?;
    let (dw, dh) = erp_downsample::level_size(w, h);
    out.push(result("erp_downsample", format!("{w}x{h} rgba8 -> {dw}x{dh}"), g, c, (dw * dh) as f64, "Mpix/s", o));
    Ok(out)
}

/// `erp_rotate`: a two-degree tilt, as levelling turns a panorama.
fn erp_rotate(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let (w, h) = (b.w, b.h);
    let erp = &b.erp;
    let rot = DMat3::from_axis_angle(DVec3::new(1.0, 0.0, 0.3).normalize(), 2f64.to_radians());
    let job = erp_rotate::job(ctx, erp, rot, false)?;
    let g = time_gpu(ctx, &job, o.gpu_reps)?;
    let c = time_cpu(o.cpu_reps, || erp_rotate::cpu(erp, rot, false).map(drop))?;
    Ok(vec![result("erp_rotate", format!("{w}x{h} rgba8, 2deg"), g, c, (w * h) as f64, "Mpix/s", o)])
}
