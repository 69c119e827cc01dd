//! The mesh refined through the rasteriser while the texture fits: each
//! vertex moves along its normal (as the mesh came) to lower the
//! photometric loss (`vertex_grad`, gathered on the GPU from every view
//! the optimisation renders), against a smoothness term, with Adam.
//!
//! The smoothness term is on the motion, not the shape: the umbrella
//! Laplacian (how far a vertex sits off its neighbours' mean, along its
//! normal) is pulled back to what it was on the mesh as given, so that
//! neighbours move together, while creases and corners, whose Laplacian
//! is far from zero, do not shrink as they would under a pull to the
//! neighbours' mean. The photometric
//! gradient is divided by its root mean square over the vertices that
//! have one, so `smooth` weighs the two in the same units whatever the
//! scene's scale and the loss's: at `smooth` 1, a vertex that moved one
//! mean edge length more than its neighbours pulls back as hard as a
//! typical photometric gradient. Steps and limits are in mean edge lengths.
//!
//! From `from` of the iterations, every `every` iterations the gathered
//! gradient is read back, the vertices step, and the training views are
//! rasterised again on the moved mesh when the schedule next comes to
//! them. Steps stop at `until` of the iterations, and the texture fits the
//! mesh as it ended.

use super::vertex_grad::{self, MeshInputs};
use crate::gpu::{self, GpuBuffer, GpuContext};
use crate::scene::Mesh;
use anyhow::{bail, Result};
use glam::Vec3;

/// How the mesh is refined (`Optimiser::refine_mesh`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct MeshRefine {
    /// Fraction of the iterations before the mesh moves: the texture
    /// first fits the mesh as it is, or its gradient is noise.
    pub from: f32,
    /// Fraction of the iterations after which it moves no more.
    pub until: f32,
    /// Iterations between steps.
    pub every: usize,
    /// Adam's step, mean edge lengths.
    pub lr: f32,
    /// The Laplacian's weight against the photometric gradient.
    pub smooth: f32,
    /// Added to the lookups' level of detail at the first step, falling
    /// to zero by the last (coarse to fine, as the pose refinement).
    pub coarse: f32,
    /// Farthest a vertex may move from where it came, mean edge lengths.
    pub max_offset: f32,
}

impl Default for MeshRefine {
    fn default() -> Self {
        Self { from: 0.2, until: 0.6, every: 2, lr: 0.2, smooth: 1.0, coarse: 1.0, max_offset: 4.0 }
    }
}

impl MeshRefine {
    pub fn check(&self) -> Result<()> {
        let ok = self.from >= 0.0
            && self.until > self.from
            && self.until <= 1.0
            && self.every > 0
            && self.lr > 0.0
            && self.lr.is_finite()
            && self.smooth >= 0.0
            && self.smooth.is_finite()
            && self.coarse >= 0.0
            && self.max_offset > 0.0;
        if !ok {
            bail!("texture mesh refinement: {self:?} is out of range (0 <= from < until <= 1, every and lr and max_offset positive, smooth and coarse at least 0)");
        }
        Ok(())
    }
}

/// What the refinement did, for the report.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct MeshMotion {
    pub steps: usize,
    /// Median and largest distance a vertex moved, scene units.
    pub median_offset: f32,
    pub max_offset: f32,
    pub mean_edge: f32,
    pub seconds: f64,
}

/// The refinement's state: the mesh as given, its normals, each vertex's
/// offset along its normal and Adam's moments, and the GPU's sums.
pub(super) struct MeshState {
    pub o: MeshRefine,
    base: Mesh,
    inputs: MeshInputs,
    /// One-ring neighbours, CSR.
    ring_start: Vec<u32>,
    ring: Vec<u32>,
    /// Each vertex's Laplacian on the mesh as given.
    rest: Vec<f32>,
    offsets: Vec<f32>,
    m: Vec<f32>,
    v: Vec<f32>,
    pub mean_edge: f32,
    pub face_ids: GpuBuffer,
    pub normals: GpuBuffer,
    pub face_verts: GpuBuffer,
    pub sums: GpuBuffer,
    /// Every view has `pixels`: the sums hold the gradient times it.
    pub pixels: u32,
    first: usize,
    last: usize,
    pub steps: usize,
    pub seconds: f64,
}

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.99;

impl MeshState {
    pub fn new(ctx: &GpuContext, mesh: &Mesh, o: MeshRefine, iterations: usize, pixels: u32) -> Result<Self> {
        o.check()?;
        let inputs = MeshInputs::new(mesh)?;
        let (ring_start, ring) = one_rings(mesh);
        let mean_edge = mean_edge(mesh);
        if mean_edge.is_nan() || mean_edge <= 0.0 {
            bail!("texture mesh refinement: the mesh has no edge of positive length");
        }
        let n = mesh.vertices.len();
        let rest = (0..n).map(|i| laplacian(mesh, &inputs, &ring_start, &ring, i)).collect();
        Ok(Self {
            rest,
            o,
            face_ids: gpu::buffer::upload_array(ctx, "refine face ids", &inputs.face_ids)?,
            normals: gpu::buffer::upload_array(ctx, "refine normals", &inputs.normals)?,
            face_verts: gpu::buffer::upload_array(ctx, "refine face corners", &super::pose_grad::face_vertices(mesh)?)?,
            sums: gpu::buffer::storage_zeroed(ctx, "refine vertex sums", vertex_grad::sums_bytes(n))?,
            base: mesh.clone(),
            inputs,
            ring_start,
            ring,
            offsets: vec![0.0; n],
            m: vec![0.0; n],
            v: vec![0.0; n],
            mean_edge,
            pixels,
            first: (o.from as f64 * iterations as f64).floor() as usize,
            last: ((o.until as f64 * iterations as f64).ceil() as usize).clamp(1, iterations.max(1)) - 1,
            steps: 0,
            seconds: 0.0,
        })
    }

