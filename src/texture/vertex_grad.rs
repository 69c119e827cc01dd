//! `wgsl/texture_vertex_grad_fixed.wgsl`: how the texture's photometric
//! loss changes as each vertex of the mesh moves along its normal, gathered
//! on the GPU from a view's fragments, for refining the mesh through the
//! rasteriser.
//!
//! The per-pixel part is the pose gradient's (`pose_grad`): the fragment's
//! face stays, and where its ray meets the face's plane slides. Moving
//! corner `j` by `x` moves the hit, relative to the face, by `-b_j x`
//! (`b_j` its barycentric weight), which the face's barycentric duals carry
//! to the uv and K_d's lookup to the colour. Each vertex moves only along
//! its unit normal, so a vertex sums one number: `-b_j n_j . dL/dx` over
//! the pixels that see its faces, added as fixed-point integers
//! (`gpu::scatter`), the same bits whatever order the pixels run in.
//!
//! `cpu` is the reference of the sums, and `cpu_moved` renders the pixels
//! with the vertices moved, intersecting the fixed rays with the moved
//! faces in f64, for finite differences.

use super::pose_grad::{pixel_jacobian, SumOptions, ViewInputs};
use crate::gpu::scatter::{fixed_decode, fixed_sum};
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use crate::scene::Mesh;
use anyhow::{bail, Result};
use glam::{DVec3, Vec3};

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub n_pixels: u32,
        pub width: u32,
        pub height: u32,
        pub levels: u32,
        pub center: [f32; 3],
        pub lod_bias: f32,
        pub scale: f32,
        pub _pad: [u32; 3],
    }
}

pub struct TextureVertexGrad;

impl Kernel for TextureVertexGrad {
    const SPEC: KernelSpec = KernelSpec {
        name: "texture_vertex_grad_fixed",
        entry: "main",
        storage: &[
            Access::Read,
            Access::Read,
            Access::Read,
            Access::Read,
            Access::Read,
            Access::Read,
            Access::Read,
            Access::Read,
            Access::Read,
            Access::ReadWrite,
        ],
        workgroup: None,
        bindings: &["frags", "face_uv", "face_verts", "texels", "lod", "d_rgb", "planes", "face_ids", "normals", "fixed_sums"],
    };
    type Params = Params;
}

/// The mesh as the kernel reads it: each face's three vertex indices, and
/// each vertex's unit normal (area-weighted over its faces; zero where it
/// has none), the direction it moves along.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshInputs {
    pub face_ids: Vec<u32>,
    pub normals: Vec<f32>,
}

impl MeshInputs {
    pub fn new(mesh: &Mesh) -> Result<Self> {
        let n = mesh.vertices.len();
        let mut acc = vec![Vec3::ZERO; n];
        for f in &mesh.faces {
            if f.iter().any(|&v| v as usize >= n) {
                bail!("texture vertex gradient: face {f:?} refers to a vertex past the {n} the mesh has");
            }
            let [a, b, c] = f.map(|v| mesh.vertices[v as usize]);
            // The cross product's length is twice the area: area-weighted.
            let w = (b - a).cross(c - a);
            for &v in f {
                acc[v as usize] += w;
            }
        }
        Ok(Self {
            face_ids: mesh.faces.iter().flatten().copied().collect(),
            normals: acc.iter().flat_map(|v| v.normalize_or_zero().to_array()).collect(),
        })
    }

    pub fn vertices(&self) -> usize {
        self.normals.len() / 3
    }

    fn normal(&self, v: u32) -> Vec3 {
        Vec3::from_slice(&self.normals[3 * v as usize..3 * v as usize + 3])
    }

    fn check(&self, faces: usize) -> Result<()> {
        if self.face_ids.len() != 3 * faces || !self.normals.len().is_multiple_of(3) {
            bail!(
                "texture vertex gradient: {} vertex indices and {} normal values for {faces} faces",
                self.face_ids.len(),
                self.normals.len()
            );
        }
        if let Some(v) = self.face_ids.iter().find(|&&v| v as usize >= self.vertices()) {
            bail!("texture vertex gradient: a face refers to vertex {v} of {}", self.vertices());
        }
        Ok(())
    }
}

