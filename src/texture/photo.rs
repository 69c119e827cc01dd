//! The texture optimisation's photometric loss,
//! `w_l1 * L1 + w_ssim * (1 - SSIM)` (0.8 and 0.2 in IM360), over the pixels
//! of a view that see the mesh and are not masked, with its gradient to the
//! rendered colours: `wgsl/photo_compose.wgsl` (diffuse plus specular, and
//! the planes SSIM blurs), the SSIM passes of `ssim.rs`, and
//! `wgsl/photo_grad.wgsl`. `cpu` is the reference of the chain, stage by
//! stage in the shaders' f32; `loss_f64` is the loss itself in f64, for
//! finite differences.

use super::raster::Fragment;
use super::ssim::{self, at, packed_len, COEFS, STATS};
use crate::gpu::{self, Access, GpuBuffer, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use crate::raster::unpack_rgba8;
use anyhow::{bail, Result};

/// Planes per pixel written by `photo_compose`: five statistics' inputs per
/// channel, then the loss weight.
pub const PLANES: usize = 3 * STATS + 1;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossWeights {
    pub l1: f32,
    pub ssim: f32,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self { l1: 0.8, ssim: 0.2 }
    }
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct ComposeParams {
        pub n_pixels: u32,
        pub specular: u32,
        pub _pad: [u32; 2],
    }
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct GradParams {
        pub n_pixels: u32,
        pub l1_scale: f32,
        pub ssim_scale: f32,
        pub _pad: u32,
    }
}

pub struct PhotoCompose;
pub struct PhotoGrad;

impl Kernel for PhotoCompose {
    const SPEC: KernelSpec = KernelSpec {
        name: "photo_compose",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::Read, Access::Read, Access::ReadWrite],
        workgroup: None,
        bindings: &["frags", "target_px", "diffuse", "spec", "planes"],
    };
    type Params = ComposeParams;
}

impl Kernel for PhotoGrad {
    const SPEC: KernelSpec = KernelSpec {
        name: "photo_grad",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::Read, Access::ReadWrite, Access::ReadWrite],
        workgroup: None,
        bindings: &["planes", "ssim", "bcoef", "d_rgb", "loss"],
    };
    type Params = GradParams;
}

/// Whether a pixel counts: it sees the mesh and the target is not masked
/// (alpha under one half).
pub fn counts(frag: &Fragment, target: u32) -> bool {
    frag.hit() && unpack_rgba8(target)[3] >= 0.5
}

/// The pixels of a view that count.
pub fn count(frags: &[Fragment], target: &[u32]) -> usize {
    frags.iter().zip(target).filter(|(f, &t)| counts(f, t)).count()
}

/// `w_l1 / (3 count)` and `w_ssim / (3 count)`: each counted pixel's
/// channel's share of the loss (zero when nothing counts).
pub fn scales(w: &LossWeights, count: usize) -> (f32, f32) {
    if count == 0 {
        return (0.0, 0.0);
    }
    let k = 1.0 / (3.0 * count as f64);
    ((w.l1 as f64 * k) as f32, (w.ssim as f64 * k) as f32)
}

/// CPU reference of `photo_compose`: `PLANES` planes of `n` values, packed
/// as `ssim::at`.
pub fn cpu_compose(frags: &[Fragment], target: &[u32], diffuse: &[f32], spec: Option<&[f32]>) -> Result<Vec<f32>> {
    let n = frags.len();
    check_inputs(n, target, diffuse, spec)?;
    let mut planes = vec![0f32; packed_len(PLANES, n)];
    for i in 0..n {
        let t = unpack_rgba8(target[i]);
        let valid = counts(&frags[i], target[i]);
        for c in 0..3 {
            let y = t[c];
            let x = if valid { diffuse[3 * i + c] + spec.map_or(0.0, |s| s[3 * i + c]) } else { y };
            for (j, v) in [x, y, x * x, y * y, x * y].into_iter().enumerate() {
                planes[at(STATS * c + j, i, n)] = v;
            }
        }
        planes[at(3 * STATS, i, n)] = if valid { 1.0 } else { 0.0 };
    }
    Ok(planes)
}

