//! `wgsl/texture_bake.wgsl`: an atlas's texels coloured from the panoramas,
//! each texel from the view its face was given, unless the mesh hides the
//! texel's point from that view. Passes of labels follow one another (the
//! selected view first, then fallbacks), each writing only texels no
//! earlier pass could. One dispatch per view and pass, so only one panorama
//! is bound at a time. `cpu` is the reference (the same f32 surface point
//! and BVH shadow ray, then `resample::sample` on the f64 projection).

use super::raster::Fragment;
use crate::gpu::{self, Access, GpuBuffer, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use crate::raster::{PixelFormat, Raster};
use crate::resample::{sample, RasterDesc};
use crate::scene::bvh::{Bvh, GpuBvh};
use crate::scene::camera::{Erp, Pose};
use crate::scene::Mesh;
use anyhow::{bail, Result};

/// A face's label when no view sees it.
pub const NO_VIEW: u32 = u32::MAX;

/// A panorama to bake from: its pose and RGBA8 image (alpha is the mask
/// when `masked`).
#[derive(Clone, Copy)]
pub struct BakeView<'a> {
    pub pose: Pose,
    pub image: &'a Raster,
    pub masked: bool,
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub pose: [f32; 12],
        pub center: [f32; 3],
        pub n_tris: u32,
        pub src_desc: RasterDesc,
        pub n_texels: u32,
        pub view: u32,
        pub masked: u32,
        pub _pad: u32,
    }
}

pub struct TextureBake;

impl Kernel for TextureBake {
    const SPEC: KernelSpec = KernelSpec {
        name: "texture_bake",
        entry: "main",
        storage: &[
            Access::Read,
            Access::Read,
            Access::Read,
            Access::Read,
            Access::Texture,
            Access::Texture,
            Access::Read,
            Access::ReadWrite,
        ],
        workgroup: None,
        bindings: &["texel_frags", "faces", "vertices", "labels", "nodes", "tris", "src", "dst"],
    };
    type Params = Params;
}

fn check_mesh(mesh: &Mesh, frags: &[Fragment], labels: &[u32]) -> Result<()> {
    if labels.len() != mesh.faces.len() {
        bail!("texture_bake: {} labels for {} faces", labels.len(), mesh.faces.len());
    }
    if let Some(f) = frags.iter().find(|f| f.hit() && f.face as usize >= mesh.faces.len()) {
        bail!("texture_bake: a texel shows face {} of {}", f.face, mesh.faces.len());
    }
    let n = mesh.vertices.len();
    if mesh.faces.iter().flatten().any(|&v| v as usize >= n) {
        bail!("texture_bake: a face refers to a vertex past the {n} the mesh has");
    }
    Ok(())
}

fn check_views(labels: &[u32], views: &[BakeView]) -> Result<()> {
    if let Some(l) = labels.iter().find(|&&l| l != NO_VIEW && l as usize >= views.len()) {
        bail!("texture_bake: a face is labelled with view {l} of {}", views.len());
    }
    for v in views {
        if v.image.format != PixelFormat::Rgba8 || v.image.width != 2 * v.image.height {
            bail!("texture_bake: views must be 2:1 RGBA8 panoramas, got {}x{} {}", v.image.width, v.image.height, v.image.format);
        }
    }
    Ok(())
}

/// The texel's surface point, as the shader computes it.
fn point(mesh: &Mesh, f: &Fragment) -> glam::Vec3 {
    let [a, b, c] = mesh.faces[f.face as usize].map(|v| mesh.vertices[v as usize]);
    (1.0 - f.b1 - f.b2) * a + f.b1 * b + f.b2 * c
}

/// Whether the mesh hides `p` from `center`, as the shader tests it.
fn hidden(bvh: &Bvh, center: glam::Vec3, p: glam::Vec3) -> bool {
    let to_p = p - center;
    let dist = to_p.length();
    bvh.occluded(center, to_p / dist, 1e-4, dist * 0.999 - 1e-3)
}

/// CPU reference: RGBA per texel (alpha the mask's coverage; 0 where no
/// pass's view saw the texel), single-threaded. `bvh` is the mesh's
/// (`raster::mesh_bvh`).
pub fn cpu(mesh: &Mesh, bvh: &Bvh, frags: &[Fragment], passes: &[Vec<u32>], views: &[BakeView]) -> Result<Vec<[f32; 4]>> {
    for labels in passes {
        check_mesh(mesh, frags, labels)?;
        check_views(labels, views)?;
    }
    let rows: Vec<[f32; 12]> = views.iter().map(|v| v.pose.gpu_rows()).collect();
    let mut out = vec![[0.0f32; 4]; frags.len()];
    for labels in passes {
        for (f, o) in frags.iter().zip(out.iter_mut()) {
            if !f.hit() || labels[f.face as usize] == NO_VIEW || o[3] != 0.0 {
                continue;
            }
            let k = labels[f.face as usize] as usize;
            let (v, m) = (&views[k], &rows[k]);
            let p = point(mesh, f);
            if hidden(bvh, v.pose.center().as_vec3(), p) {
                continue;
            }
            let c = [0, 1, 2].map(|r| m[4 * r] * p.x + m[4 * r + 1] * p.y + m[4 * r + 2] * p.z + m[4 * r + 3]);
            let d = glam::DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64);
            let (x, y) = Erp::new(v.image.width, v.image.height).bearing_to_pixel(d);
            let s = sample::sample_erp(v.image, x, y, v.masked);
            *o = [s[0], s[1], s[2], if v.masked { s[3] } else { 1.0 }];
        }
    }
    Ok(out)
}

