//! The neural SDF and its training loop: hash encoding (`hash_grid`) into
//! a small SDF network (`mlp`) giving an SDF correction and geometry
//! features per point, on top of an analytic sphere prior the field starts
//! from, and a colour network on the view direction and those features;
//! volume rendering with VolSDF density (`render`); colour L1 and an
//! eikonal term on finite-difference normals; Adam (`adam`). Everything per point or per
//! ray runs in WGSL; the host draws rays and samples, and turns the few
//! per-ray numbers read back into loss gradients.
//!
//! Glue kernels here, with CPU twins: `wgsl/colour_inputs.wgsl` (the colour
//! network's inputs from the SDF network's outputs), `wgsl/sdf_pack.wgsl`
//! (both networks' outputs to render samples), `wgsl/sdf_unpack.wgsl` (the
//! colour gradients back) and `wgsl/colour_inputs_backward.wgsl` (the SDF
//! and feature gradients back to the SDF network).
//!
//! Losses on priors: depth L1, the scale-and-shift-invariant depth term
//! per patch (`depth_loss`), and |SDF| and normal terms at the prior's
//! surface point. The rays come from `views`.
//!
//! Still to come (issue 6): a learned beta; the colour network could also
//! take the SDF's normal, as IDR's does.

use super::hash_grid::{self, Bounds, GpuHashGrid, HashGridConfig};
use super::occupancy::{self, Occupancy, OccupancyOptions};
use super::pose_refine::{PoseCorrections, PoseRefineOptions};
use super::render::{GpuRays, RayOut, Sample};
use crate::gpu::{buffer, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use crate::nn::adam::{AdamOptions, GpuAdam};
use crate::nn::mlp::{self, Activation, GpuBatch, MlpConfig};
use anyhow::{bail, Result};
use glam::Vec3;
use rand::{Rng, SeedableRng};

/// The shape the field starts from, added to the network's SDF: a box of
/// half extents `half` about `centre` with its corners rounded by
/// `radius`, times `sign`. `half` zero is a sphere of `radius`; sign +1 for
/// an object seen from outside, -1 for a home seen from inside (free space
/// inside the box the views see, solid at its faces).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prior {
    pub centre: Vec3,
    pub half: Vec3,
    pub radius: f32,
    pub sign: f32,
}

impl Prior {
    pub fn sphere(centre: Vec3, radius: f32, sign: f32) -> Self {
        Self { centre, half: Vec3::ZERO, radius, sign }
    }

    pub fn sdf(&self, x: Vec3) -> f32 {
        let q = (x - self.centre).abs() - self.half;
        self.sign * (q.max(Vec3::ZERO).length() + q.max_element().min(0.0) - self.radius)
    }
}

#[derive(Clone, Debug)]
pub struct FieldConfig {
    pub hash: HashGridConfig,
    /// Hidden width of the SDF network and of the colour network.
    pub hidden: usize,
    pub colour_hidden: usize,
    pub prior: Prior,
    pub seed: u64,
}

/// Outputs per point of the SDF network: the SDF correction, then the
/// geometry features the colour network reads.
pub const SDF_OUTPUTS: usize = 16;
/// Inputs per sample of the colour network: the unit view direction, then
/// the geometry features.
pub const COLOUR_INPUTS: usize = 3 + SDF_OUTPUTS - 1;

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct PackParams {
        pub n: u32,
        pub prior_sign: f32,
        pub prior_radius: f32,
        pub sdf_outputs: u32,
        pub prior_centre: [f32; 3],
        pub _pad1: u32,
        pub prior_half: [f32; 3],
        pub _pad2: u32,
    }
}

crate::uniform! {
    /// Parameters of the glue kernels that only need a count (and the SDF
    /// network's output stride).
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct GlueParams {
        pub n: u32,
        pub sdf_outputs: u32,
        pub _pad: [u32; 2],
    }
}

impl GlueParams {
    pub fn new(n: usize) -> Self {
        Self { n: n as u32, sdf_outputs: SDF_OUTPUTS as u32, _pad: [0; 2] }
    }
}

pub struct SdfPack;
pub struct SdfUnpack;
pub struct ColourInputs;
pub struct ColourInputsBackward;

impl PackParams {
    pub fn new(prior: &Prior, n: usize) -> Self {
        Self {
            n: n as u32,
            prior_sign: prior.sign,
            prior_radius: prior.radius,
            sdf_outputs: SDF_OUTPUTS as u32,
            prior_centre: prior.centre.to_array(),
            _pad1: 0,
            prior_half: prior.half.to_array(),
            _pad2: 0,
        }
    }
}

const GLUE: &[Access] = &[Access::Read, Access::Read, Access::ReadWrite];

impl Kernel for SdfPack {
    const SPEC: KernelSpec = KernelSpec {
        name: "sdf_pack",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::Read, Access::ReadWrite],
        workgroup: None,
        bindings: &["positions", "outputs", "colour", "samples"],
    };
    type Params = PackParams;
}

impl Kernel for SdfUnpack {
    const SPEC: KernelSpec =
        KernelSpec { name: "sdf_unpack", entry: "main", storage: GLUE, workgroup: None, bindings: &["colour", "d_samples", "d_colour"] };
    type Params = GlueParams;
}

impl Kernel for ColourInputs {
    const SPEC: KernelSpec =
        KernelSpec { name: "colour_inputs", entry: "main", storage: GLUE, workgroup: None, bindings: &["dirs", "outputs", "inputs"] };
    type Params = GlueParams;
}

