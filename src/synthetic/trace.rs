//! `wgsl/trace_erp.wgsl`: an ERP panorama of the scene, with the centre
//! ray's distance and world normal. `cpu` is the reference: the same BVH
//! traversal (`bvh.rs`), materials (`materials.rs`) and shading, in f32.

use super::layout::Light;
use super::materials::{self, Material};
use crate::gpu::{self, Access, GpuBuffer, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use crate::raster::{pack_rgba8, PixelFormat, Raster};
use crate::resample::{tiles, TILE};
use crate::scene::bvh::{Bvh, GpuBvh, GpuTri};
use crate::scene::camera::erp::bearing_f32 as erp_bearing;
use crate::scene::camera::Pose;
use anyhow::{bail, Result};
use glam::{Mat3, Vec3};

pub const AMBIENT: f32 = 0.06;
pub const EXPOSURE: f32 = 1.0;
/// Lights whose unshadowed irradiance falls below this are skipped (as in the shader).
pub const LIGHT_CUTOFF: f32 = 0.03;

#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuLight {
    pub pos: [f32; 3],
    pub _p0: u32,
    pub intensity: [f32; 3],
    pub _p1: u32,
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub world_from_cam: [[f32; 4]; 3],
        pub center: [f32; 3],
        pub n_lights: u32,
        pub width: u32,
        pub height: u32,
        pub supersample: u32,
        pub n_tris: u32,
        pub tiles_x: u32,
        pub tiles_per_layer: u32,
        pub ambient: f32,
        pub exposure: f32,
    }
}

pub struct TraceErp;

impl Kernel for TraceErp {
    const SPEC: KernelSpec = KernelSpec {
        name: "trace_erp",
        entry: "main",
        storage: &[Access::Texture, Access::Texture, Access::Read, Access::Read, Access::ReadWrite, Access::ReadWrite, Access::ReadWrite],
        workgroup: Some([TILE, TILE, 1]),
        bindings: &["nodes", "tris", "materials", "lights", "color", "depth", "normal"],
    };
    type Params = Params;
}

/// One rendered panorama.
pub struct Render {
    pub color: Raster,
    /// Distance along the centre ray of each pixel; 0 where it hits nothing.
    pub depth: Vec<f32>,
    /// World-space normal facing the camera; zero where nothing is hit.
    pub normal: Vec<[f32; 3]>,
}

/// A scene as the tracer sees it.
pub struct SceneData<'a> {
    pub bvh: &'a Bvh,
    pub materials: &'a [Material],
    pub lights: &'a [Light],
}

/// The scene uploaded once, rendered from many poses.
pub struct GpuScene {
    bvh: GpuBvh,
    materials: GpuBuffer,
    lights: GpuBuffer,
    n_lights: u32,
    n_tris: u32,
}

fn gpu_lights(lights: &[Light]) -> Vec<GpuLight> {
    lights.iter().map(|l| GpuLight { pos: l.pos.to_array(), _p0: 0, intensity: l.intensity.to_array(), _p1: 0 }).collect()
}

impl GpuScene {
    pub fn upload(ctx: &GpuContext, s: &SceneData) -> Result<Self> {
        if s.bvh.tris.iter().any(|t| t.material as usize >= s.materials.len()) {
            bail!("trace_erp: a triangle refers to a material that does not exist");
        }
        Ok(Self {
            bvh: s.bvh.upload(ctx)?,
            materials: gpu::buffer::upload_array(ctx, "materials", s.materials)?,
            lights: gpu::buffer::upload_array(ctx, "lights", &gpu_lights(s.lights))?,
            n_lights: s.lights.len() as u32,
            n_tris: s.bvh.tris.len() as u32,
        })
    }

    pub fn render(&self, ctx: &GpuContext, pose: &Pose, width: u32, supersample: u32) -> Result<Render> {
        Ok(self.render_timed(ctx, pose, width, supersample, None)?.0)
    }

