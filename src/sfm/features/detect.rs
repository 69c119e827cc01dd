//! `wgsl/dog_extrema.wgsl`: DoG extrema at one level of one octave, with
//! one sub-pixel refinement step and contrast and edge tests. The CPU
//! reference repeats the shader's arithmetic; the GPU appends in arbitrary
//! order, so both outputs are sorted (`sort_keypoints`) before use. On the
//! GPU it is two dispatches: `DogCandidates` lists the pixels that pass the
//! contrast prefilter, and `DogExtrema` tests and refines those.

use super::planes::{GpuPlanes, Planes};
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Workgroups};
use anyhow::{bail, Result};

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub width: u32,
        pub height: u32,
        pub layers: u32,
        pub octave: u32,
        pub level: u32,
        pub scales: u32,
        pub border: u32,
        pub max_keypoints: u32,
        pub sigma0: f32,
        pub contrast: f32,
        pub edge: f32,
        /// `DogCandidates`: runs of `CANDIDATE_RUN` pixels per row inside the border.
        pub runs: u32,
        /// `DogExtrema`: how many pixels `DogCandidates` listed.
        pub candidates: u32,
        pub _pad: [u32; 3],
    }
}

/// Pixels per `DogCandidates` invocation (`RUN` in the shader).
pub const CANDIDATE_RUN: u32 = 32;

/// `Keypoint` in the shader: position in octave pixels (pixel centres at
/// integers), absolute scale in octave pixels, DoG response, face, octave, level.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Keypoint {
    pub x: f32,
    pub y: f32,
    pub sigma: f32,
    pub response: f32,
    pub layer: u32,
    pub octave: u32,
    pub level: u32,
    pub _pad: u32,
}

/// A keypoint's (blurred) validity must reach this, as in the shader.
pub const VALID_MIN: f32 = 0.999;

/// Four Gaussian levels and the validity mask, then the keypoints, the two
/// counters (keypoints, candidates) and the candidates' pixel indices.
const STORAGE: &[Access] =
    &[Access::Read, Access::Read, Access::Read, Access::Read, Access::Read, Access::ReadWrite, Access::ReadWrite, Access::ReadWrite];

/// Pixels that pass the contrast and validity prefilter, one per pixel.
pub struct DogCandidates;

impl Kernel for DogCandidates {
    const SPEC: KernelSpec = KernelSpec {
        name: "dog_extrema",
        entry: "candidates",
        storage: STORAGE,
        workgroup: Some([64, 1, 1]),
        bindings: &["g0", "g1", "g2", "g3", "valid", "keypoints", "counter", "cand"],
    };
    type Params = Params;
}

/// The extremum test and refinement, one per candidate.
pub struct DogExtrema;

impl Kernel for DogExtrema {
    // The same shader and bindings, its other entry point.
    const SPEC: KernelSpec = KernelSpec { entry: "main", ..DogCandidates::SPEC };
    type Params = Params;
}

#[derive(Clone, Copy, Debug)]
pub struct DetectOptions {
    pub scales: u32,
    pub sigma0: f32,
    /// DoG contrast threshold (on [0, 1] intensities).
    pub contrast: f32,
    /// Edge threshold r: reject tr^2/det >= (r+1)^2/r.
    pub edge: f32,
    pub border: u32,
    pub max_keypoints: u32,
}

impl Default for DetectOptions {
    fn default() -> Self {
        // Well below OpenCV's 0.04/3: indoor walls are faint. On `apartment`
        // 0.004 gives 1128 epipolar-consistent sparse matches over the
        // protocol pairs where 0.008 gave 801.
        Self { scales: 3, sigma0: 1.6, contrast: 0.004, edge: 10.0, border: 5, max_keypoints: 1 << 16 }
    }
}

pub fn sort_keypoints(k: &mut [Keypoint]) {
    k.sort_by(|a, b| (a.layer, a.octave, a.level).cmp(&(b.layer, b.octave, b.level)).then(a.y.total_cmp(&b.y)).then(a.x.total_cmp(&b.x)));
}