impl Kernel for ColourInputsBackward {
    const SPEC: KernelSpec = KernelSpec {
        name: "colour_inputs_backward",
        entry: "main",
        storage: GLUE,
        workgroup: None,
        bindings: &["d_samples", "d_inputs", "d_outputs"],
    };
    type Params = GlueParams;
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// CPU twin of `sdf_pack`: (sdf, rgb) of one sample from the SDF network's
/// first output and the colour network's raw outputs.
pub fn pack_cpu(prior: &Prior, x: Vec3, sdf_out: f32, colour: [f32; 3]) -> (f32, [f32; 3]) {
    (sdf_out + prior.sdf(x), colour.map(sigmoid))
}

/// CPU twin of `sdf_unpack`: the colour network's output gradient from a
/// sample's (d colour, d sdf).
pub fn unpack_cpu(colour: [f32; 3], d: [f32; 4]) -> [f32; 3] {
    std::array::from_fn(|k| {
        let s = sigmoid(colour[k]);
        d[k] * s * (1.0 - s)
    })
}

/// CPU twin of `colour_inputs`: one sample's colour-network inputs from its
/// view direction and the SDF network's outputs.
pub fn colour_inputs_cpu(dir: Vec3, sdf_outputs: &[f32]) -> Vec<f32> {
    dir.to_array().into_iter().chain(sdf_outputs[1..].iter().copied()).collect()
}

/// CPU twin of `colour_inputs_backward`: one sample's SDF-network output
/// gradient from its d sdf and the colour network's input gradient.
pub fn colour_inputs_backward_cpu(d_sdf: f32, d_colour_inputs: &[f32]) -> Vec<f32> {
    std::iter::once(d_sdf).chain(d_colour_inputs[3..].iter().copied()).collect()
}

fn glue_groups<K: Kernel>(ctx: &GpuContext, n: usize) -> Result<Workgroups> {
    Ok(Workgroups::for_items(n as u64, ctx.pipeline::<K>()?.group_size()))
}

fn check_lengths(what: &str, n: usize, got: &[(usize, usize, &str)]) -> Result<()> {
    for &(len, per, name) in got {
        if len != n * per {
            bail!("{what}: {len} {name} values for {n} points of {per}");
        }
    }
    Ok(())
}

/// `sdf_pack` on its own (upload, run, readback): per sample (sdf, rgb).
/// `sdf_outputs` holds `SDF_OUTPUTS` values per sample, `colour` three.
pub fn pack_gpu(ctx: &GpuContext, prior: &Prior, positions: &[Vec3], sdf_outputs: &[f32], colour: &[f32]) -> Result<Vec<(f32, [f32; 3])>> {
    let n = positions.len();
    check_lengths("sdf_pack", n, &[(sdf_outputs.len(), SDF_OUTPUTS, "SDF-network"), (colour.len(), 3, "colour")])?;
    let pos = hash_grid::upload_positions(ctx, positions)?;
    let out = buffer::upload_array(ctx, "pack sdf outputs", sdf_outputs)?;
    let col = buffer::upload_array(ctx, "pack colour", colour)?;
    let samples = buffer::storage_zeroed(ctx, "pack samples", (n * 32) as u64)?;
    ctx.run::<SdfPack>(&PackParams::new(prior, n), &[&pos, &out, &col, &samples], glue_groups::<SdfPack>(ctx, n)?)?;
    let s: Vec<Sample> = buffer::readback_array(ctx, &samples)?;
    Ok(s.iter().map(|s| (s.sdf, [s.color[0], s.color[1], s.color[2]])).collect())
}

/// Runs one of the three-binding glue kernels on `a` and `b` (each `n`
/// items of `per_a` and `per_b`), giving `n * per_out` values.
fn glue_gpu<K: Kernel<Params = GlueParams>>(ctx: &GpuContext, n: usize, a: &[f32], b: &[f32], per_out: usize) -> Result<Vec<f32>> {
    let a = buffer::upload_array(ctx, "glue a", a)?;
    let b = buffer::upload_array(ctx, "glue b", b)?;
    let out = buffer::storage_zeroed(ctx, "glue out", (n * per_out * 4) as u64)?;
    ctx.run::<K>(&GlueParams::new(n), &[&a, &b, &out], glue_groups::<K>(ctx, n)?)?;
    Ok(buffer::readback_array(ctx, &out)?)
}

/// `sdf_unpack` on its own: the colour network's output gradients (three
/// per sample) from its raw outputs and the samples' (d colour, d sdf).
pub fn unpack_gpu(ctx: &GpuContext, colour: &[f32], d_samples: &[[f32; 4]]) -> Result<Vec<f32>> {
    let n = d_samples.len();
    check_lengths("sdf_unpack", n, &[(colour.len(), 3, "colour")])?;
    glue_gpu::<SdfUnpack>(ctx, n, colour, bytemuck::cast_slice(d_samples), 3)
}

/// `colour_inputs` on its own: `COLOUR_INPUTS` values per sample.
pub fn colour_inputs_gpu(ctx: &GpuContext, dirs: &[Vec3], sdf_outputs: &[f32]) -> Result<Vec<f32>> {
    let n = dirs.len();
    check_lengths("colour_inputs", n, &[(sdf_outputs.len(), SDF_OUTPUTS, "SDF-network")])?;
    let d: Vec<f32> = dirs.iter().flat_map(|v| v.to_array()).collect();
    glue_gpu::<ColourInputs>(ctx, n, &d, sdf_outputs, COLOUR_INPUTS)
}

/// `colour_inputs_backward` on its own: `SDF_OUTPUTS` gradients per sample.
pub fn colour_inputs_backward_gpu(ctx: &GpuContext, d_samples: &[[f32; 4]], d_colour_inputs: &[f32]) -> Result<Vec<f32>> {
    let n = d_samples.len();
    check_lengths("colour_inputs_backward", n, &[(d_colour_inputs.len(), COLOUR_INPUTS, "colour-input gradient")])?;
    glue_gpu::<ColourInputsBackward>(ctx, n, bytemuck::cast_slice(d_samples), d_colour_inputs, SDF_OUTPUTS)
}

/// A synthetic object for checking the training loop: a sphere of radius
/// 0.3 at the origin, coloured by position, seen by `views` pinhole cameras
/// (`size` x `size`, 50 degrees) on a ring of radius 2.5; background black.
pub fn sphere_rays(views: usize, size: usize) -> RaySet {
    let mut set = RaySet::default();
    let f = 0.5 * size as f32 / (25f32.to_radians()).tan();
    for v in 0..views {
        let a = std::f32::consts::TAU * v as f32 / views as f32;
        let eye = Vec3::new(2.5 * a.cos(), 0.4 * (3.0 * a).sin(), 2.5 * a.sin());
        let fwd = (-eye).normalize();
        let right = fwd.cross(Vec3::Y).normalize();
        let up = right.cross(fwd);
        for y in 0..size {
            for x in 0..size {
                let (u, w) = ((x as f32 + 0.5 - 0.5 * size as f32) / f, (y as f32 + 0.5 - 0.5 * size as f32) / f);
                let d = (fwd + u * right - w * up).normalize();
                // Ray-sphere: |eye + t d| = r.
                let b = eye.dot(d);
                let disc = b * b - (eye.length_squared() - 0.09);
                let color = if disc > 0.0 {
                    let p = eye + (-b - disc.sqrt()) * d;
                    [0.5 + 0.4 * (6.0 * p.x).sin(), 0.5 + 0.4 * (5.0 * p.y).cos(), 0.5 + 0.4 * (7.0 * p.z).sin()]
                } else {
                    [0.0; 3]
                };
                set.origins.push(eye);
                set.dirs.push(d);
                set.colors.push(color);
            }
        }
    }
    set
}

/// The field's parameters on the GPU: the hash table, the SDF network
/// (hash features to the SDF and geometry features) and the colour network
/// (view direction and geometry features to RGB, as in IDR, NeuS and
/// MonoSDF, so that view-dependent appearance need not bend the geometry).
pub struct Field {
    pub config: FieldConfig,
    pub bounds: Bounds,
    pub grid: GpuHashGrid,
    pub mlp: MlpConfig,
    pub weights: buffer::GpuBuffer,
    pub colour: MlpConfig,
    pub colour_weights: buffer::GpuBuffer,
}

impl Field {
    pub fn new(ctx: &GpuContext, config: FieldConfig, bounds: Bounds) -> Result<Self> {
        config.hash.check()?;
        let mut r = rand_pcg::Pcg64::seed_from_u64(config.seed);
        // Instant-NGP's table init: small uniform values.
        let table: Vec<f32> = (0..config.hash.table_entries() * hash_grid::FEATURES).map(|_| r.random_range(-1e-4..1e-4)).collect();
        let mlp = MlpConfig {
            dims: vec![config.hash.output_dim(), config.hidden, SDF_OUTPUTS],
            activation: Activation::Softplus { beta: 100.0 },
        };
        mlp.check()?;
        let mut w = mlp.init(config.seed ^ 0x5eed);
        // A near-zero SDF row in the last layer: the field starts as the
        // prior. The feature rows keep their scale, for the colour network.
        let last = mlp.param_count() - (mlp.dims[1] + 1) * SDF_OUTPUTS;
        for v in &mut w[last..last + mlp.dims[1]] {
            *v *= 0.01;
        }
        let colour = MlpConfig { dims: vec![COLOUR_INPUTS, config.colour_hidden, 3], activation: Activation::Relu };
        colour.check()?;
        let mut cw = colour.init(config.seed ^ 0xc010);
        // A near-zero last layer: grey at first.
        let last = colour.param_count() - (colour.dims[1] + 1) * 3;
        for v in &mut cw[last..] {
            *v *= 0.01;
        }
        Ok(Self {
            grid: GpuHashGrid::new(ctx, config.hash, bounds, &table)?,
            weights: buffer::upload_array(ctx, "field weights", &crate::nn::adam::pad(&w))?,
            colour_weights: buffer::upload_array(ctx, "colour weights", &crate::nn::adam::pad(&cw))?,
            config,
            bounds,
            mlp,
            colour,
        })
    }

