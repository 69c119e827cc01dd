//! `wgsl/sift_describe.wgsl`: orientations and RootSIFT descriptors for the
//! keypoints of one octave level. Up to two orientations per keypoint, each
//! with a descriptor; or, for levelled panoramas, one upright descriptor
//! (`Orientation::Upright`). The CPU reference repeats the shader's
//! arithmetic, with the same portable atan2.

use super::detect::Keypoint;
use super::planes::{GpuPlanes, Planes};
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Workgroups};
use anyhow::Result;
use std::f32::consts::{PI, TAU};

pub const NO_ANGLE: f32 = -100.0;

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub width: u32,
        pub height: u32,
        pub count: u32,
        /// 1: every pixel of the descriptor window's bounding square, as the
        /// CPU reference visits them; 0: only each row's span that can fall in
        /// the turned window (the same sums, half the pixels).
        pub whole_window: u32,
        /// 1: [`Orientation::Upright`].
        pub upright: u32,
        pub _pad: [u32; 3],
    }
}

/// How a keypoint's descriptor is turned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Orientation {
    /// SIFT's: the peaks of the gradient-orientation histogram, up to two
    /// descriptors a keypoint; invariant to any turn of the image.
    Dominant,
    /// For a levelled panorama: one descriptor at angle 0 on the side
    /// faces, whose up is the world's. No invariance to pay for: no wrong
    /// orientations, one feature for a keypoint with two peaks, and
    /// descriptors that tell a patch from its turned copy. The floor and
    /// ceiling faces turn with the (unknown) yaw and keep `Dominant`'s.
    Upright,
}

pub struct SiftDescribe;

impl Kernel for SiftDescribe {
    const SPEC: KernelSpec = KernelSpec {
        name: "sift_describe",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::ReadWrite, Access::ReadWrite],
        workgroup: Some([64, 1, 1]),
        bindings: &["level", "keypoints", "angles", "descriptors"],
    };
    type Params = Params;
}

/// Per keypoint: two angles (`NO_ANGLE` for none) and two 128-byte descriptors.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Described {
    pub angles: Vec<f32>,
    pub descriptors: Vec<u8>,
}

pub fn describe_gpu(ctx: &GpuContext, level: &GpuPlanes, keypoints: &[Keypoint], orientation: Orientation) -> Result<Described> {
    describe_gpu_with(ctx, level, keypoints, orientation, false)
}

/// [`describe_gpu`], optionally over the window's whole bounding square
/// (`Params::whole_window`): tests check that the spans change nothing.
pub fn describe_gpu_with(
    ctx: &GpuContext,
    level: &GpuPlanes,
    keypoints: &[Keypoint],
    orientation: Orientation,
    whole_window: bool,
) -> Result<Described> {
    if keypoints.is_empty() {
        return Ok(Described::default());
    }
    let n = keypoints.len() as u64;
    let kb = gpu::buffer::upload_array(ctx, "keypoints", keypoints)?;
    let ab = gpu::buffer::storage_zeroed(ctx, "angles", n * 8)?;
    let db = gpu::buffer::storage_zeroed(ctx, "descriptors", n * 256)?;
    let p = Params {
        width: level.width,
        height: level.height,
        count: n as u32,
        whole_window: whole_window as u32,
        upright: (orientation == Orientation::Upright) as u32,
        _pad: [0; 3],
    };
    ctx.run::<SiftDescribe>(&p, &[&level.buf, &kb, &ab, &db], Workgroups::for_items(n, 64))?;
    Ok(Described {
        angles: bytemuck::pod_collect_to_vec(&gpu::readback(ctx, &ab, ab.size)?),
        descriptors: gpu::readback(ctx, &db, db.size)?,
    })
}

/// `atan2_accurate` of `wgsl/common/erp.wgsl`, in f32. The coefficients are
/// written as in the shader, digit for digit.
#[allow(clippy::excessive_precision)]
pub fn atan2_accurate(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let mx = ax.max(ay);
    let a = if mx == 0.0 { 0.0 } else { ax.min(ay) / mx };
    let z = a * a;
    let mut p = 0.0028662257f32;
    for c in [-0.0161657367, 0.0429096138, -0.0752896400, 0.1065626393, -0.1420889944, 0.1999355085, -0.3333314528] {
        p = p * z + c;
    }
    let mut r = (p * z + 1.0) * a;
    if ay > ax {
        r = std::f32::consts::FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = PI - r;
    }
    if y < 0.0 {
        -r
    } else {
        r
    }
}

struct Level<'a> {
    p: &'a Planes,
}

impl Level<'_> {
    fn inside(&self, x: i64, y: i64) -> bool {
        x >= 1 && y >= 1 && x + 1 < self.p.width as i64 && y + 1 < self.p.height as i64
    }
    fn grad(&self, l: u32, x: i64, y: i64) -> (f32, f32) {
        let at = |xx: i64, yy: i64| self.p.at(l, xx as u32, yy as u32);
        (at(x + 1, y) - at(x - 1, y), at(x, y + 1) - at(x, y - 1))
    }
}

