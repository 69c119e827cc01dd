//! Marching cubes on the GPU: `wgsl/mc_classify.wgsl`, `wgsl/mc_vertices.wgsl`
//! and `wgsl/mc_triangles.wgsl`, compacted by the prefix sums of
//! `gpu::scan`, with a CPU reference (`cpu`) that the kernel tests compare
//! against.
//!
//! Welding by edge ownership (as in Kaolin): each grid point owns the edges
//! to its +x, +y and +z neighbours, and the vertex of a crossed edge is
//! written once, by its owner. Cells name vertices by owner and rank, so the
//! mesh comes out welded with no hashing. The case table (`mc_table`)
//! resolves ambiguous faces from the face's signs alone, so neighbouring
//! cells agree and a closed level set gives a closed, consistently oriented
//! mesh.
//!
//! Large grids are cut into slabs along z that overlap by one layer of
//! points; the shared layer's x and y edges appear in both slabs and are
//! welded on the host (`Welder`), so the result is the same mesh as one pass
//! (with vertices in another order).

use super::mc_table::{self, CASE_WORDS, EDGES};
use crate::gpu::{buffer, scan, Access, GpuContext, Kernel, KernelSpec, Profiler, Workgroups};
use crate::scene::Mesh;
use anyhow::{bail, Result};
use glam::Vec3;

/// Samples of a scalar field on a regular grid. Point `(x, y, z)` is at
/// `origin + spacing * (x, y, z)` and its value is
/// `values[x + nx * (y + ny * z)]`.
#[derive(Clone, Debug)]
pub struct Grid {
    pub dims: [u32; 3],
    pub origin: Vec3,
    pub spacing: f32,
    pub values: Vec<f32>,
}

impl Grid {
    /// Sample `f` at every grid point (for analytic fields and tests).
    pub fn sample(dims: [u32; 3], origin: Vec3, spacing: f32, f: impl Fn(Vec3) -> f32) -> Self {
        let mut values = Vec::with_capacity(dims.iter().map(|&d| d as usize).product());
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    values.push(f(origin + spacing * Vec3::new(x as f32, y as f32, z as f32)));
                }
            }
        }
        Self { dims, origin, spacing, values }
    }

    pub fn len(&self) -> usize {
        self.dims.iter().map(|&d| d as usize).product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn check(&self) -> Result<()> {
        if self.values.len() != self.len() {
            bail!("marching cubes: a {:?} grid needs {} values, got {}", self.dims, self.len(), self.values.len());
        }
        if !(self.spacing > 0.0 && self.spacing.is_finite()) {
            bail!("marching cubes: grid spacing must be positive and finite, got {}", self.spacing);
        }
        if let Some(i) = self.values.iter().position(|v| v.is_nan()) {
            bail!("marching cubes: grid value {i} is NaN");
        }
        Ok(())
    }

    /// Layers `z0..=z1` as a grid of their own.
    fn slab(&self, z0: u32, z1: u32) -> Grid {
        let layer = (self.dims[0] * self.dims[1]) as usize;
        Grid {
            dims: [self.dims[0], self.dims[1], z1 - z0 + 1],
            // The whole grid's origin: the kernels add the slab's first
            // layer as an integer, so a vertex on the shared layer comes out
            // bit-identical from both slabs.
            origin: self.origin,
            spacing: self.spacing,
            values: self.values[z0 as usize * layer..(z1 as usize + 1) * layer].to_vec(),
        }
    }
}

crate::uniform! {
    /// The uniform shared by the three kernels (`wgsl/common/mc_grid.wgsl`).
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Params {
        pub dims: [u32; 3],
        pub n: u32,
        pub origin: [f32; 3],
        pub spacing: f32,
        pub level: f32,
        /// Layer of the whole grid where this slab starts.
        pub z0: u32,
        pub _pad: [u32; 2],
    }
}