    /// SDF at `points` (forward only, in chunks).
    pub fn sdf(&self, ctx: &GpuContext, points: &[Vec3]) -> Result<Vec<f32>> {
        const CHUNK: usize = 1 << 16;
        let mut out = Vec::with_capacity(points.len());
        let batch = GpuBatch::new(ctx, &self.mlp, CHUNK.min(points.len().max(1)))?;
        for chunk in points.chunks(CHUNK) {
            let batch = if chunk.len() == batch.n as usize { &batch } else { &GpuBatch::new(ctx, &self.mlp, chunk.len())? };
            let pos = hash_grid::upload_positions(ctx, chunk)?;
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            self.grid.encode_forward(ctx, &mut enc, chunk.len() as u32, &pos, &batch.inputs, None)?;
            mlp::encode_forward(ctx, &mut enc, &self.mlp, &self.weights, batch, None)?;
            ctx.submit_checked("field sdf", enc)?;
            let o: Vec<f32> = bytemuck::pod_collect_to_vec(&buffer::readback(ctx, &batch.outputs, (chunk.len() * SDF_OUTPUTS * 4) as u64)?);
            out.extend(chunk.iter().zip(o.chunks_exact(SDF_OUTPUTS)).map(|(x, v)| v[0] + self.config.prior.sdf(*x)));
        }
        Ok(out)
    }
}

/// One training ray: where it starts, where it goes, what it should see.
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub origin: Vec3,
    pub dir: Vec3,
    pub colour: [f32; 3],
    /// Depth prior (distance along the ray), NaN where there is none.
    pub depth: f32,
    /// World-space unit normal prior.
    pub normal: Option<Vec3>,
    /// The view it belongs to, for views whose poses are refined.
    pub view: Option<u32>,
}

/// What the trainer draws its batches from: rays by index, and the views
/// they tile (for the depth loss's patches).
pub trait Rays {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn ray(&self, k: usize) -> Ray;
    /// The views the rays came from, as pixel grids; may be empty (then
    /// only independent rays can be drawn).
    fn tiles(&self) -> &[Tile];
}

/// Training rays stored one by one: for synthetic sets and tests. The
/// panoramas' rays, which are many, are `views::PanoramaRays`.
#[derive(Clone, Debug, Default)]
pub struct RaySet {
    pub origins: Vec<Vec3>,
    pub dirs: Vec<Vec3>,
    pub colors: Vec<[f32; 3]>,
    /// Depth prior per ray (distance along it), NaN where there is none;
    /// empty for no depth priors at all.
    pub depths: Vec<f32>,
    /// World-space unit normal prior per ray, NaN where there is none;
    /// empty for no normal priors at all.
    pub normals: Vec<[f32; 3]>,
    /// The view of each ray; empty for none.
    pub views: Vec<u32>,
    pub tiles: Vec<Tile>,
}

impl Rays for RaySet {
    fn len(&self) -> usize {
        self.origins.len()
    }

    fn ray(&self, k: usize) -> Ray {
        Ray {
            origin: self.origins[k],
            dir: self.dirs[k],
            colour: self.colors[k],
            depth: self.depths.get(k).copied().unwrap_or(f32::NAN),
            normal: self.normals.get(k).copied().filter(|n| n[0].is_finite()).map(Vec3::from),
            view: self.views.get(k).copied(),
        }
    }

    fn tiles(&self) -> &[Tile] {
        &self.tiles
    }
}

/// One view's pixel grid: the ray of each pixel, row-major, `u32::MAX`
/// for a masked pixel.
#[derive(Clone, Debug, Default)]
pub struct Tile {
    pub width: u32,
    pub height: u32,
    pub rays: Vec<u32>,
}

impl Tile {
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, rays: Vec::with_capacity(width as usize * height as usize) }
    }
}

#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub rays_per_batch: usize,
    pub samples_per_ray: usize,
    pub iterations: usize,
    pub eikonal_weight: f32,
    /// Weight of the L1 term between rendered and prior depth (rays with a prior only).
    pub depth_weight: f32,
    /// Weight of the normal term at each prior's surface point: L1 + (1 - cos)
    /// between the SDF's finite-difference normal and the prior normal.
    pub normal_weight: f32,
    /// Weight of |SDF| at each prior's surface point.
    pub surface_weight: f32,
    /// Weight of the scale-and-shift-invariant depth term (`depth_loss`),
    /// over square patches of `patch` x `patch` neighbouring rays.
    pub ssi_weight: f32,
    pub patch: usize,
    /// Sample only where the surface can be (`occupancy`); `None`: uniform
    /// samples across the bounds.
    pub occupancy: Option<OccupancyOptions>,
    /// Of each ray's samples with a prior depth, this many go within
    /// `focus_width` of it (`stratified_with_focus`); 0: none. Not with
    /// `occupancy`, which samples around the prior depth its own way.
    pub focus_samples: usize,
    pub focus_width: f32,
    /// Finite-difference step of the eikonal normals, metres.
    pub eikonal_step: f32,
    /// VolSDF beta, decayed linearly from the first to the second over training, metres.
    pub beta: (f32, f32),
    pub adam: AdamOptions,
    pub seed: u64,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            rays_per_batch: 512,
            samples_per_ray: 64,
            iterations: 2000,
            eikonal_weight: 0.1,
            depth_weight: 0.1,
            normal_weight: 0.05,
            surface_weight: 0.1,
            ssi_weight: 0.0,
            patch: 8,
            occupancy: None,
            focus_samples: 0,
            focus_width: 0.2,
            eikonal_step: 0.01,
            beta: (0.1, 0.01),
            adam: AdamOptions::default(),
            seed: 0,
        }
    }
}

