//! `wgsl/raster_mesh.wgsl`: which mesh face each pixel of a view sees, with
//! the hit's barycentrics and distance (nvdiffrast's `rasterize` output).
//! `cpu` is the reference: the same BVH traversal (`scene::bvh`) and
//! Moller-Trumbore arithmetic in f32.
//!
//! Pixels are cast as rays rather than triangles scanned, because an ERP
//! view's edges are curves. The texture is what gets optimised, not the
//! mesh, so no gradient flows through the visibility and a ray cast loses
//! nothing against a rasteriser with antialiasing gradients.

use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use crate::resample::{tiles, TILE};
use crate::scene::bvh::{Bvh, GpuBvh, GpuTri};
use crate::scene::camera::{erp, Pinhole, Pose};
use crate::scene::Mesh;
use crate::scene::Tri;
use anyhow::{bail, Result};
use glam::{Mat3, Vec3};

/// A pixel's face, for none.
pub const NO_FACE: u32 = u32::MAX;

/// What a pixel sees: `face` (`NO_FACE` for nothing) and the hit point
/// `(1 - b1 - b2) * v0 + b1 * v1 + b2 * v2` at distance `t` along the unit ray.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Fragment {
    pub face: u32,
    pub b1: f32,
    pub b2: f32,
    pub t: f32,
}

impl Fragment {
    pub const EMPTY: Fragment = Fragment { face: NO_FACE, b1: 0.0, b2: 0.0, t: 0.0 };

    pub fn hit(&self) -> bool {
        self.face != NO_FACE
    }
}

/// How a view's pixels map to rays in its camera frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Lens {
    /// A full panorama, `width x width / 2`.
    Erp {
        width: u32,
    },
    /// Rows `first .. first + rows` of a `width x width / 2` panorama: a
    /// band of one too large for a storage binding (`Lens::row_bands`).
    ErpRows {
        width: u32,
        first: u32,
        rows: u32,
    },
    Pinhole(Pinhole),
}

impl Lens {
    pub fn size(&self) -> (u32, u32) {
        match *self {
            Lens::Erp { width } => (width, width / 2),
            Lens::ErpRows { width, rows, .. } => (width, rows),
            Lens::Pinhole(p) => (p.width, p.height),
        }
    }

    /// A panorama's (or band's) first row and the whole panorama's height;
    /// `None` for a pinhole view.
    pub fn erp_rows(&self) -> Option<(u32, u32)> {
        match *self {
            Lens::Erp { width } => Some((0, width / 2)),
            Lens::ErpRows { width, first, .. } => Some((first, width / 2)),
            Lens::Pinhole(_) => None,
        }
    }

    /// The view as bands of whole rows whose per-pixel buffers of
    /// `bytes_per_pixel` stay within `limit` bytes, each with its first
    /// row: the view itself when it fits (a pinhole view always does: its
    /// size is the caller's), else `ErpRows` bands of a panorama.
    pub fn row_bands(&self, bytes_per_pixel: u64, limit: u64) -> Result<Vec<(u32, Lens)>> {
        let (w, h) = self.size();
        let Lens::Erp { width } = *self else { return Ok(vec![(0, *self)]) };
        if w as u64 * h as u64 * bytes_per_pixel <= limit {
            return Ok(vec![(0, *self)]);
        }
        let rows = limit / (w as u64 * bytes_per_pixel);
        if rows == 0 {
            bail!("a row of a {w}-wide panorama at {bytes_per_pixel} bytes a pixel is more than this GPU's {limit}-byte storage binding");
        }
        let rows = rows.min(h as u64) as u32;
        Ok((0..h).step_by(rows as usize).map(|first| (first, Lens::ErpRows { width, first, rows: rows.min(h - first) })).collect())
    }

    /// The same view with `k` times the pixels along each side, pixel
    /// `(x, y)` of this one covering `k x k` pixels of that one.
    pub fn scaled(&self, k: u32) -> Result<Lens> {
        let big = |v: u32| v.checked_mul(k).ok_or_else(|| anyhow::anyhow!("a {v}-pixel side times {k} overflows"));
        Ok(match *self {
            Lens::Erp { width } => Lens::Erp { width: big(width)? },
            Lens::ErpRows { width, first, rows } => Lens::ErpRows { width: big(width)?, first: big(first)?, rows: big(rows)? },
            Lens::Pinhole(p) => {
                let f = k as f64;
                Lens::Pinhole(Pinhole {
                    width: big(p.width)?,
                    height: big(p.height)?,
                    fx: p.fx * f,
                    fy: p.fy * f,
                    cx: p.cx * f,
                    cy: p.cy * f,
                })
            }
        })
    }