    /// `render`, also returning the kernel's own time when given a profiler.
    pub fn render_timed(
        &self,
        ctx: &GpuContext,
        pose: &Pose,
        width: u32,
        supersample: u32,
        profiler: Option<&mut Profiler>,
    ) -> Result<(Render, Option<std::time::Duration>)> {
        let height = check_size(width, supersample)?;
        let wc = pose.rotation.transpose().as_mat3();
        let col = |v: Vec3| [v.x, v.y, v.z, 0.0];
        let (tiles_x, tiles_per_layer) = tiles(width, height);
        let params = Params {
            world_from_cam: [col(wc.x_axis), col(wc.y_axis), col(wc.z_axis)],
            center: pose.center().as_vec3().to_array(),
            n_lights: self.n_lights,
            width,
            height,
            supersample,
            n_tris: self.n_tris,
            tiles_x,
            tiles_per_layer,
            ambient: AMBIENT,
            exposure: EXPOSURE,
        };
        let n = width as u64 * height as u64;
        let color = gpu::buffer::storage_zeroed(ctx, "color", n * 4)?;
        let depth = gpu::buffer::storage_zeroed(ctx, "depth", n * 4)?;
        let normal = gpu::buffer::storage_zeroed(ctx, "normal", n * 12)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        ctx.dispatch_bound::<TraceErp>(
            &mut enc,
            &Default::default(),
            &params,
            &[
                (&self.bvh.nodes).into(),
                (&self.bvh.tris).into(),
                (&self.materials).into(),
                (&self.lights).into(),
                (&color).into(),
                (&depth).into(),
                (&normal).into(),
            ],
            Workgroups(tiles_per_layer as u64),
            None,
        )?;
        let elapsed = match profiler {
            Some(p) => Some(p.submit_and_read(ctx, enc)?.iter().map(|(_, d)| *d).sum()),
            None => {
                ctx.submit_checked("trace_erp", enc)?;
                None
            }
        };
        let words = gpu::readback_words(ctx, &color)?;
        let depth: Vec<f32> = bytemuck::pod_collect_to_vec(&gpu::readback(ctx, &depth, depth.size)?);
        let nflat: Vec<f32> = bytemuck::pod_collect_to_vec(&gpu::readback(ctx, &normal, normal.size)?);
        let render = Render {
            color: Raster { width, height, format: PixelFormat::Rgba8, words },
            depth,
            normal: nflat.chunks(3).map(|c| [c[0], c[1], c[2]]).collect(),
        };
        Ok((render, elapsed))
    }
}

fn check_size(width: u32, supersample: u32) -> Result<u32> {
    if width < 2 || !width.is_multiple_of(2) {
        bail!("trace_erp: width {width} must be even and at least 2");
    }
    if !(1..=8).contains(&supersample) {
        bail!("trace_erp: supersample {supersample} must be 1 to 8");
    }
    Ok(width / 2)
}

fn oriented_normal(t: &GpuTri, d: Vec3) -> Vec3 {
    let n = Vec3::from(t.e1).cross(Vec3::from(t.e2)).normalize();
    if n.dot(d) > 0.0 {
        -n
    } else {
        n
    }
}

fn shade(s: &SceneData, o: Vec3, d: Vec3) -> Vec3 {
    let Some(hit) = s.bvh.closest(o, d, 1e-4, 1e30) else {
        return Vec3::ZERO;
    };
    let tri = &s.bvh.tris[hit.tri as usize];
    let p = o + d * hit.t;
    let n = oriented_normal(tri, d);
    let m = &s.materials[tri.material as usize];
    let a = materials::albedo(m, p, n);
    if m.kind == materials::EMISSIVE {
        return a;
    }
    let mut c = a * AMBIENT;
    let pe = p + n * 1e-3;
    for light in s.lights {
        let to_l = light.pos - pe;
        let dist2 = to_l.dot(to_l);
        let dist = dist2.sqrt();
        let l = to_l / dist;
        let ndl = n.dot(l);
        let strength = light.intensity.max_element() / dist2;
        if ndl <= 0.0 || strength < LIGHT_CUTOFF {
            continue;
        }
        if s.bvh.occluded(pe, l, 1e-4, dist - 1e-3) {
            continue;
        }
        let mut contrib = a * ndl;
        if m.ks > 0.0 {
            let h = (l - d).normalize();
            contrib += Vec3::splat(m.ks * n.dot(h).max(0.0).powf(m.shininess));
        }
        c += light.intensity * contrib / dist2;
    }
    c
}

fn tonemap(c: Vec3) -> Vec3 {
    (Vec3::ONE - (-c * EXPOSURE).exp()).powf(1.0 / 2.2)
}

/// CPU reference, single-threaded.
pub fn cpu(s: &SceneData, pose: &Pose, width: u32, supersample: u32) -> Result<Render> {
    let height = check_size(width, supersample)?;
    let wc: Mat3 = pose.rotation.transpose().as_mat3();
    let center = pose.center().as_vec3();
    let (w, h) = (width as f32, height as f32);
    let n = (width * height) as usize;
    let mut out = Render { color: Raster::new(width, height, PixelFormat::Rgba8), depth: vec![0.0; n], normal: vec![[0.0; 3]; n] };
    let ss = supersample as f32;
    for y in 0..height {
        for x in 0..width {
            let mut acc = Vec3::ZERO;
            for sy in 0..supersample {
                for sx in 0..supersample {
                    let px = x as f32 + (sx as f32 + 0.5) / ss;
                    let py = y as f32 + (sy as f32 + 0.5) / ss;
                    acc += shade(s, center, wc * erp_bearing(px, py, w, h));
                }
            }
            let c = tonemap(acc / (ss * ss));
            let i = (y * width + x) as usize;
            out.color.words[i] = pack_rgba8([c.x, c.y, c.z, 1.0]);
            let d = wc * erp_bearing(x as f32 + 0.5, y as f32 + 0.5, w, h);
            if let Some(hit) = s.bvh.closest(center, d, 1e-4, 1e30) {
                out.depth[i] = hit.t;
                out.normal[i] = oriented_normal(&s.bvh.tris[hit.tri as usize], d).to_array();
            }
        }
    }
    Ok(out)
}