/// Losses of one step.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepStats {
    pub color_l1: f32,
    pub eikonal: f32,
    /// Mean |rendered - prior| depth over the batch's rays with a prior (0 without priors).
    pub depth_l1: f32,
    /// Mean normal term (L1 + 1 - cos) over the rays with a normal prior.
    pub normal: f32,
    /// Mean |SDF| at the prior surface points.
    pub surface: f32,
    /// Mean squared residual of the patches' scale-and-shift fits (0 when off).
    pub depth_ssi: f32,
}

/// Where a ray enters and leaves the box (`None` when it misses).
fn box_span(b: &Bounds, o: Vec3, d: Vec3) -> Option<(f32, f32)> {
    let inv = d.recip();
    let (t0, t1) = ((b.min - o) * inv, (b.min + b.size - o) * inv);
    let near = t0.min(t1).max_element().max(0.0);
    let far = t0.max(t1).min_element();
    (far > near).then_some((near, far))
}

/// The rays of one batch: `n` ray indices, each with the patch it belongs
/// to. With `patch` > 1, as many `patch` x `patch` windows of random tiles
/// as fit in `n`; their masked pixels, and the slots left over, take
/// independent random rays (no patch).
fn draw_batch(data: &dyn Rays, n: usize, patch: usize, rng: &mut impl Rng) -> Result<Vec<(usize, Option<usize>)>> {
    let mut out = Vec::with_capacity(n);
    if patch > 1 {
        let usable: Vec<&Tile> = data.tiles().iter().filter(|t| t.width as usize >= patch && t.height as usize >= patch).collect();
        if usable.is_empty() {
            bail!("training: patches of {patch}x{patch} rays need views at least that large (the rays have no such tile)");
        }
        for p in 0..n / (patch * patch) {
            let t = usable[rng.random_range(0..usable.len())];
            let (x0, y0) = (rng.random_range(0..=t.width as usize - patch), rng.random_range(0..=t.height as usize - patch));
            for y in y0..y0 + patch {
                for x in x0..x0 + patch {
                    out.push(match t.rays[y * t.width as usize + x] {
                        u32::MAX => (rng.random_range(0..data.len()), None),
                        k => (k as usize, Some(p)),
                    });
                }
            }
        }
    }
    while out.len() < n {
        out.push((rng.random_range(0..data.len()), None));
    }
    Ok(out)
}

/// The scale-and-shift-invariant depth term over the batch's patches: adds
/// its gradient to `d_rays` and returns its sum of squared residuals and
/// the number of rays it covered.
fn ssi_term(picks: &[(usize, Option<usize>)], rendered: &[RayOut], prior: &[f32], weight: f32, d_rays: &mut [RayOut]) -> (f64, usize) {
    let patches = picks.iter().filter_map(|p| p.1).max().map_or(0, |m| m + 1);
    let mut members: Vec<Vec<usize>> = vec![vec![]; patches];
    for (q, &(_, p)) in picks.iter().enumerate() {
        if let (Some(p), true) = (p, prior[q].is_finite()) {
            members[p].push(q);
        }
    }
    let mut fits = vec![];
    for m in &members {
        let r: Vec<f32> = m.iter().map(|&q| rendered[q].depth).collect();
        let p: Vec<f32> = m.iter().map(|&q| prior[q]).collect();
        if let Some(fit) = super::depth_loss::ssi_patch(&r, &p) {
            fits.push((m, fit));
        }
    }
    let count: usize = fits.iter().map(|(m, _)| m.len()).sum();
    let mut sum = 0.0;
    for (m, (loss, grad)) in fits {
        sum += loss;
        for (&q, g) in m.iter().zip(grad) {
            d_rays[q].depth += weight * g / count as f32;
        }
    }
    (sum, count)
}

/// Trains a `Field` on `Rays`, a fixed-size batch per step.
pub struct Trainer {
    pub options: TrainOptions,
    pub step: usize,
    positions: buffer::GpuBuffer,
    batch: GpuBatch,
    /// The colour network's batch: one point per render sample.
    colour_batch: GpuBatch,
    /// The render samples' view directions (3 f32 each).
    dirs: buffer::GpuBuffer,
    rays: GpuRays,
    d_table: crate::gpu::ScatterTarget,
    adam_table: GpuAdam,
    adam_mlp: GpuAdam,
    adam_colour: GpuAdam,
    n_samples: usize,
    n_eikonal: usize,
    /// The current grid, once `options.occupancy` has made one.
    pub occupancy: Option<Occupancy>,
    /// Per-view pose corrections, learned with the field when set
    /// (`refine_poses`).
    pub poses: Option<PoseCorrections>,
}

impl Trainer {
    pub fn new(ctx: &GpuContext, field: &Field, options: TrainOptions) -> Result<Self> {
        if options.rays_per_batch == 0 || options.samples_per_ray == 0 {
            bail!("training: rays per batch and samples per ray must be positive");
        }
        let n_samples = options.rays_per_batch * options.samples_per_ray;
        // Six finite-difference points around a random sample of each ray,
        // then six around each ray's prior surface point.
        let n_eikonal = 12 * options.rays_per_batch;
        let n = n_samples + n_eikonal;
        let ranges: Vec<[u32; 2]> =
            (0..options.rays_per_batch).map(|r| [(r * options.samples_per_ray) as u32, options.samples_per_ray as u32]).collect();
        let samples = vec![Sample::default(); n_samples];
        Ok(Self {
            positions: buffer::storage_zeroed(ctx, "train positions", (n * 12) as u64)?,
            batch: GpuBatch::new(ctx, &field.mlp, n)?,
            colour_batch: GpuBatch::new(ctx, &field.colour, n_samples)?,
            dirs: buffer::storage_zeroed(ctx, "train dirs", (n_samples * 12) as u64)?,
            rays: GpuRays::new(ctx, &ranges, &samples, options.beta.0)?,
            // Fixed point: the same seed trains the same field, bit for bit.
            d_table: field.grid.gradient_sums(ctx, hash_grid::Scatter::deterministic(ctx))?,
            adam_table: GpuAdam::new(ctx, options.adam, field.config.hash.table_entries() * hash_grid::FEATURES)?,
            adam_mlp: GpuAdam::new(ctx, options.adam, field.mlp.param_count())?,
            adam_colour: GpuAdam::new(ctx, options.adam, field.colour.param_count())?,
            options,
            step: 0,
            n_samples,
            n_eikonal,
            occupancy: None,
            poses: None,
        })
    }