pub struct McClassify;
pub struct McVertices;
pub struct McTriangles;

impl Kernel for McClassify {
    const SPEC: KernelSpec = KernelSpec {
        name: "mc_classify",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::ReadWrite, Access::ReadWrite, Access::ReadWrite],
        workgroup: None,
        bindings: &["values", "table", "info", "vertex_counts", "triangle_counts"],
    };
    type Params = Params;
}

impl Kernel for McVertices {
    const SPEC: KernelSpec = KernelSpec {
        name: "mc_vertices",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::Read, Access::ReadWrite],
        workgroup: None,
        bindings: &["values", "info", "vertex_offsets", "positions"],
    };
    type Params = Params;
}

impl Kernel for McTriangles {
    const SPEC: KernelSpec = KernelSpec {
        name: "mc_triangles",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::Read, Access::Read, Access::ReadWrite],
        workgroup: None,
        bindings: &["table", "info", "vertex_offsets", "triangle_offsets", "triangles"],
    };
    type Params = Params;
}

/// Options of `gpu`.
#[derive(Clone, Copy, Debug)]
pub struct McOptions {
    pub level: f32,
    /// Most grid points per slab (also capped by the binding limit).
    pub max_points_per_slab: usize,
}

impl Default for McOptions {
    fn default() -> Self {
        Self { level: 0.0, max_points_per_slab: 1 << 24 }
    }
}

fn owned_flags(g: &Grid, i: usize, level: f32) -> u32 {
    let [nx, ny, nz] = g.dims.map(|d| d as usize);
    let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
    let inside = |j: usize| g.values[j] < level;
    let here = inside(i);
    let mut f = 0;
    if x + 1 < nx && inside(i + 1) != here {
        f |= 1;
    }
    if y + 1 < ny && inside(i + nx) != here {
        f |= 2;
    }
    if z + 1 < nz && inside(i + nx * ny) != here {
        f |= 4;
    }
    f
}

fn cell_case(g: &Grid, i: usize, level: f32) -> Option<usize> {
    let [nx, ny, nz] = g.dims.map(|d| d as usize);
    let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
    if x + 1 >= nx || y + 1 >= ny || z + 1 >= nz {
        return None;
    }
    let mut c = 0;
    for k in 0..8 {
        let j = i + (k & 1) + nx * ((k >> 1) & 1) + nx * ny * ((k >> 2) & 1);
        if g.values[j] < level {
            c |= 1 << k;
        }
    }
    Some(c)
}

/// CPU reference: the same passes as the kernels, single-threaded, giving
/// the same vertex and triangle order.
pub fn cpu(g: &Grid, level: f32) -> Result<Mesh> {
    g.check()?;
    let table = mc_table::table();
    let n = g.len();
    let [nx, ny, _] = g.dims.map(|d| d as usize);
    let flags: Vec<u32> = (0..n).map(|i| owned_flags(g, i, level)).collect();
    let mut offsets = Vec::with_capacity(n);
    let mut mesh = Mesh::default();
    let steps = [1, nx, nx * ny];
    for (i, &f) in flags.iter().enumerate() {
        offsets.push(mesh.vertices.len() as u32);
        let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
        let p = Vec3::new(x as f32, y as f32, z as f32);
        for (a, &step) in steps.iter().enumerate() {
            if f & (1 << a) != 0 {
                let (f0, f1) = (g.values[i], g.values[i + step]);
                let t = ((level - f0) / (f1 - f0)).clamp(0.0, 1.0);
                let mut q = p;
                q[a] += t;
                mesh.vertices.push(g.origin + g.spacing * q);
            }
        }
    }
    for i in 0..n {
        let Some(c) = cell_case(g, i, level) else { continue };
        for t in &table.triangles[c] {
            mesh.faces.push(t.map(|e| {
                let (lo, hi) = EDGES[e as usize];
                let owner = i + (lo as usize & 1) + nx * ((lo as usize >> 1) & 1) + nx * ny * ((lo as usize >> 2) & 1);
                let axis = (lo ^ hi).trailing_zeros();
                offsets[owner] + (flags[owner] & ((1 << axis) - 1)).count_ones()
            }));
        }
    }
    Ok(mesh)
}