    pub(crate) fn check(&self) -> Result<()> {
        let (w, h) = self.size();
        if let Lens::Erp { width } | Lens::ErpRows { width, .. } = self {
            if *width < 2 || !width.is_multiple_of(2) {
                bail!("raster_mesh: ERP width {width} must be even and at least 2");
            }
        }
        if let Lens::ErpRows { width, first, rows } = *self {
            if first as u64 + rows as u64 > (width / 2) as u64 {
                bail!("raster_mesh: rows {first}..{} are past the {} of a {width}-wide panorama", first as u64 + rows as u64, width / 2);
            }
        }
        if w == 0 || h == 0 {
            bail!("raster_mesh: a {w}x{h} view has no pixels");
        }
        if let Lens::Pinhole(p) = self {
            if !(p.fx.is_finite() && p.fy.is_finite() && p.fx != 0.0 && p.fy != 0.0) {
                bail!("raster_mesh: focal lengths {} and {} must be finite and non-zero", p.fx, p.fy);
            }
        }
        Ok(())
    }

    /// What `wgsl/common/lens.wgsl` reads, as the kernels' params lay it
    /// out: world_from_cam's columns (each padded to four), the lens code
    /// (0 ERP, 1 pinhole) and its intrinsics: the panorama's first row and
    /// whole height, or the pinhole's fx, fy, cx, cy.
    pub(crate) fn shader_params(&self, pose: &Pose) -> ([[f32; 4]; 3], u32, [f32; 4]) {
        let wc = pose.rotation.transpose().as_mat3();
        let col = |v: Vec3| [v.x, v.y, v.z, 0.0];
        let (code, intrinsics) = match self {
            Lens::Erp { .. } | Lens::ErpRows { .. } => {
                let (first, height) = self.erp_rows().expect("a panorama");
                (0, [first as f32, height as f32, 0.0, 0.0])
            }
            Lens::Pinhole(p) => (1, [p.fx as f32, p.fy as f32, p.cx as f32, p.cy as f32]),
        };
        ([col(wc.x_axis), col(wc.y_axis), col(wc.z_axis)], code, intrinsics)
    }

    /// The shader's camera-frame ray through the centre of pixel `(x, y)`.
    pub(crate) fn ray(&self, x: u32, y: u32) -> Vec3 {
        let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
        match *self {
            Lens::Erp { width } | Lens::ErpRows { width, .. } => {
                let (first, height) = self.erp_rows().expect("a panorama");
                erp::bearing_f32(px, py + first as f32, width as f32, height as f32)
            }
            Lens::Pinhole(p) => Vec3::new((px - p.cx as f32) / p.fx as f32, (py - p.cy as f32) / p.fy as f32, 1.0).normalize(),
        }
    }
}

/// A view's fragments, row-major.
pub struct Fragments {
    pub width: u32,
    pub height: u32,
    pub frags: Vec<Fragment>,
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub world_from_cam: [[f32; 4]; 3],
        pub center: [f32; 3],
        pub lens: u32,
        pub intrinsics: [f32; 4],
        pub width: u32,
        pub height: u32,
        pub n_tris: u32,
        pub tiles_x: u32,
        pub tiles_per_layer: u32,
        pub _pad: [u32; 3],
    }
}

pub struct RasterMesh;

impl Kernel for RasterMesh {
    const SPEC: KernelSpec = KernelSpec {
        name: "raster_mesh",
        entry: "main",
        storage: &[Access::Texture, Access::Texture, Access::ReadWrite],
        workgroup: Some([TILE, TILE, 1]),
        bindings: &["nodes", "tris", "frags"],
    };
    type Params = Params;
}

/// The mesh's BVH, each triangle carrying its face index where the scene
/// tracer keeps a material.
pub fn mesh_bvh(mesh: &Mesh) -> Result<Bvh> {
    let n = mesh.vertices.len();
    if let Some(f) = mesh.faces.iter().find(|f| f.iter().any(|&v| v as usize >= n)) {
        bail!("raster_mesh: face {f:?} refers to a vertex past the {n} the mesh has");
    }
    if mesh.faces.len() >= NO_FACE as usize {
        bail!("raster_mesh: {} faces are more than a u32 face id can name", mesh.faces.len());
    }
    let tris: Vec<Tri> =
        mesh.faces.iter().enumerate().map(|(i, f)| Tri { v: f.map(|v| mesh.vertices[v as usize]), material: i as u32 }).collect();
    Ok(Bvh::build(&tris))
}

/// The mesh uploaded once, rasterised from many views.
pub struct GpuMesh {
    bvh: GpuBvh,
    n_tris: u32,
}

impl GpuMesh {
    pub fn upload(ctx: &GpuContext, bvh: &Bvh) -> Result<Self> {
        Ok(Self { bvh: bvh.upload(ctx)?, n_tris: bvh.tris.len() as u32 })
    }