    /// Learns a pose correction for each of `views` views from now on (the
    /// rays name their view; the first view stays fixed).
    pub fn refine_poses(&mut self, views: usize, options: PoseRefineOptions) {
        self.poses = Some(PoseCorrections::new(views, options));
    }

    fn beta(&self) -> f32 {
        let (a, b) = self.options.beta;
        let f = (self.step as f32 / self.options.iterations.max(1) as f32).min(1.0);
        a + (b - a) * f
    }

    /// One optimisation step on a random batch of `data`.
    pub fn step(&mut self, ctx: &GpuContext, field: &Field, data: &dyn Rays) -> Result<StepStats> {
        if data.is_empty() {
            bail!("training: no rays");
        }
        let o = self.options.clone();
        let sampling = crate::timing::span("geometry.ray_sampling");
        if let Some(oo) = o.occupancy {
            if self.step >= oo.warmup && (self.step - oo.warmup).is_multiple_of(oo.every.max(1)) {
                let _occupancy = crate::timing::span("geometry.occupancy_grid");
                let sdf = field.sdf(ctx, &Occupancy::centres(&field.bounds, oo.resolution))?;
                let occ = Occupancy::from_sdf(field.bounds, oo.resolution, &sdf, oo.margin_cells);
                log::debug!("step {}: occupancy grid {:?}, {:.1}% occupied", self.step, occ.dims, 100.0 * occ.fraction());
                self.occupancy = Some(occ);
            }
        }
        let (nr, ns) = (o.rays_per_batch, o.samples_per_ray);
        // Seeded by step, so a resumed run draws what an uninterrupted one would.
        let mut rng = rand_pcg::Pcg64::seed_from_u64(o.seed ^ (self.step as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
        let beta = self.beta();
        let mut pos = Vec::with_capacity(self.n_samples + self.n_eikonal);
        let mut samples = Vec::with_capacity(self.n_samples);
        let mut dirs = Vec::with_capacity(3 * self.n_samples);
        let mut targets = Vec::with_capacity(nr);
        let mut target_depth = Vec::with_capacity(nr);
        let mut eik_base = Vec::with_capacity(2 * nr);
        let mut surf_base = Vec::with_capacity(nr);
        let mut surf_normal = Vec::with_capacity(nr);
        let picks = draw_batch(data, nr, if o.ssi_weight > 0.0 { o.patch } else { 1 }, &mut rng)?;
        let live = self.poses.as_ref().filter(|p| p.active(self.step, o.iterations)).map(|p| p.window(self.step, o.iterations));
        let mut drawn = Vec::with_capacity(nr);
        for &(k, _) in &picks {
            let mut ray = data.ray(k);
            if let (Some(p), Some(v)) = (&self.poses, ray.view) {
                ray = p.apply(v as usize, ray);
            }
            drawn.push((ray.view, ray.origin));
            let (ro, rd) = (ray.origin, ray.dir);
            targets.push(ray.colour);
            target_depth.push(ray.depth);
            let (near, far) = box_span(&field.bounds, ro, rd).unwrap_or((0.0, 0.0));
            let td = *target_depth.last().expect("pushed above");
            // Over the occupied stretches and around the prior's depth; a ray
            // with neither (or before the first grid) samples the whole box.
            let support = match &self.occupancy {
                Some(occ) if far > near => {
                    let mut s = occ.segments(ro, rd, near, far);
                    if td.is_finite() {
                        s.push(((td - 2.0 * occ.cell).max(near), (td + 2.0 * occ.cell).min(far)));
                    }
                    occupancy::merge(s)
                }
                _ => vec![],
            };
            let placed = if support.is_empty() && td.is_finite() && o.focus_samples > 0 {
                let focus = (td - o.focus_width, td + o.focus_width);
                occupancy::stratified_with_focus(near, far, focus, ns, o.focus_samples, &mut rng)
            } else if support.is_empty() {
                occupancy::stratified(&[(near, far.max(near))], ns, &mut rng)
            } else {
                occupancy::stratified(&support, ns, &mut rng)
            };
            for j in 0..ns {
                let (t, delta) = placed.get(j).copied().unwrap_or((near, 0.0));
                pos.push(ro + t * rd);
                samples.push(Sample { t, delta, ..Default::default() });
                dirs.extend_from_slice(&rd.to_array());
            }
            let pick = pos.len() - ns + rng.random_range(0..ns);
            eik_base.push(pos[pick]);
            surf_base.push(td.is_finite().then(|| ro + td * rd));
            surf_normal.push(ray.normal);
        }
        // Rays without a prior put their surface block on their random
        // sample: an extra eikonal point.
        for (q, b) in surf_base.iter().enumerate() {
            eik_base.push(b.unwrap_or(eik_base[q]));
        }
        let h = o.eikonal_step;
        for x in &eik_base {
            for a in 0..3 {
                let e = Vec3::AXES[a] * h;
                pos.push(*x + e);
                pos.push(*x - e);
            }
        }
        let flat: Vec<f32> = pos.iter().flat_map(|p| p.to_array()).collect();
        drop(sampling);
        let forward = crate::timing::span("geometry.sdf_forward");
        ctx.queue.write_buffer(&self.positions, 0, bytemuck::cast_slice(&flat));
        ctx.queue.write_buffer(&self.rays.samples, 0, bytemuck::cast_slice(&samples));
        ctx.queue.write_buffer(&self.dirs, 0, bytemuck::cast_slice(&dirs));
        let n = (self.n_samples + self.n_eikonal) as u32;
        let pr = field.config.prior;
        let pack = PackParams::new(&pr, self.n_samples);
        let glue = GlueParams::new(self.n_samples);
        let sample_groups = glue_groups::<SdfPack>(ctx, self.n_samples)?;
        // With debug logging, the second step of a run (the first pays for
        // pipeline compilation) is timed kernel by kernel.
        let mut prof = (self.step == 1 && log::log_enabled!(log::Level::Debug)).then(|| Profiler::new(ctx, 512));
        let (cb, sb) = (&self.colour_batch, &self.batch);
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        field.grid.encode_forward(ctx, &mut enc, n, &self.positions, &sb.inputs, prof.as_mut())?;
        mlp::encode_forward(ctx, &mut enc, &field.mlp, &field.weights, sb, prof.as_mut())?;
        ctx.dispatch::<ColourInputs>(&mut enc, &glue, &[&self.dirs, &sb.outputs, &cb.inputs], sample_groups, prof.as_mut())?;
        mlp::encode_forward(ctx, &mut enc, &field.colour, &field.colour_weights, cb, prof.as_mut())?;
        ctx.dispatch::<SdfPack>(
            &mut enc,
            &pack,
            &[&self.positions, &sb.outputs, &cb.outputs, &self.rays.samples],
            sample_groups,
            prof.as_mut(),
        )?;
        self.rays.encode_forward(ctx, &mut enc, beta, prof.as_mut())?;
        submit_profiled(ctx, "field forward", enc, prof.as_mut())?;
        drop(forward);

        // Losses on the host: a few numbers per ray.
        let losses = crate::timing::span("geometry.readback_and_losses");
        let rendered: Vec<RayOut> = bytemuck::pod_collect_to_vec(&buffer::readback(ctx, &self.rays.rays, (nr * 32) as u64)?);
        let mut d_rays = Vec::with_capacity(nr);
        let mut l1 = 0.0;
        let (mut dl1, mut with_depth) = (0.0, 0usize);
        for ((r, t), &td) in rendered.iter().zip(&targets).zip(&target_depth) {
            let mut g = RayOut::default();
            for ((gc, rc), tc) in g.color.iter_mut().zip(r.color).zip(t) {
                let e = rc - tc;
                l1 += e.abs();
                *gc = e.signum() / nr as f32;
            }
            if td.is_finite() && o.depth_weight > 0.0 {
                let e = r.depth - td;
                dl1 += e.abs();
                with_depth += 1;
                g.depth = o.depth_weight * e.signum() / nr as f32;
            }
            d_rays.push(g);
        }
        let ssi = if o.ssi_weight > 0.0 { ssi_term(&picks, &rendered, &target_depth, o.ssi_weight, &mut d_rays) } else { (0.0, 0) };
        let eik_off = (self.n_samples * SDF_OUTPUTS * 4) as u64;
        let eik_out: Vec<f32> = bytemuck::pod_collect_to_vec(&buffer::readback_at(
            ctx,
            &self.batch.outputs,
            eik_off,
            (self.n_eikonal * SDF_OUTPUTS * 4) as u64,
        )?);
        // The eikonal points' SDF gradients; their features get none.
        let mut d_eik = vec![0f32; self.n_eikonal * SDF_OUTPUTS];
        let (mut eik, mut normal, mut surface) = (0.0, 0.0, 0.0);
        let (mut with_normal, mut with_surface) = (0usize, 0usize);
        let mut pulls = vec![];
        for q in 0..eik_base.len() {
            let f = |j: usize| eik_out[(6 * q + j) * SDF_OUTPUTS] + pr.sdf(pos[self.n_samples + 6 * q + j]);
            let g = Vec3::new(f(0) - f(1), f(2) - f(3), f(4) - f(5)) / (2.0 * h);
            let len = g.length().max(1e-8);
            eik += (len - 1.0).powi(2);
            // d loss / d g, then onto the six values.
            let mut dg = o.eikonal_weight / (2 * nr) as f32 * 2.0 * (len - 1.0) / len * g;
            let mut d_mean = 0.0;
            if q >= nr && surf_base[q - nr].is_some() {
                let mean = (0..6).map(f).sum::<f32>() / 6.0;
                surface += mean.abs();
                with_surface += 1;
                d_mean = o.surface_weight / nr as f32 * mean.signum();
                let mut normal_pull = None;
                if let Some(np) = surf_normal[q - nr] {
                    let n = g / len;
                    let e = n - np;
                    normal += e.x.abs() + e.y.abs() + e.z.abs() + 1.0 - n.dot(np);
                    with_normal += 1;
                    let dn = o.normal_weight / nr as f32 * (e.signum() - np);
                    dg += (dn - n * n.dot(dn)) / len;
                    normal_pull = Some((np, n));
                }
                // The prior point moves with its view's pose.
                if let (Some(window), (Some(v), origin), Some(x)) = (live, drawn[q - nr], surf_base[q - nr]) {
                    pulls.push((v as usize, x - origin, mean, g, normal_pull, window));
                }
            }
            for a in 0..3 {
                d_eik[(6 * q + 2 * a) * SDF_OUTPUTS] = dg[a] / (2.0 * h) + d_mean / 6.0;
                d_eik[(6 * q + 2 * a + 1) * SDF_OUTPUTS] = -dg[a] / (2.0 * h) + d_mean / 6.0;
            }
        }
        // A non-finite loss would reach the fixed-point scatter, which turns NaN
        // into arbitrary (if deterministic) integers: stop before any weight moves,
        // so the last checkpoint and the field in memory stay usable.
        let terms = [
            ("colour L1", l1 as f64),
            ("depth L1", dl1 as f64),
            ("depth SSI", ssi.0),
            ("eikonal", eik as f64),
            ("normal", normal as f64),
            ("surface", surface as f64),
        ];
        if let Some((name, v)) = terms.iter().find(|(_, v)| !v.is_finite()) {
            bail!(
                "geometry training diverged at step {}: the {name} loss is {v}; no weights were updated. \
                 Check the capture's images and priors for NaN or infinite values, or resume from the last checkpoint with a lower --lr",
                self.step
            );
        }
        drop(losses);
        // Backward and Adam share one submit: timing Adam apart would cost a wait.
        let _backward = crate::timing::span("geometry.sdf_backward_and_adam");
        ctx.queue.write_buffer(&self.rays.d_rays, 0, bytemuck::cast_slice(&d_rays));
        ctx.queue.write_buffer(&self.batch.d_outputs, eik_off, bytemuck::cast_slice(&d_eik));

        let (cb, sb) = (&self.colour_batch, &self.batch);
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.rays.encode_backward(ctx, &mut enc, beta, prof.as_mut())?;
        ctx.dispatch::<SdfUnpack>(&mut enc, &glue, &[&cb.outputs, &self.rays.d_samples, &cb.d_outputs], sample_groups, prof.as_mut())?;
        mlp::encode_backward(ctx, &mut enc, &field.colour, &field.colour_weights, cb, prof.as_mut())?;
        let s: [&wgpu::Buffer; 3] = [&self.rays.d_samples, &cb.d_inputs, &sb.d_outputs];
        ctx.dispatch::<ColourInputsBackward>(&mut enc, &glue, &s, sample_groups, prof.as_mut())?;
        mlp::encode_backward(ctx, &mut enc, &field.mlp, &field.weights, sb, prof.as_mut())?;
        self.d_table.encode_clear(&mut enc);
        field.grid.encode_backward(ctx, &mut enc, n, &self.positions, &self.batch.d_inputs, &self.d_table, prof.as_mut())?;
        self.adam_table.encode_step_scattered(ctx, &mut enc, &field.grid.table, &self.d_table, 1.0, prof.as_mut())?;
        self.adam_mlp.encode_step(ctx, &mut enc, &field.weights, &self.batch.d_weights, 1.0, prof.as_mut())?;
        self.adam_colour.encode_step(ctx, &mut enc, &field.colour_weights, &self.colour_batch.d_weights, 1.0, prof.as_mut())?;
        submit_profiled(ctx, "field backward", enc, prof.as_mut())?;
        if let (Some(p), true) = (&mut self.poses, live.is_some()) {
            for (v, offset, r, g, normal, window) in pulls {
                p.add(v, offset, r, g, normal, window);
            }
            p.step(self.step, o.iterations);
        }
        self.step += 1;
        Ok(StepStats {
            color_l1: l1 / (3 * nr) as f32,
            eikonal: eik / (2 * nr) as f32,
            depth_l1: dl1 / with_depth.max(1) as f32,
            normal: normal / with_normal.max(1) as f32,
            surface: surface / with_surface.max(1) as f32,
            depth_ssi: (ssi.0 / ssi.1.max(1) as f64) as f32,
        })
    }
}

/// Submit `enc` and wait; with a profiler, log its passes' GPU times.
fn submit_profiled(ctx: &GpuContext, what: &str, enc: wgpu::CommandEncoder, prof: Option<&mut Profiler>) -> Result<()> {
    match prof {
        Some(p) => {
            let passes = p.submit_and_read(ctx, enc)?;
            log::debug!("{what} step: {}", crate::gpu::profiler::summary(&passes));
        }
        None => ctx.submit_checked(what, enc)?,
    }
    Ok(())
}

/// Version 2: with the colour network (version 1 checkpoints are refused).
const CHECKPOINT_MAGIC: &[u8; 8] = b"IM360SD2";

impl Field {
    /// What a checkpoint must match to be resumed.
    fn fingerprint(&self) -> String {
        let c = &self.config;
        format!("{:?} {} {} {:?} {:?} {:?}", c.hash, c.hidden, c.colour_hidden, c.prior, self.bounds.min, self.bounds.size)
    }
}

fn put(out: &mut Vec<u8>, v: &[f32]) {
    out.extend_from_slice(&(v.len() as u64).to_le_bytes());
    out.extend_from_slice(bytemuck::cast_slice(v));
}

fn take<'a>(b: &mut &'a [u8], what: &str) -> Result<&'a [u8]> {
    if b.len() < 8 {
        bail!("checkpoint is truncated at {what}");
    }
    let n = u64::from_le_bytes(b[..8].try_into().expect("8 bytes")) as usize;
    let bytes = n.checked_mul(4).filter(|&k| k <= b.len() - 8).ok_or_else(|| anyhow::anyhow!("checkpoint is truncated at {what}"))?;
    let v = &b[8..8 + bytes];
    *b = &b[8 + bytes..];
    Ok(v)
}

