//! `wgsl/texture_lod.wgsl`: the level of detail of each fragment's lookup,
//! from the pixel's solid angle, the hit's distance and incidence, and the
//! face's texel density (`face_footprints`); `cpu` is the reference. See
//! the shader for why it is isotropic and not from uv derivatives.

use super::raster::{Fragment, Lens};
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use crate::scene::camera::Pose;
use crate::scene::Mesh;
use anyhow::{bail, Result};
use glam::{Mat3, Vec3};
use std::f32::consts::{PI, TAU};

/// The shader's `MIN_COS`.
pub const MIN_COS: f32 = 0.0625;

/// Per face: its unit normal and its level-0 texels per square metre on a
/// `width x height` atlas (zero for a degenerate face, whose lookups then
/// stay at level 0).
pub fn face_footprints(mesh: &Mesh, face_uv: &[f32], width: u32, height: u32) -> Result<Vec<[f32; 4]>> {
    if face_uv.len() != 6 * mesh.faces.len() {
        bail!("texture_lod: {} uv values for {} faces", face_uv.len(), mesh.faces.len());
    }
    let n = mesh.vertices.len();
    if let Some(f) = mesh.faces.iter().find(|f| f.iter().any(|&v| v as usize >= n)) {
        bail!("texture_lod: face {f:?} refers to a vertex past the {n} the mesh has");
    }
    let texels = width as f64 * height as f64;
    Ok(mesh
        .faces
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let [a, b, c] = f.map(|v| mesh.vertices[v as usize].as_dvec3());
            let cross = (b - a).cross(c - a);
            let area = 0.5 * cross.length();
            let u = &face_uv[6 * i..6 * i + 6];
            let uv_area = 0.5 * ((u[2] - u[0]) as f64 * (u[5] - u[1]) as f64 - (u[4] - u[0]) as f64 * (u[3] - u[1]) as f64).abs();
            if area <= 1e-12 || !area.is_finite() {
                return [0.0; 4];
            }
            let nrm = (cross / (2.0 * area)).as_vec3();
            [nrm.x, nrm.y, nrm.z, (uv_area * texels / area) as f32]
        })
        .collect())
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub world_from_cam: [[f32; 4]; 3],
        pub lens: u32,
        pub width: u32,
        pub height: u32,
        pub n_faces: u32,
        pub intrinsics: [f32; 4],
    }
}

pub struct TextureLod;

impl Kernel for TextureLod {
    const SPEC: KernelSpec = KernelSpec {
        name: "texture_lod",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::ReadWrite],
        workgroup: None,
        bindings: &["frags", "faces", "lod"],
    };
    type Params = Params;
}

fn params(pose: &Pose, lens: &Lens, n_faces: usize) -> Result<Params> {
    lens.check()?;
    let (width, height) = lens.size();
    let (world_from_cam, code, intrinsics) = lens.shader_params(pose);
    Ok(Params { world_from_cam, lens: code, width, height, n_faces: n_faces as u32, intrinsics })
}

fn check(frags: &[Fragment], lens: &Lens) -> Result<()> {
    lens.check()?;
    let (w, h) = lens.size();
    if frags.len() != w as usize * h as usize {
        bail!("texture_lod: {} fragments for a {w}x{h} view", frags.len());
    }
    Ok(())
}

/// CPU reference: the level of detail per fragment (0 where no face, or a
/// face past `faces`, is seen).
pub fn cpu(frags: &[Fragment], faces: &[[f32; 4]], pose: &Pose, lens: &Lens) -> Result<Vec<f32>> {
    check(frags, lens)?;
    let (width, _) = lens.size();
    let wc: Mat3 = pose.rotation.transpose().as_mat3();
    Ok(frags
        .iter()
        .enumerate()
        .map(|(i, f)| {
            if f.face as usize >= faces.len() {
                return 0.0;
            }
            let ray = lens.ray(i as u32 % width, i as u32 / width);
            let omega = match lens {
                Lens::Erp { .. } | Lens::ErpRows { .. } => {
                    let full = lens.erp_rows().expect("a panorama").1;
                    (TAU / width as f32) * (PI / full as f32) * (1.0 - ray.y * ray.y).max(0.0).sqrt()
                }
                Lens::Pinhole(p) => ray.z * ray.z * ray.z / (p.fx as f32 * p.fy as f32).abs(),
            };
            let face = faces[f.face as usize];
            let cos_i = (wc * ray).dot(Vec3::new(face[0], face[1], face[2])).abs().max(MIN_COS);
            let texels = omega * f.t * f.t * face[3] / cos_i;
            0.5 * texels.max(1.0).log2()
        })
        .collect())
}

/// Record the levels of detail of the view whose fragments are in `frags`
/// into `lod` (f32 per pixel).
#[allow(clippy::too_many_arguments)]
pub fn encode(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    pose: &Pose,
    lens: &Lens,
    frags: &wgpu::Buffer,
    faces: &wgpu::Buffer,
    n_faces: usize,
    lod: &wgpu::Buffer,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    let p = params(pose, lens, n_faces)?;
    let n = p.width as u64 * p.height as u64;
    if lod.size() < n * 4 || frags.size() < n * 16 {
        bail!("texture_lod: buffers too small for {n} pixels");
    }
    ctx.dispatch::<TextureLod>(enc, &p, &[frags, faces, lod], Workgroups::for_items(n, 64), prof)?;
    Ok(())
}

/// `texture_lod` with upload and readback.
pub fn gpu(ctx: &GpuContext, frags: &[Fragment], faces: &[[f32; 4]], pose: &Pose, lens: &Lens) -> Result<Vec<f32>> {
    check(frags, lens)?;
    let fb = gpu::buffer::upload_array(ctx, "fragments", frags)?;
    let faces_b = gpu::buffer::upload_array(ctx, "face footprints", faces)?;
    let out = gpu::buffer::storage_zeroed(ctx, "lod", frags.len() as u64 * 4)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode(ctx, &mut enc, pose, lens, &fb, &faces_b, faces.len(), &out, None)?;
    ctx.submit_checked("texture_lod", enc)?;
    Ok(gpu::buffer::readback_array(ctx, &out)?)
}