/// One slab's buffers on the GPU: the counting pass (classify + two scans)
/// and, once the totals are known, the emitting pass (vertices +
/// triangles). Split so that `bench` can time each pass's kernels.
pub struct GpuSlab {
    params: Params,
    groups: Workgroups,
    values: buffer::GpuBuffer,
    info: buffer::GpuBuffer,
    vertex_offsets: buffer::GpuBuffer,
    triangle_offsets: buffer::GpuBuffer,
    outputs: Option<(buffer::GpuBuffer, buffer::GpuBuffer)>,
}

impl GpuSlab {
    /// Upload a slab starting at layer `z0` of the whole grid.
    pub fn new(ctx: &GpuContext, g: &Grid, z0: u32, level: f32) -> Result<Self> {
        let n = g.len() as u32;
        let params = Params { dims: g.dims, n, origin: g.origin.to_array(), spacing: g.spacing, level, z0, _pad: [0; 2] };
        let group = ctx.pipeline::<McClassify>()?.group_size();
        Ok(Self {
            params,
            groups: Workgroups::for_items(n as u64, group),
            values: buffer::upload_array(ctx, "mc values", &g.values)?,
            info: buffer::storage_zeroed(ctx, "mc info", n as u64 * 4)?,
            // One word past the end: after the exclusive scan it holds the total.
            vertex_offsets: buffer::storage_zeroed(ctx, "mc vertex offsets", (n as u64 + 1) * 4)?,
            triangle_offsets: buffer::storage_zeroed(ctx, "mc triangle offsets", (n as u64 + 1) * 4)?,
            outputs: None,
        })
    }

    /// Record classification and both scans (idempotent: it rewrites the
    /// counts it scans). Returns scratch buffers to keep until submitted.
    pub fn encode_count(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        table: &buffer::GpuBuffer,
        mut prof: Option<&mut Profiler>,
    ) -> Result<Vec<buffer::GpuBuffer>> {
        let n = self.params.n;
        let s = [&*self.values, table, &self.info, &self.vertex_offsets, &self.triangle_offsets];
        ctx.dispatch::<McClassify>(enc, &self.params, &s, self.groups, prof.as_deref_mut())?;
        let mut keep = scan::encode_exclusive(ctx, enc, &self.vertex_offsets, n + 1, prof.as_deref_mut())?;
        keep.extend(scan::encode_exclusive(ctx, enc, &self.triangle_offsets, n + 1, prof)?);
        Ok(keep)
    }

    /// Vertex and triangle totals (after `encode_count` was submitted).
    pub fn totals(&self, ctx: &GpuContext) -> Result<(u32, u32)> {
        let n = self.params.n as u64;
        let last = |b: &buffer::GpuBuffer| -> Result<u32> {
            let w = buffer::readback(ctx, b, (n + 1) * 4)?;
            Ok(u32::from_le_bytes(w[n as usize * 4..].try_into().expect("4 bytes")))
        };
        Ok((last(&self.vertex_offsets)?, last(&self.triangle_offsets)?))
    }

    /// Allocate outputs for `nv` vertices and `nt` triangles.
    pub fn allocate(&mut self, ctx: &GpuContext, nv: u32, nt: u32) -> Result<()> {
        self.outputs = Some((
            buffer::storage_zeroed(ctx, "mc positions", nv as u64 * 12)?,
            buffer::storage_zeroed(ctx, "mc triangles", nt as u64 * 12)?,
        ));
        Ok(())
    }