impl Trainer {
    /// The field's parameters, the optimiser's state and the step, as bytes
    /// (`save_checkpoint` writes them atomically).
    pub fn checkpoint(&self, ctx: &GpuContext, field: &Field) -> Result<Vec<u8>> {
        let read = |b| buffer::readback_array::<f32>(ctx, b);
        let mut out = CHECKPOINT_MAGIC.to_vec();
        let fp = field.fingerprint();
        out.extend_from_slice(&(fp.len() as u64).to_le_bytes());
        out.extend_from_slice(fp.as_bytes());
        out.extend_from_slice(&(self.step as u64).to_le_bytes());
        put(&mut out, &read(&field.grid.table)?);
        put(&mut out, &read(&field.weights)?);
        put(&mut out, &read(&field.colour_weights)?);
        for a in [&self.adam_table, &self.adam_mlp, &self.adam_colour] {
            let (t, m, v) = a.state(ctx)?;
            out.extend_from_slice(&(t as u64).to_le_bytes());
            put(&mut out, &m);
            put(&mut out, &v);
        }
        // The grid, so that a resumed run samples what an uninterrupted one would.
        let cells: Vec<f32> = self.occupancy.as_ref().map_or(vec![], |o| o.cells.iter().map(|&c| c as u8 as f32).collect());
        put(&mut out, &cells);
        if let Some(p) = &self.poses {
            out.extend_from_slice(&p.to_bytes());
        }
        Ok(out)
    }