/// The parameters of both dispatches; `None` when no pixel lies inside the border.
pub fn params(w: u32, h: u32, layers: u32, octave: u32, level: u32, o: &DetectOptions) -> Option<Params> {
    let border = o.border.max(1);
    if w <= 2 * border || h <= 2 * border || layers == 0 {
        return None;
    }
    Some(Params {
        width: w,
        height: h,
        layers,
        octave,
        level,
        scales: o.scales,
        border,
        max_keypoints: o.max_keypoints,
        sigma0: o.sigma0,
        contrast: o.contrast,
        edge: o.edge,
        runs: (w - 2 * border).div_ceil(CANDIDATE_RUN),
        candidates: 0,
        _pad: [0; 3],
    })
}

/// `DogCandidates`' workgroups: one invocation per run.
pub fn candidate_groups(p: &Params) -> Workgroups {
    Workgroups::for_items(p.runs as u64 * (p.height - 2 * p.border) as u64 * p.layers as u64, 64)
}

/// Extrema of DoG `level` from Gaussian levels `g[level-1 ..= level+2]` (four planes).
pub fn detect_gpu(
    ctx: &GpuContext,
    g: [&GpuPlanes; 4],
    valid: &GpuPlanes,
    octave: u32,
    level: u32,
    o: &DetectOptions,
) -> Result<Vec<Keypoint>> {
    let (w, h, l) = (g[0].width, g[0].height, g[0].layers);
    if g.iter().any(|p| (p.width, p.height, p.layers) != (w, h, l)) || (valid.width, valid.height, valid.layers) != (w, h, l) {
        bail!("dog_extrema: levels and mask must have one size");
    }
    let out = gpu::buffer::storage_zeroed(ctx, "keypoints", o.max_keypoints as u64 * 32)?;
    let counter = gpu::buffer::storage_zeroed(ctx, "keypoint counts", 8)?;
    let cand = gpu::buffer::storage_zeroed(ctx, "keypoint candidates", w as u64 * h as u64 * l as u64 * 4)?;
    let bufs = [&g[0].buf, &g[1].buf, &g[2].buf, &g[3].buf, &valid.buf, &out, &counter, &cand];
    let Some(mut p) = params(w, h, l, octave, level, o) else { return Ok(vec![]) };
    ctx.run::<DogCandidates>(&p, &bufs.map(|b| &**b), candidate_groups(&p))?;
    p.candidates = gpu::readback_words(ctx, &counter)?[1];
    if p.candidates == 0 {
        return Ok(vec![]);
    }
    ctx.run::<DogExtrema>(&p, &bufs.map(|b| &**b), Workgroups::for_items(p.candidates as u64, 64))?;
    let n = (gpu::readback_words(ctx, &counter)?[0]).min(o.max_keypoints);
    if n == 0 {
        return Ok(vec![]);
    }
    let mut k: Vec<Keypoint> = bytemuck::pod_collect_to_vec(&gpu::readback(ctx, &out, n as u64 * 32)?);
    sort_keypoints(&mut k);
    Ok(k)
}