    pub fn gathers(&self, t: usize) -> bool {
        (self.first..=self.last).contains(&t)
    }

    pub fn steps_at(&self, t: usize) -> bool {
        self.gathers(t) && ((t + 1 - self.first).is_multiple_of(self.o.every) || t == self.last)
    }

    pub fn bias(&self, t: usize) -> f32 {
        let span = self.last.saturating_sub(self.first).max(1) as f32;
        self.o.coarse * (1.0 - t.saturating_sub(self.first) as f32 / span).max(0.0)
    }

    /// The mesh with the offsets so far.
    pub fn mesh(&self) -> Mesh {
        let vertices = self.base.vertices.iter().enumerate().map(|(i, p)| *p + self.offsets[i] * self.normal(i)).collect();
        Mesh { vertices, faces: self.base.faces.clone() }
    }

    fn normal(&self, i: usize) -> Vec3 {
        Vec3::from_slice(&self.inputs.normals[3 * i..3 * i + 3])
    }

    /// One Adam step on the gathered sums (`words`, as the GPU left
    /// them); `false` where nothing was gathered.
    pub fn step(&mut self, words: &[u32]) -> bool {
        let g = vertex_grad::decode(words, self.pixels as f32);
        let (sq, count) = g.iter().filter(|x| **x != 0.0).fold((0.0f64, 0usize), |(s, c), x| (s + (*x as f64).powi(2), c + 1));
        if count == 0 {
            return false;
        }
        let rms = (sq / count as f64).sqrt() as f32;
        let mesh = self.mesh();
        let h = self.mean_edge;
        self.steps += 1;
        let t = self.steps as i32;
        let (c1, c2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        for (i, &gi) in g.iter().enumerate() {
            let lap = laplacian(&mesh, &self.inputs, &self.ring_start, &self.ring, i) - self.rest[i];
            let total = gi / rms + self.o.smooth * lap / h;
            self.m[i] = BETA1 * self.m[i] + (1.0 - BETA1) * total;
            self.v[i] = BETA2 * self.v[i] + (1.0 - BETA2) * total * total;
            let step = self.o.lr * h * (self.m[i] / c1) / ((self.v[i] / c2).sqrt() + 1e-8);
            let limit = self.o.max_offset * h;
            self.offsets[i] = (self.offsets[i] - step).clamp(-limit, limit);
        }
        true
    }

    pub fn motion(&self) -> MeshMotion {
        let mut d: Vec<f32> = self.offsets.iter().map(|o| o.abs()).collect();
        let max = d.iter().copied().fold(0.0, f32::max);
        let median = if d.is_empty() {
            0.0
        } else {
            let half = d.len() / 2;
            *d.select_nth_unstable_by(half, f32::total_cmp).1
        };
        MeshMotion { steps: self.steps, median_offset: median, max_offset: max, mean_edge: self.mean_edge, seconds: self.seconds }
    }
}

/// How far vertex `i` of `mesh` sits off its neighbours' mean (`ring`,
/// CSR from `start`), along its normal as given.
fn laplacian(mesh: &Mesh, inputs: &MeshInputs, start: &[u32], ring: &[u32], i: usize) -> f32 {
    let ring = &ring[start[i] as usize..start[i + 1] as usize];
    if ring.is_empty() {
        return 0.0;
    }
    let mean = ring.iter().map(|&j| mesh.vertices[j as usize]).sum::<Vec3>() / ring.len() as f32;
    Vec3::from_slice(&inputs.normals[3 * i..3 * i + 3]).dot(mesh.vertices[i] - mean)
}

/// Each vertex's neighbours through the faces' edges, sorted, as CSR.
fn one_rings(mesh: &Mesh) -> (Vec<u32>, Vec<u32>) {
    let mut pairs: Vec<(u32, u32)> = Vec::with_capacity(6 * mesh.faces.len());
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            if a != b {
                pairs.extend([(a, b), (b, a)]);
            }
        }
    }
    pairs.sort_unstable();
    pairs.dedup();
    let mut start = vec![0u32; mesh.vertices.len() + 1];
    for &(a, _) in &pairs {
        start[a as usize + 1] += 1;
    }
    for i in 0..mesh.vertices.len() {
        start[i + 1] += start[i];
    }
    (start, pairs.into_iter().map(|(_, b)| b).collect())
}

fn mean_edge(mesh: &Mesh) -> f32 {
    let (sum, n) =
        mesh.triangles().fold((0.0f64, 0usize), |(s, n), [a, b, c]| (s + (a.distance(b) + b.distance(c) + c.distance(a)) as f64, n + 3));
    if n == 0 {
        0.0
    } else {
        (sum / n as f64) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_rings_are_the_edges_neighbours() {
        let m = Mesh { vertices: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::ONE], faces: vec![[0, 1, 2], [1, 3, 2]] };
        let (start, ring) = one_rings(&m);
        assert_eq!(start, vec![0, 2, 5, 8, 10]);
        assert_eq!(ring, vec![1, 2, 0, 2, 3, 0, 1, 3, 1, 2]);
        assert!((mean_edge(&m) - (2.0 + 4.0 * 2f32.sqrt()) / 6.0).abs() < 1e-6);
        assert!(MeshRefine { every: 0, ..Default::default() }.check().is_err());
        assert!(MeshRefine::default().check().is_ok());
    }
}