fn check_inputs(n: usize, target: &[u32], diffuse: &[f32], spec: Option<&[f32]>) -> Result<()> {
    if target.len() != n || diffuse.len() != 3 * n || spec.is_some_and(|s| s.len() != 3 * n) {
        bail!(
            "photo loss: {n} fragments with {} target pixels, {} diffuse and {} specular values (3 per pixel)",
            target.len(),
            diffuse.len(),
            spec.map_or(0, |s| s.len())
        );
    }
    Ok(())
}

/// CPU reference of `photo_grad`: (d loss / d colour, loss per pixel).
pub fn cpu_grad(planes: &[f32], ssim_map: &[f32], bcoef: &[f32], n: usize, l1_scale: f32, ssim_scale: f32) -> (Vec<f32>, Vec<f32>) {
    let (mut d, mut loss) = (vec![0f32; 3 * n], vec![0f32; n]);
    for i in 0..n {
        let w = planes[at(3 * STATS, i, n)];
        let mut l = 0f32;
        for c in 0..3 {
            let (x, y) = (planes[at(STATS * c, i, n)], planes[at(STATS * c + 1, i, n)]);
            let b = |j: usize| bcoef[at(COEFS * c + j, i, n)];
            let sign = if x > y {
                1.0
            } else if x < y {
                -1.0
            } else {
                0.0
            };
            let g = l1_scale * sign + b(0) + 2.0 * x * b(1) + y * b(2);
            d[3 * i + c] = w * g;
            l += l1_scale * (x - y).abs() + ssim_scale * (1.0 - ssim_map[c * n + i]);
        }
        loss[i] = w * l;
    }
    (d, loss)
}

/// The loss and its colour gradient.
pub struct PhotoResult {
    pub loss: f64,
    pub d_rgb: Vec<f32>,
}

/// The view's pixel count, checked against its fragments.
fn view_pixels(width: u32, height: u32, frags: &[Fragment]) -> Result<usize> {
    let n = width as usize * height as usize;
    if frags.len() != n {
        bail!("photo loss: {} fragments for a {width}x{height} view", frags.len());
    }
    Ok(n)
}

/// CPU reference of the whole chain for one `width x height` view.
pub fn cpu(
    width: u32,
    height: u32,
    frags: &[Fragment],
    target: &[u32],
    diffuse: &[f32],
    spec: Option<&[f32]>,
    w: &LossWeights,
) -> Result<PhotoResult> {
    let n = view_pixels(width, height, frags)?;
    let planes = cpu_compose(frags, target, diffuse, spec)?;
    let (l1s, ss) = scales(w, count(frags, target));
    // The weight plane rides along in the statistics' last vec4, unused.
    let (sg, cg) = (PLANES.div_ceil(4) as u32, (3 * COEFS).div_ceil(4) as u32);
    let stats = ssim::cpu_blur(&ssim::cpu_blur(&planes, width, height, sg, 0)?, width, height, sg, 1)?;
    let (map, coef) = ssim::cpu_map(&stats, &planes, n, -ss)?;
    let bcoef = ssim::cpu_blur(&ssim::cpu_blur(&coef, width, height, cg, 0)?, width, height, cg, 1)?;
    let (d_rgb, loss) = cpu_grad(&planes, &map, &bcoef, n, l1s, ss);
    Ok(PhotoResult { loss: loss.iter().map(|&v| v as f64).sum(), d_rgb })
}