/// What the sums are taken with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GradOptions {
    /// The view's centre (world).
    pub center: Vec3,
    pub lod_bias: f32,
    /// The sums hold `scale` times the gradient, to keep the loss's small
    /// pixel gradients above the fixed point's step (2^-40); `gpu` and
    /// `cpu` divide it out.
    pub scale: f32,
}

impl GradOptions {
    fn sums(&self) -> SumOptions {
        SumOptions { center: self.center, lod_bias: self.lod_bias, l1_scale: 0.0, floor: 1.0 }
    }
}

/// Each pixel's adds, `(vertex, scale * value)`, as the kernel computes them in f32.
fn adds(v: &ViewInputs, m: &MeshInputs, o: &GradOptions) -> Vec<(u32, f32)> {
    let mut out = Vec::new();
    for i in (0..v.frags.len()).filter(|&i| v.counts(i)) {
        let Some(j) = pixel_jacobian(v, &o.sums(), i) else { continue };
        // dL/dx: the shift columns (3..6) of the pose Jacobian are the hit's motion.
        let dl = |c: usize| v.d_rgb[3 * i + c];
        let r = Vec3::from_array(std::array::from_fn(|k| (0..3).map(|c| dl(c) * j[c][3 + k]).sum()));
        let f = v.frags[i];
        let b = [1.0 - f.b1 - f.b2, f.b1, f.b2];
        for (k, &bk) in b.iter().enumerate() {
            let vert = m.face_ids[3 * f.face as usize + k];
            out.push((vert, -o.scale * bk * r.dot(m.normal(vert))));
        }
    }
    out
}

/// CPU reference of the kernel: the loss's gradient to each vertex's
/// offset along its normal.
pub fn cpu(v: &ViewInputs, m: &MeshInputs, o: &GradOptions) -> Result<Vec<f32>> {
    v.check()?;
    m.check(v.face_verts.len() / 9)?;
    let mut per: Vec<Vec<f32>> = vec![Vec::new(); m.vertices()];
    for (vert, a) in adds(v, m, o) {
        per[vert as usize].push(a);
    }
    Ok(per.into_iter().map(|a| fixed_sum(a) / o.scale).collect())
}

/// The pixels' diffuse colours with vertex `k` moved by `offsets[k]` along
/// its normal: each pixel's ray (from the centre through its fragment's
/// hit) meets its face moved, in f64; zeros where a pixel does not count.
pub fn cpu_moved(v: &ViewInputs, m: &MeshInputs, o: &GradOptions, offsets: &[f64]) -> Result<Vec<f64>> {
    v.check()?;
    m.check(v.face_verts.len() / 9)?;
    let c = o.center.as_dvec3();
    let mut out = vec![0.0; 3 * v.frags.len()];
    for i in (0..v.frags.len()).filter(|&i| v.counts(i)) {
        let f = v.frags[i];
        let (v0, e1, e2) = (v.corner(f.face, 0).as_dvec3(), v.corner(f.face, 1).as_dvec3(), v.corner(f.face, 2).as_dvec3());
        let d = (v0 + f.b1 as f64 * e1 + f.b2 as f64 * e2 - c).normalize();
        let moved: [DVec3; 3] = std::array::from_fn(|k| {
            let vert = m.face_ids[3 * f.face as usize + k];
            let p = [v0, v0 + e1, v0 + e2][k];
            p + offsets[vert as usize] * m.normal(vert).as_dvec3()
        });
        out[3 * i..3 * i + 3].copy_from_slice(&v.colour_where(i, moved, c, d, o.lod_bias));
    }
    Ok(out)
}

impl Params {
    /// The kernel's parameters for an `n`-pixel view on `chain`.
    pub fn new(n: u32, chain: &super::mip::MipChain, o: &GradOptions) -> Self {
        Params {
            n_pixels: n,
            width: chain.width,
            height: chain.height,
            levels: chain.levels,
            center: o.center.to_array(),
            lod_bias: o.lod_bias,
            scale: o.scale,
            _pad: [0; 3],
        }
    }
}