    fn params(&self, pose: &Pose, lens: &Lens) -> Params {
        let (width, height) = lens.size();
        let (tiles_x, tiles_per_layer) = tiles(width, height);
        let (world_from_cam, code, intrinsics) = lens.shader_params(pose);
        Params {
            world_from_cam,
            center: pose.center().as_vec3().to_array(),
            lens: code,
            intrinsics,
            width,
            height,
            n_tris: self.n_tris,
            tiles_x,
            tiles_per_layer,
            _pad: [0; 3],
        }
    }

    /// Record the rasterisation into `frags` (a `Fragment` per pixel).
    pub fn encode(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        pose: &Pose,
        lens: &Lens,
        frags: &wgpu::Buffer,
        prof: Option<&mut Profiler>,
    ) -> Result<()> {
        lens.check()?;
        let p = self.params(pose, lens);
        let binds = [(&self.bvh.nodes).into(), (&self.bvh.tris).into(), frags.into()];
        ctx.dispatch_bound::<RasterMesh>(enc, &Default::default(), &p, &binds, Workgroups(p.tiles_per_layer as u64), prof)?;
        Ok(())
    }

    /// Rasterise one view, with upload and readback.
    pub fn rasterize(&self, ctx: &GpuContext, pose: &Pose, lens: &Lens) -> Result<Fragments> {
        lens.check()?;
        let (width, height) = lens.size();
        let out = gpu::buffer::storage_zeroed(ctx, "fragments", width as u64 * height as u64 * 16)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.encode(ctx, &mut enc, pose, lens, &out, None)?;
        ctx.submit_checked("raster_mesh", enc)?;
        Ok(Fragments { width, height, frags: gpu::buffer::readback_array(ctx, &out)? })
    }
}

/// Barycentrics of the hit of `o + t d` on `tri`, as the shader computes them.
fn barycentrics(o: Vec3, d: Vec3, tri: &GpuTri) -> (f32, f32) {
    let (e1, e2) = (Vec3::from(tri.e1), Vec3::from(tri.e2));
    let p = d.cross(e2);
    let inv = 1.0 / e1.dot(p);
    let s = o - Vec3::from(tri.v0);
    (s.dot(p) * inv, d.dot(s.cross(e1)) * inv)
}

/// CPU reference, single-threaded.
pub fn cpu(bvh: &Bvh, pose: &Pose, lens: &Lens) -> Result<Fragments> {
    lens.check()?;
    let (width, height) = lens.size();
    let wc: Mat3 = pose.rotation.transpose().as_mat3();
    let o = pose.center().as_vec3();
    let mut frags = Vec::with_capacity(width as usize * height as usize);
    for y in 0..height {
        for x in 0..width {
            let d = wc * lens.ray(x, y);
            frags.push(match bvh.closest(o, d, 1e-4, 1e30) {
                None => Fragment::EMPTY,
                Some(hit) => {
                    let tri = &bvh.tris[hit.tri as usize];
                    let (b1, b2) = barycentrics(o, d, tri);
                    Fragment { face: tri.material, b1, b2, t: hit.t }
                }
            });
        }
    }
    Ok(Fragments { width, height, frags })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scaled_lens_covers_each_pixel_with_k_by_k_finer_ones() {
        // A pinhole's ray through pixel (x, y)'s centre is the mean of the
        // rays through its k x k finer pixels' centres (the map from pixel
        // to z = 1 plane is affine); an ERP panorama is a linear map of
        // angles, so the same holds for longitude and latitude.
        let p = Pinhole::from_fov(7, 5, 1.3);
        for k in [2u32, 3] {
            let Lens::Pinhole(f) = Lens::Pinhole(p).scaled(k).unwrap() else { panic!("a pinhole stays one") };
            assert_eq!((f.width, f.height), (7 * k, 5 * k));
            for (x, y) in [(0u32, 0u32), (6, 4), (3, 2)] {
                let want = p.unproject(x as f64 + 0.5, y as f64 + 0.5);
                let mut mean = glam::DVec3::ZERO;
                for sy in 0..k {
                    for sx in 0..k {
                        mean += f.unproject((x * k + sx) as f64 + 0.5, (y * k + sy) as f64 + 0.5);
                    }
                }
                mean /= (k * k) as f64;
                assert!((mean - want).length() < 1e-12, "k {k}, pixel ({x}, {y}): {mean} vs {want}");
            }
        }
        assert_eq!(Lens::Erp { width: 64 }.scaled(2).unwrap().size(), (128, 64));
        assert!(matches!(
            Lens::ErpRows { width: 64, first: 3, rows: 5 }.scaled(2).unwrap(),
            Lens::ErpRows { width: 128, first: 6, rows: 10 }
        ));
        assert!(Lens::Erp { width: u32::MAX - 1 }.scaled(2).is_err());
    }
}