/// The loss of rendered colours `x` (three per pixel) against `target` in
/// f64, where `valid` marks the pixels that count; SSIM by the same
/// zero-padded window, computed directly rather than through the shaders'
/// stages. For finite differences.
pub fn loss_f64(width: u32, height: u32, x: &[f64], target: &[u32], valid: &[bool], w: &LossWeights) -> f64 {
    let (wd, ht) = (width as i64, height as i64);
    let n = (wd * ht) as usize;
    let g = ssim::weights().map(|v| v as f64);
    let r = ssim::RADIUS as i64;
    let cnt = valid.iter().filter(|&&v| v).count();
    if cnt == 0 {
        return 0.0;
    }
    let k = 1.0 / (3.0 * cnt as f64);
    let mut loss = 0.0;
    for c in 0..3 {
        let y: Vec<f64> = target.iter().map(|&t| unpack_rgba8(t)[c] as f64).collect();
        let xv: Vec<f64> = (0..n).map(|i| if valid[i] { x[3 * i + c] } else { y[i] }).collect();
        for q in 0..n {
            if !valid[q] {
                continue;
            }
            let (qx, qy) = (q as i64 % wd, q as i64 / wd);
            let mut m = [0f64; 5];
            for dy in -r..=r {
                for dx in -r..=r {
                    let (px, py) = (qx + dx, qy + dy);
                    if !(0..wd).contains(&px) || !(0..ht).contains(&py) {
                        continue;
                    }
                    let p = (py * wd + px) as usize;
                    let gw = g[(dx + r) as usize] * g[(dy + r) as usize];
                    let (a, b) = (xv[p], y[p]);
                    for (mj, v) in m.iter_mut().zip([a, b, a * a, b * b, a * b]) {
                        *mj += gw * v;
                    }
                }
            }
            let (c1, c2) = (ssim::C1 as f64, ssim::C2 as f64);
            let (sxx, syy, sxy) = (m[2] - m[0] * m[0], m[3] - m[1] * m[1], m[4] - m[0] * m[1]);
            let s = (2.0 * m[0] * m[1] + c1) * (2.0 * sxy + c2) / ((m[0] * m[0] + m[1] * m[1] + c1) * (sxx + syy + c2));
            loss += k * (w.l1 as f64 * (xv[q] - y[q]).abs() + w.ssim as f64 * (1.0 - s));
        }
    }
    loss
}

/// The loss's working buffers for one view size, reused every iteration.
pub struct GpuPhotoLoss {
    pub width: u32,
    pub height: u32,
    planes: GpuBuffer,
    tmp: GpuBuffer,
    stats: GpuBuffer,
    ssim: GpuBuffer,
    coef: GpuBuffer,
    /// The loss per pixel: its sum is the view's loss.
    pub loss: GpuBuffer,
}

impl GpuPhotoLoss {
    pub fn new(ctx: &GpuContext, width: u32, height: u32) -> Result<Self> {
        let n = width as u64 * height as u64;
        if n == 0 {
            bail!("photo loss: a {width}x{height} view has no pixels");
        }
        let z = |label: &str, planes: usize| gpu::buffer::storage_zeroed(ctx, label, packed_len(planes, n as usize) as u64 * 4);
        let plain = |label: &str, planes: u64| gpu::buffer::storage_zeroed(ctx, label, planes * n * 4);
        Ok(Self {
            width,
            height,
            planes: z("photo planes", PLANES)?,
            tmp: z("photo blur tmp", PLANES)?,
            stats: z("photo stats", PLANES)?,
            ssim: plain("photo ssim", 3)?,
            coef: z("photo coef", 3 * COEFS)?,
            loss: plain("photo loss", 1)?,
        })
    }