/// The GPU buffers of one view and the mesh, as `encode` binds them.
pub struct GpuInputs<'a> {
    pub view: super::pose_grad::GpuViewInputs<'a>,
    pub face_ids: &'a wgpu::Buffer,
    pub normals: &'a wgpu::Buffer,
}

/// Bytes of the fixed-point sums of `vertices` (two u32 words each).
pub fn sums_bytes(vertices: usize) -> u64 {
    (vertices as u64).max(1) * 8
}

/// Record adding an `n`-pixel view's gradient into `sums` (`sums_bytes`,
/// cleared by the caller before the first view it should hold).
pub fn encode(
    ctx: &GpuContext,
    enc: &mut wgpu::CommandEncoder,
    p: &Params,
    g: &GpuInputs,
    sums: &wgpu::Buffer,
    prof: Option<&mut Profiler>,
) -> Result<()> {
    if p.n_pixels == 0 {
        return Ok(());
    }
    let v = &g.view;
    let lod = v.lod.unwrap_or(v.frags);
    let binds = [v.frags, v.face_uv, v.face_verts, v.texels, lod, v.d_rgb, v.planes, g.face_ids, g.normals, sums];
    ctx.dispatch::<TextureVertexGrad>(enc, p, &binds, Workgroups(p.n_pixels.div_ceil(64) as u64), prof)?;
    Ok(())
}

/// The fixed-point sums as the gradient per vertex.
pub fn decode(words: &[u32], scale: f32) -> Vec<f32> {
    words.chunks_exact(2).map(|w| fixed_decode(w[0] as u64 | (w[1] as u64) << 32) / scale).collect()
}

/// The kernel on one view with upload and readback.
pub fn gpu(ctx: &GpuContext, v: &ViewInputs, m: &MeshInputs, o: &GradOptions) -> Result<Vec<f32>> {
    v.check()?;
    m.check(v.face_verts.len() / 9)?;
    let n = v.frags.len() as u32;
    if n == 0 || m.vertices() == 0 {
        return Ok(vec![0.0; m.vertices()]);
    }
    let buffers = super::pose_grad::ViewBuffers::upload(ctx, v)?;
    let ids = gpu::buffer::upload_array(ctx, "vertex-grad face ids", &m.face_ids)?;
    let normals = gpu::buffer::upload_array(ctx, "vertex-grad normals", &m.normals)?;
    let sums = gpu::buffer::storage_zeroed(ctx, "vertex-grad sums", sums_bytes(m.vertices()))?;
    let view = buffers.inputs();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    encode(ctx, &mut enc, &Params::new(n, &v.chain, o), &GpuInputs { view, face_ids: &ids, normals: &normals }, &sums, None)?;
    ctx.submit_checked("texture_vertex_grad_fixed", enc)?;
    let words = gpu::buffer::readback_array::<u32>(ctx, &sums)?;
    Ok(decode(&words, o.scale))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normals_are_area_weighted_and_bad_indices_refused() {
        // A face in z = 0 (area 0.5, facing -z) and two in x = 0 (area 1
        // each, facing +x): the vertex they share leans to the larger.
        let m = Mesh {
            vertices: vec![Vec3::ZERO, Vec3::Y, Vec3::X, Vec3::new(0.0, 0.0, 2.0), Vec3::new(0.0, 1.0, 2.0)],
            faces: vec![[0, 1, 2], [0, 1, 4], [0, 4, 3]],
        };
        let mi = MeshInputs::new(&m).unwrap();
        assert_eq!(mi.face_ids, vec![0, 1, 2, 0, 1, 4, 0, 4, 3]);
        let n0 = mi.normal(0);
        assert!((n0.length() - 1.0).abs() < 1e-6 && n0.x > 0.9 && n0.z < 0.0, "{n0}");
        assert_eq!(mi.normal(2), Vec3::NEG_Z);
        let bad = Mesh { vertices: vec![Vec3::ZERO], faces: vec![[0, 1, 2]] };
        assert!(MeshInputs::new(&bad).unwrap_err().to_string().contains("past the 1"));
        let unused = MeshInputs::new(&Mesh { vertices: vec![Vec3::ONE], faces: vec![] }).unwrap();
        assert_eq!(unused.normals, vec![0.0; 3]);
    }
}