fn describe_one(lv: &Level, k: &Keypoint, theta: f32) -> [u8; 128] {
    let mut d = [0.0f32; 128];
    let bin_w = 3.0 * k.sigma;
    let radius = (bin_w * std::f32::consts::SQRT_2 * 2.5).round() as i64;
    let (c, s) = (theta.cos(), theta.sin());
    let (cx, cy) = (k.x.round() as i64, k.y.round() as i64);
    for yy in cy - radius..=cy + radius {
        for xx in cx - radius..=cx + radius {
            if !lv.inside(xx, yy) {
                continue;
            }
            let (dx, dy) = (xx as f32 - k.x, yy as f32 - k.y);
            let rx = (c * dx + s * dy) / bin_w;
            let ry = (-s * dx + c * dy) / bin_w;
            let (bx, by) = (rx + 1.5, ry + 1.5);
            if bx <= -1.0 || bx >= 4.0 || by <= -1.0 || by >= 4.0 {
                continue;
            }
            let (gx, gy) = lv.grad(k.layer, xx, yy);
            let m = (gx * gx + gy * gy).sqrt() * (-(rx * rx + ry * ry) / 8.0).exp();
            let mut o = atan2_accurate(gy, gx) - theta;
            o -= TAU * (o / TAU).floor();
            let bo = o * (8.0 / TAU);
            let (x0, y0, o0) = (bx.floor(), by.floor(), bo.floor());
            let (fx, fy, fo) = (bx - x0, by - y0, bo - o0);
            for ix in 0..2 {
                let xi = x0 as i64 + ix;
                if !(0..=3).contains(&xi) {
                    continue;
                }
                let wx = if ix == 1 { fx } else { 1.0 - fx };
                for iy in 0..2 {
                    let yi = y0 as i64 + iy;
                    if !(0..=3).contains(&yi) {
                        continue;
                    }
                    let wy = if iy == 1 { fy } else { 1.0 - fy };
                    for io in 0..2 {
                        let oi = (o0 as i64 + io) % 8;
                        let wo = if io == 1 { fo } else { 1.0 - fo };
                        d[((yi * 4 + xi) * 8 + oi) as usize] += m * wx * wy * wo;
                    }
                }
            }
        }
    }
    let n2: f32 = d.iter().map(|v| v * v).sum();
    let inv = 1.0 / n2.sqrt().max(1e-12);
    let mut n2b = 0.0f32;
    for v in d.iter_mut() {
        *v = (*v * inv).min(0.2);
        n2b += *v * *v;
    }
    let inv2 = 1.0 / n2b.sqrt().max(1e-12);
    let mut l1 = 0.0f32;
    for v in d.iter_mut() {
        *v *= inv2;
        l1 += *v;
    }
    let inv1 = 1.0 / l1.max(1e-12);
    d.map(|v| ((v * inv1).sqrt() * 512.0 + 0.5).floor().min(255.0) as u8)
}

/// `upright_face` of the shader: a side face's keypoint under `Upright`.
fn upright_face(orientation: Orientation, k: &Keypoint) -> bool {
    orientation == Orientation::Upright && k.layer != 2 && k.layer != 3
}

/// CPU reference of `describe_gpu`.
pub fn describe_cpu(level: &Planes, keypoints: &[Keypoint], orientation: Orientation) -> Described {
    let lv = Level { p: level };
    let mut out = Described::default();
    for k in keypoints {
        if upright_face(orientation, k) {
            out.angles.extend([0.0, NO_ANGLE]);
            out.descriptors.extend(describe_one(&lv, k, 0.0));
            out.descriptors.extend([0u8; 128]);
            continue;
        }
        let mut hist = [0.0f32; 36];
        let sw = 1.5 * k.sigma;
        let radius = (3.0 * sw).round() as i64;
        let (cx, cy) = (k.x.round() as i64, k.y.round() as i64);
        for yy in cy - radius..=cy + radius {
            for xx in cx - radius..=cx + radius {
                if !lv.inside(xx, yy) {
                    continue;
                }
                let (dx, dy) = (xx as f32 - k.x, yy as f32 - k.y);
                let r2 = dx * dx + dy * dy;
                if r2 > (radius * radius) as f32 {
                    continue;
                }
                let (gx, gy) = lv.grad(k.layer, xx, yy);
                let m = (gx * gx + gy * gy).sqrt() * (-r2 / (2.0 * sw * sw)).exp();
                let o = atan2_accurate(gy, gx);
                let b = ((36.0 * (o + PI) / TAU).floor() as u32) % 36;
                hist[b as usize] += m;
            }
        }
        for _ in 0..2 {
            let h = hist;
            for b in 0..36 {
                hist[b] = 0.25 * h[(b + 35) % 36] + 0.5 * h[b] + 0.25 * h[(b + 1) % 36];
            }
        }
        let mut best = 0;
        for b in 1..36 {
            if hist[b] > hist[best] {
                best = b;
            }
        }
        let mut second = 36;
        for b in 0..36 {
            let (l, r) = (hist[(b + 35) % 36], hist[(b + 1) % 36]);
            if b != best && hist[b] > l && hist[b] > r && hist[b] >= 0.8 * hist[best] && (second == 36 || hist[b] > hist[second]) {
                second = b;
            }
        }
        for slot in 0..2 {
            let b = if slot == 0 { best } else { second };
            if b == 36 || hist[best] <= 0.0 {
                out.angles.push(NO_ANGLE);
                out.descriptors.extend([0u8; 128]);
                continue;
            }
            let (l, r, c) = (hist[(b + 35) % 36], hist[(b + 1) % 36], hist[b]);
            let denom = l - 2.0 * c + r;
            let off = if denom < 0.0 { (0.5 * (l - r) / denom).clamp(-0.5, 0.5) } else { 0.0 };
            let theta = TAU * (b as f32 + 0.5 + off) / 36.0 - PI;
            out.angles.push(theta);
            out.descriptors.extend(describe_one(&lv, k, theta));
        }
    }
    out
}