    /// Record the vertex and triangle kernels (after `allocate`).
    pub fn encode_emit(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        table: &buffer::GpuBuffer,
        mut prof: Option<&mut Profiler>,
    ) -> Result<()> {
        let (positions, triangles) = self.outputs.as_ref().expect("allocate before encode_emit");
        let (v, i, vo, to) = (&*self.values, &*self.info, &*self.vertex_offsets, &*self.triangle_offsets);
        ctx.dispatch::<McVertices>(enc, &self.params, &[v, i, vo, positions], self.groups, prof.as_deref_mut())?;
        ctx.dispatch::<McTriangles>(enc, &self.params, &[table, i, vo, to, triangles], self.groups, prof)?;
        Ok(())
    }

    fn read_mesh(&self, ctx: &GpuContext) -> Result<Mesh> {
        let (positions, triangles) = self.outputs.as_ref().expect("allocate before read_mesh");
        let p: Vec<f32> = buffer::readback_array(ctx, positions)?;
        let t: Vec<u32> = buffer::readback_array(ctx, triangles)?;
        Ok(Mesh {
            vertices: p.chunks_exact(3).map(|v| Vec3::new(v[0], v[1], v[2])).collect(),
            faces: t.chunks_exact(3).map(|f| [f[0], f[1], f[2]]).collect(),
        })
    }
}

/// One slab (starting at layer `z0` of the whole grid) through the three
/// kernels; vertices and triangles in the kernels' order (point-major, then
/// +x, +y, +z).
pub fn gpu_slab(ctx: &GpuContext, g: &Grid, z0: u32, level: f32, table: &buffer::GpuBuffer) -> Result<Mesh> {
    if g.is_empty() {
        return Ok(Mesh::default());
    }
    let mut slab = GpuSlab::new(ctx, g, z0, level)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let _keep = slab.encode_count(ctx, &mut enc, table, None)?;
    ctx.submit_checked("mc_classify", enc)?;
    let (nv, nt) = slab.totals(ctx)?;
    if nt == 0 {
        // Vertices without triangles happen only on the grid's boundary
        // faces, which no cell spans; none are kept.
        return Ok(Mesh::default());
    }
    slab.allocate(ctx, nv, nt)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    slab.encode_emit(ctx, &mut enc, table, None)?;
    ctx.submit_checked("mc_vertices + mc_triangles", enc)?;
    slab.read_mesh(ctx)
}

/// The case table as a GPU buffer (`CaseTable::words`).
pub fn upload_table(ctx: &GpuContext) -> Result<buffer::GpuBuffer> {
    let words = mc_table::table().words();
    debug_assert_eq!(words.len(), 256 * CASE_WORDS);
    Ok(buffer::upload_words(ctx, "mc table", &words)?)
}

/// Layers per slab so that a slab holds at most `max_points` points and its
/// largest buffer (values, info, offsets) fits one binding.
fn slab_layers(g: &Grid, max_points: usize, max_binding: u64) -> u32 {
    let layer = (g.dims[0] as u64 * g.dims[1] as u64).max(1);
    let by_binding = (max_binding / 4).saturating_sub(1) / layer;
    let by_option = max_points as u64 / layer;
    by_binding.min(by_option).clamp(2, g.dims[2].max(2) as u64) as u32
}

/// Marching cubes of `g` at `o.level`, in slabs along z, welded.
pub fn gpu(ctx: &GpuContext, g: &Grid, o: &McOptions) -> Result<Mesh> {
    g.check()?;
    if g.dims.iter().any(|&d| d < 2) {
        return Ok(Mesh::default());
    }
    let layer = g.dims[0] as u64 * g.dims[1] as u64;
    if 2 * layer * 4 > ctx.max_binding_size() {
        bail!(
            "marching cubes: one {}x{} layer of the grid does not fit the GPU's {} MiB binding limit; use a coarser grid",
            g.dims[0],
            g.dims[1],
            ctx.max_binding_size() >> 20
        );
    }
    let table = upload_table(ctx)?;
    let layers = slab_layers(g, o.max_points_per_slab, ctx.max_binding_size());
    let mut welder = Welder::default();
    let mut z0 = 0;
    loop {
        let z1 = (z0 + layers - 1).min(g.dims[2] - 1);
        let slab = g.slab(z0, z1);
        let part = gpu_slab(ctx, &slab, z0, o.level, &table)?;
        welder.add(&slab, o.level, part, z1 + 1 == g.dims[2]);
        if z1 + 1 >= g.dims[2] {
            break;
        }
        z0 = z1;
    }
    Ok(welder.mesh)
}