/// CPU reference of `detect_gpu`.
pub fn detect_cpu(g: [&Planes; 4], valid: &Planes, octave: u32, level: u32, o: &DetectOptions) -> Vec<Keypoint> {
    let (w, h) = (g[0].width as usize, g[0].height as usize);
    let b = o.border.max(1) as usize;
    let dog = |s: usize, i: usize| g[s + 1].data[i] - g[s].data[i];
    let mut out = vec![];
    for layer in 0..g[0].layers as usize {
        for y in b..h.saturating_sub(b) {
            for x in b..w.saturating_sub(b) {
                let i = (layer * h + y) * w + x;
                let v = dog(1, i);
                if v.abs() < 0.5 * o.contrast || valid.data[i] < VALID_MIN {
                    continue;
                }
                let (mut is_max, mut is_min) = (true, true);
                for s in 0..3 {
                    for dy in -1i64..=1 {
                        for dx in -1i64..=1 {
                            if s == 1 && dx == 0 && dy == 0 {
                                continue;
                            }
                            let n = dog(s, (i as i64 + dy * w as i64 + dx) as usize);
                            is_max = is_max && v > n;
                            is_min = is_min && v < n;
                        }
                    }
                }
                if !(is_max || is_min) {
                    continue;
                }
                let dx = 0.5 * (dog(1, i + 1) - dog(1, i - 1));
                let dy = 0.5 * (dog(1, i + w) - dog(1, i - w));
                let ds = 0.5 * (dog(2, i) - dog(0, i));
                let dxx = dog(1, i + 1) + dog(1, i - 1) - 2.0 * v;
                let dyy = dog(1, i + w) + dog(1, i - w) - 2.0 * v;
                let dss = dog(2, i) + dog(0, i) - 2.0 * v;
                let dxy = 0.25 * (dog(1, i + w + 1) - dog(1, i + w - 1) - dog(1, i - w + 1) + dog(1, i - w - 1));
                let dxs = 0.25 * (dog(2, i + 1) - dog(2, i - 1) - dog(0, i + 1) + dog(0, i - 1));
                let dys = 0.25 * (dog(2, i + w) - dog(2, i - w) - dog(0, i + w) + dog(0, i - w));
                let det = dxx * (dyy * dss - dys * dys) - dxy * (dxy * dss - dys * dxs) + dxs * (dxy * dys - dyy * dxs);
                if det.abs() < 1e-12 {
                    continue;
                }
                let ox = -(dx * (dyy * dss - dys * dys) - dxy * (dy * dss - dys * ds) + dxs * (dy * dys - dyy * ds)) / det;
                let oy = -(dxx * (dy * dss - dys * ds) - dx * (dxy * dss - dys * dxs) + dxs * (dxy * ds - dy * dxs)) / det;
                let os = -(dxx * (dyy * ds - dy * dys) - dxy * (dxy * ds - dy * dxs) + dx * (dxy * dys - dyy * dxs)) / det;
                if ox.abs() > 0.6 || oy.abs() > 0.6 || os.abs() > 0.6 {
                    continue;
                }
                let response = v + 0.5 * (dx * ox + dy * oy + ds * os);
                if response.abs() < o.contrast {
                    continue;
                }
                let tr = dxx + dyy;
                let det2 = dxx * dyy - dxy * dxy;
                let e = o.edge;
                if det2 <= 0.0 || tr * tr * e >= (e + 1.0) * (e + 1.0) * det2 {
                    continue;
                }
                let sigma = o.sigma0 * ((level as f32 + os) / o.scales as f32).exp2();
                out.push(Keypoint { x: x as f32 + ox, y: y as f32 + oy, sigma, response, layer: layer as u32, octave, level, _pad: 0 });
            }
        }
    }
    sort_keypoints(&mut out);
    out
}

/// Blur increments from level i-1 to level i of an octave whose level 0 is at `sigma0`.
pub fn level_increments(o: &DetectOptions) -> Vec<f32> {
    let s = |i: u32| o.sigma0 * (i as f32 / o.scales as f32).exp2();
    (1..o.scales + 3).map(|i| (s(i).powi(2) - s(i - 1).powi(2)).sqrt()).collect()
}

/// The `scales + 3` Gaussian levels of one octave from its level 0.
pub fn octave_cpu(level0: Planes, o: &DetectOptions) -> Result<Vec<Planes>> {
    let mut levels = vec![level0];
    for inc in level_increments(o) {
        let next = super::planes::blur_cpu(levels.last().unwrap(), inc)?;
        levels.push(next);
    }
    Ok(levels)
}

pub fn octave_gpu(ctx: &GpuContext, level0: GpuPlanes, o: &DetectOptions) -> Result<Vec<GpuPlanes>> {
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let tmp = GpuPlanes::zeroed(ctx, level0.width, level0.height, level0.layers)?;
    let mut levels = vec![level0];
    for inc in level_increments(o) {
        let next = super::planes::blur_gpu_via(ctx, &mut enc, levels.last().unwrap(), &tmp, inc)?;
        levels.push(next);
    }
    ctx.submit_checked("octave", enc)?;
    Ok(levels)
}