/// The mesh, its BVH and the atlas's texel fragments, uploaded once.
pub struct GpuBaker {
    frags: GpuBuffer,
    faces: GpuBuffer,
    vertices: GpuBuffer,
    bvh: GpuBvh,
    n_tris: u32,
    n_texels: u32,
    n_faces: usize,
}

impl GpuBaker {
    pub fn new(ctx: &GpuContext, mesh: &Mesh, bvh: &Bvh, frags: &[Fragment]) -> Result<Self> {
        check_mesh(mesh, frags, &vec![NO_VIEW; mesh.faces.len()])?;
        let verts: Vec<f32> = mesh.vertices.iter().flat_map(|v| v.to_array()).collect();
        Ok(Self {
            frags: gpu::buffer::upload_array(ctx, "texel fragments", frags)?,
            faces: gpu::buffer::upload_array(ctx, "faces", &mesh.faces.iter().flatten().copied().collect::<Vec<u32>>())?,
            vertices: gpu::buffer::upload_array(ctx, "vertices", &verts)?,
            bvh: bvh.upload(ctx)?,
            n_tris: bvh.tris.len() as u32,
            n_texels: frags.len() as u32,
            n_faces: mesh.faces.len(),
        })
    }

    /// Record view `index`'s dispatch for one pass's `labels` buffer: its
    /// texels into `dst` (4 f32 per texel).
    #[allow(clippy::too_many_arguments)]
    pub fn encode_view(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        index: u32,
        view: &BakeView,
        labels: &wgpu::Buffer,
        image: &wgpu::Buffer,
        band: [u32; 2],
        dst: &wgpu::Buffer,
        prof: Option<&mut Profiler>,
    ) -> Result<()> {
        let p = Params {
            pose: view.pose.gpu_rows(),
            center: view.pose.center().as_vec3().to_array(),
            n_tris: self.n_tris,
            src_desc: RasterDesc { band, ..RasterDesc::new(view.image.width, view.image.height) },
            n_texels: self.n_texels,
            view: index,
            masked: view.masked as u32,
            _pad: 0,
        };
        let s = [
            (&self.frags).into(),
            (&self.faces).into(),
            (&self.vertices).into(),
            labels.into(),
            (&self.bvh.nodes).into(),
            (&self.bvh.tris).into(),
            image.into(),
            dst.into(),
        ];
        ctx.dispatch_bound::<TextureBake>(enc, &Default::default(), &p, &s, Workgroups::for_items(self.n_texels as u64, 64), prof)?;
        Ok(())
    }

    /// Every pass and view in turn, with upload and readback: RGBA per texel.
    pub fn bake(&self, ctx: &GpuContext, passes: &[Vec<u32>], views: &[BakeView]) -> Result<Vec<[f32; 4]>> {
        self.bake_within(ctx, passes, views, ctx.max_binding_size())
    }

    /// [`Self::bake`] with panoramas bound at most `limit` bytes at a time:
    /// past it, in bands of rows (tests force them with a small limit).
    pub fn bake_within(&self, ctx: &GpuContext, passes: &[Vec<u32>], views: &[BakeView], limit: u64) -> Result<Vec<[f32; 4]>> {
        for labels in passes {
            if labels.len() != self.n_faces {
                bail!("texture_bake: {} labels for {} faces", labels.len(), self.n_faces);
            }
            check_views(labels, views)?;
        }
        let dst = gpu::buffer::storage_zeroed(ctx, "baked texels", self.n_texels as u64 * 16)?;
        // Passes outermost: a fallback must not take a texel before the
        // selected view of every face has had its go.
        for labels in passes {
            let lb = gpu::buffer::upload_array(ctx, "face labels", labels)?;
            for (k, v) in views.iter().enumerate().filter(|(k, _)| labels.contains(&(*k as u32))) {
                for (band, words) in crate::resample::banded("texture_bake", v.image, limit)? {
                    let img = gpu::upload_words(ctx, "bake panorama", words)?;
                    let mut enc = ctx.device.create_command_encoder(&Default::default());
                    self.encode_view(ctx, &mut enc, k as u32, v, &lb, &img, band, &dst, None)?;
                    ctx.submit_checked("texture_bake", enc)?;
                }
            }
        }
        Ok(gpu::buffer::readback_array(ctx, &dst)?)
    }
}