/// Joins slabs that share their boundary layer of points.
#[derive(Default)]
struct Welder {
    mesh: Mesh,
    /// Global ids of the previous slab's top-layer vertices (its +x and +y
    /// edges), in point order.
    top: Vec<u32>,
}

impl Welder {
    fn add(&mut self, slab: &Grid, level: f32, part: Mesh, last: bool) {
        let layer = (slab.dims[0] * slab.dims[1]) as usize;
        let mut remap = Vec::with_capacity(part.vertices.len());
        let mut local = 0usize;
        let have_top = !self.top.is_empty();
        let mut top = self.top.iter();
        let fresh = |mesh: &mut Mesh, v: Vec3| {
            mesh.vertices.push(v);
            mesh.vertices.len() as u32 - 1
        };
        // Bottom layer: its x/y vertices are the previous slab's top ones.
        if part.vertices.is_empty() {
            self.top.clear();
            return;
        }
        for i in 0..layer {
            let f = owned_flags(slab, i, level);
            for a in 0..3 {
                if f & (1 << a) == 0 {
                    continue;
                }
                let id = match (a < 2, have_top) {
                    (true, true) => *top.next().expect("same layer, same edges"),
                    _ => fresh(&mut self.mesh, part.vertices[local]),
                };
                remap.push(id);
                local += 1;
            }
        }
        for v in &part.vertices[local..] {
            remap.push(fresh(&mut self.mesh, *v));
        }
        self.mesh.faces.extend(part.faces.iter().map(|f| f.map(|i| remap[i as usize])));
        // The top layer has no +z edges inside the slab: its vertices are the
        // slab's last ones, in point order.
        let top_count: usize =
            if last { 0 } else { (slab.len() - layer..slab.len()).map(|i| owned_flags(slab, i, level).count_ones() as usize).sum() };
        self.top = remap[remap.len() - top_count..].to_vec();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn welded_sphere_from_the_cpu_reference_is_closed() {
        let g = Grid::sample([17, 15, 13], Vec3::splat(-1.0), 2.0 / 12.0, |p| p.length() - 0.8);
        let m = cpu(&g, 0.0).unwrap();
        assert!(!m.faces.is_empty());
        let t = super::super::mesh::topology(&m);
        assert_eq!(t.boundary_edges, 0);
        assert_eq!(t.non_manifold_edges, 0);
        assert_eq!(t.inconsistent_edges, 0);
        assert_eq!(t.components, 1);
        // Euler characteristic of a sphere.
        assert_eq!(m.vertices.len() as i64 - t.edges as i64 + m.faces.len() as i64, 2);
        assert!(super::super::mesh::signed_volume(&m) > 0.0);
    }

    #[test]
    fn bad_grids_are_refused_with_a_reason() {
        let mut g = Grid::sample([3, 3, 3], Vec3::ZERO, 1.0, |p| p.x - 1.0);
        g.values.pop();
        assert!(cpu(&g, 0.0).unwrap_err().to_string().contains("needs 27 values"));
        let mut g = Grid::sample([3, 3, 3], Vec3::ZERO, 1.0, |p| p.x - 1.0);
        g.values[4] = f32::NAN;
        assert!(cpu(&g, 0.0).unwrap_err().to_string().contains("NaN"));
    }
}