    /// Record the loss of the view whose fragments and target are given,
    /// rendered as `diffuse` (+ `spec` when `Some`), writing the colour
    /// gradient into `d_rgb` (three per pixel) and the loss per pixel into
    /// `self.loss`. `count` is the view's counted pixels (`count`).
    #[allow(clippy::too_many_arguments)]
    pub fn encode(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        frags: &wgpu::Buffer,
        target: &wgpu::Buffer,
        diffuse: &wgpu::Buffer,
        spec: Option<&wgpu::Buffer>,
        count: usize,
        w: &LossWeights,
        d_rgb: &wgpu::Buffer,
        mut prof: Option<&mut Profiler>,
    ) -> Result<()> {
        let n = self.width * self.height;
        let g = Workgroups::for_items(n as u64, 64);
        let cp = ComposeParams { n_pixels: n, specular: spec.is_some() as u32, _pad: [0; 2] };
        // Unused when there is no specular term; any buffer of the right kind binds.
        let sp = spec.unwrap_or(diffuse);
        ctx.dispatch::<PhotoCompose>(enc, &cp, &[frags, target, diffuse, sp, &self.planes], g, prof.as_deref_mut())?;
        let (wd, ht) = (self.width, self.height);
        // vec4 groups: the statistics' last carries the weight plane along, unused.
        let (st, co) = (PLANES.div_ceil(4) as u32, (3 * COEFS).div_ceil(4) as u32);
        ssim::encode_blur(ctx, enc, wd, ht, st, 0, &self.planes, &self.tmp, prof.as_deref_mut())?;
        ssim::encode_blur(ctx, enc, wd, ht, st, 1, &self.tmp, &self.stats, prof.as_deref_mut())?;
        let (l1s, ss) = scales(w, count);
        ssim::encode_map(ctx, enc, n, -ss, &self.stats, &self.planes, &self.ssim, &self.coef, prof.as_deref_mut())?;
        ssim::encode_blur(ctx, enc, wd, ht, co, 0, &self.coef, &self.tmp, prof.as_deref_mut())?;
        ssim::encode_blur(ctx, enc, wd, ht, co, 1, &self.tmp, &self.stats, prof.as_deref_mut())?;
        let gp = GradParams { n_pixels: n, l1_scale: l1s, ssim_scale: ss, _pad: 0 };
        ctx.dispatch::<PhotoGrad>(enc, &gp, &[&self.planes, &self.ssim, &self.stats, d_rgb, &self.loss], g, prof)?;
        Ok(())
    }

    /// The planes of the last encoded view (`photo_compose`'s layout).
    pub fn planes(&self) -> &wgpu::Buffer {
        &self.planes
    }

    /// The last encoded view's loss (reads the per-pixel losses back).
    pub fn read_loss(&self, ctx: &GpuContext) -> Result<f64> {
        Ok(gpu::buffer::readback_array::<f32>(ctx, &self.loss)?.iter().map(|&v| v as f64).sum())
    }
}

/// The chain on the GPU with upload and readback.
#[allow(clippy::too_many_arguments)]
pub fn gpu(
    ctx: &GpuContext,
    width: u32,
    height: u32,
    frags: &[Fragment],
    target: &[u32],
    diffuse: &[f32],
    spec: Option<&[f32]>,
    w: &LossWeights,
) -> Result<PhotoResult> {
    let n = view_pixels(width, height, frags)?;
    check_inputs(n, target, diffuse, spec)?;
    let loss = GpuPhotoLoss::new(ctx, width, height)?;
    let fb = gpu::buffer::upload_array(ctx, "photo fragments", frags)?;
    let tb = gpu::buffer::upload_array(ctx, "photo target", target)?;
    let db = gpu::buffer::upload_array(ctx, "photo diffuse", diffuse)?;
    let sb = spec.map(|s| gpu::buffer::upload_array(ctx, "photo specular", s)).transpose()?;
    let d = gpu::buffer::storage_zeroed(ctx, "photo d_rgb", 3 * n as u64 * 4)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    loss.encode(ctx, &mut enc, &fb, &tb, &db, sb.as_deref(), count(frags, target), w, &d, None)?;
    ctx.submit_checked("photo loss", enc)?;
    Ok(PhotoResult { loss: loss.read_loss(ctx)?, d_rgb: gpu::buffer::readback_array(ctx, &d)? })
}