    /// Load `checkpoint` bytes into the field and the optimiser.
    pub fn resume(&mut self, ctx: &GpuContext, field: &Field, bytes: &[u8]) -> Result<()> {
        let mut b = bytes;
        if b.len() < 16 || &b[..8] != CHECKPOINT_MAGIC {
            bail!("not an im360 SDF checkpoint of this version (with a colour network); start again with --force");
        }
        b = &b[8..];
        let n = u64::from_le_bytes(b[..8].try_into().expect("8 bytes")) as usize;
        b = &b[8..];
        if b.len() < n + 8 {
            bail!("checkpoint is truncated in its header");
        }
        let fp = String::from_utf8_lossy(&b[..n]).into_owned();
        if fp != field.fingerprint() {
            bail!("checkpoint was trained with another configuration ({fp}), not ({})", field.fingerprint());
        }
        b = &b[n..];
        let step = u64::from_le_bytes(b[..8].try_into().expect("8 bytes")) as usize;
        b = &b[8..];
        let table = take(&mut b, "the hash table")?;
        let weights = take(&mut b, "the SDF network")?;
        let colour = take(&mut b, "the colour network")?;
        if table.len() as u64 != field.grid.table.size
            || weights.len() as u64 != field.weights.size
            || colour.len() as u64 != field.colour_weights.size
        {
            bail!("checkpoint parameters do not fit the field");
        }
        ctx.queue.write_buffer(&field.grid.table, 0, table);
        ctx.queue.write_buffer(&field.weights, 0, weights);
        ctx.queue.write_buffer(&field.colour_weights, 0, colour);
        let optimisers = [
            (&mut self.adam_table, "the table's optimiser"),
            (&mut self.adam_mlp, "the SDF network's optimiser"),
            (&mut self.adam_colour, "the colour network's optimiser"),
        ];
        for (a, what) in optimisers {
            if b.len() < 8 {
                bail!("checkpoint is truncated at {what}");
            }
            let t = u64::from_le_bytes(b[..8].try_into().expect("8 bytes")) as u32;
            b = &b[8..];
            let m: Vec<f32> = bytemuck::pod_collect_to_vec(take(&mut b, what)?);
            let v: Vec<f32> = bytemuck::pod_collect_to_vec(take(&mut b, what)?);
            a.restore(ctx, t, &m, &v)?;
        }
        self.occupancy = None;
        if !b.is_empty() {
            let cells: Vec<f32> = bytemuck::pod_collect_to_vec(take(&mut b, "the occupancy grid")?);
            if let (Some(oo), false) = (self.options.occupancy, cells.is_empty()) {
                let (dims, cell) = Occupancy::layout(&field.bounds, oo.resolution);
                // Another resolution: the grid is only a sampling aid, so it is
                // remade at the next update rather than refusing to resume.
                if cells.len() == (dims.x * dims.y * dims.z) as usize {
                    self.occupancy = Some(Occupancy { bounds: field.bounds, dims, cell, cells: cells.iter().map(|&c| c > 0.5).collect() });
                } else {
                    log::warn!("the checkpoint's occupancy grid is of another resolution; uniform samples until the next update");
                }
            }
        }
        let rest = match &mut self.poses {
            Some(p) => p.restore(b)?,
            None => b,
        };
        if !rest.is_empty() {
            bail!(
                "the checkpoint holds more than this training learns (pose corrections where none are refined?); start again with --force"
            );
        }
        self.step = step;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_home_prior_is_the_distance_to_its_boxs_faces() {
        let home = Prior { centre: Vec3::ZERO, half: Vec3::new(3.0, 2.0, 1.0), radius: 0.0, sign: -1.0 };
        // Inside: free, as far as the nearest face (the floor, 1 m down)...
        assert!((home.sdf(Vec3::ZERO) - 1.0).abs() < 1e-6);
        assert!((home.sdf(Vec3::new(2.5, 0.0, 0.0)) - 0.5).abs() < 1e-6);
        // ...zero on a face, and solid beyond it by the distance to the box.
        assert!(home.sdf(Vec3::new(0.0, 2.0, 0.0)).abs() < 1e-6);
        assert!((home.sdf(Vec3::new(4.0, 0.0, 2.0)) + 2f32.sqrt()).abs() < 1e-6);
        // With no extent it is the sphere.
        let s = Prior::sphere(Vec3::X, 0.5, 1.0);
        assert!((s.sdf(Vec3::new(1.0, 2.0, 0.0)) - 1.5).abs() < 1e-6);
    }

    #[test]
    fn patches_are_windows_of_one_tile() {
        // Two 6x5 tiles; the second has a masked column.
        let mut data = RaySet::default();
        for t in 0..2u32 {
            let mut tile = Tile::new(6, 5);
            for y in 0..5 {
                for x in 0..6 {
                    if t == 1 && x == 2 {
                        tile.rays.push(u32::MAX);
                        continue;
                    }
                    tile.rays.push(data.origins.len() as u32);
                    data.origins.push(Vec3::new(x as f32, y as f32, t as f32));
                }
            }
            data.tiles.push(tile);
        }
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        for _ in 0..20 {
            let b = draw_batch(&data, 2 * 9 + 5, 3, &mut rng).unwrap();
            assert_eq!(b.len(), 23);
            assert!(b[18..].iter().all(|p| p.1.is_none()));
            for p in 0..2 {
                let members: Vec<Vec3> = b.iter().filter(|q| q.1 == Some(p)).map(|q| data.origins[q.0]).collect();
                assert!(!members.is_empty() && members.len() <= 9);
                assert!(members.iter().all(|m| m.z == members[0].z), "one tile");
                let (lo, hi) = members.iter().fold((Vec3::splat(99.0), Vec3::splat(-1.0)), |(l, h), m| (l.min(*m), h.max(*m)));
                assert!(hi.x - lo.x <= 2.0 && hi.y - lo.y <= 2.0, "a 3x3 window: {members:?}");
                assert!(members.iter().all(|m| !(m.z == 1.0 && m.x == 2.0)), "masked pixels are not in a patch");
            }
        }
        assert!(draw_batch(&data, 64, 7, &mut rng).is_err(), "tiles smaller than the patch");
        assert!(draw_batch(&data, 5, 1, &mut rng).unwrap().iter().all(|p| p.1.is_none()));
    }

    #[test]
    fn the_glue_backward_passes_are_the_adjoints_of_the_forward_ones() {
        // sdf_pack: the SDF is the network's plus the prior's.
        let prior = Prior::sphere(Vec3::new(0.1, 0.2, 0.3), 0.5, -1.0);
        let x = Vec3::new(0.4, -0.2, 0.9);
        let colour = [0.7f32, -1.2, 2.0];
        assert!((pack_cpu(&prior, x, 0.03, colour).0 - (0.03 + prior.sdf(x))).abs() < 1e-6);
        // sdf_unpack: the derivative of pack's colour.
        let d = [0.3f32, -0.5, 0.8, 1.7];
        let loss = |c: [f32; 3]| {
            let (_, rgb) = pack_cpu(&prior, x, 0.03, c);
            d[0] * rgb[0] + d[1] * rgb[1] + d[2] * rgb[2]
        };
        let g = unpack_cpu(colour, d);
        for k in 0..3 {
            let (mut up, mut dn) = (colour, colour);
            up[k] += 1e-3;
            dn[k] -= 1e-3;
            let fd = (loss(up) - loss(dn)) / 2e-3;
            assert!((fd - g[k]).abs() < 1e-3, "colour {k}: {fd} vs {}", g[k]);
        }
        // colour_inputs: the direction, then the features; its backward
        // passes d sdf through and is the transpose on the features.
        let out: Vec<f32> = (0..SDF_OUTPUTS).map(|k| (k as f32 * 0.37).sin()).collect();
        let dir = Vec3::new(0.0, 0.6, 0.8);
        let inp = colour_inputs_cpu(dir, &out);
        assert_eq!(inp.len(), COLOUR_INPUTS);
        assert_eq!(inp[..3], dir.to_array());
        let d_in: Vec<f32> = (0..COLOUR_INPUTS).map(|k| (k as f32 * 0.71).cos()).collect();
        let back = colour_inputs_backward_cpu(0.25, &d_in);
        assert_eq!(back.len(), SDF_OUTPUTS);
        assert_eq!(back[0], 0.25);
        let lhs: f32 = inp[3..].iter().zip(&d_in[3..]).map(|(a, b)| a * b).sum();
        let rhs: f32 = out[1..].iter().zip(&back[1..]).map(|(a, b)| a * b).sum();
        assert!((lhs - rhs).abs() < 1e-5, "{lhs} vs {rhs}");
    }

    #[test]
    fn rays_enter_and_leave_the_box() {
        let b = Bounds { min: Vec3::splat(-1.0), size: Vec3::splat(2.0) };
        let (n, f) = box_span(&b, Vec3::new(0.0, 0.0, -3.0), Vec3::Z).unwrap();
        assert!((n - 2.0).abs() < 1e-6 && (f - 4.0).abs() < 1e-6);
        let (n, f) = box_span(&b, Vec3::ZERO, Vec3::X).unwrap();
        assert!(n == 0.0 && (f - 1.0).abs() < 1e-6);
        assert!(box_span(&b, Vec3::new(0.0, 3.0, -3.0), Vec3::Z).is_none());
    }
}
