//! `wgsl/ba_linearize.wgsl`, `wgsl/ba_reduce_cameras.wgsl` and
//! `wgsl/ba_reduce_points.wgsl`: the bundle adjustment's residuals,
//! Jacobians and normal-equation blocks, per observation, then summed per
//! camera and per point; with the CPU twin (f64) the tests and the `Cpu`
//! backend use.
//!
//! Block layout of one observation (the CPU twin's words;
//! `wgsl/common/ba_layout.wgsl` has the GPU's): `JCC` camera-camera upper
//! triangle (21), `GC` camera gradient (6), `JPP` point-point upper triangle
//! (6), `GP` point gradient (3), `COST` (1), `JCP` camera-point 6x3 by rows
//! (18). Camera sums are words `0..28`, point sums `28..40`.
//!
//! On the GPU the observations are sorted by camera, and each camera's run
//! is padded to a multiple of `RUN` slots, so that one invocation handles
//! `RUN` observations of one camera and sums their camera terms in
//! registers: per observation only the point terms and `JCP` are written
//! (8 vec4s, where writing every block took 15 and the camera reduction
//! then read 7 of them back). On lavapipe every storage access is a loop
//! over the lanes, so a `vec4` costs about what one `f32` does, and the
//! accesses were most of the time.

// Index loops here read as the maths they implement.
#![allow(clippy::needless_range_loop)]

use super::{Loss, Problem};
use crate::gpu::{self, Access, GpuContext, Kernel, KernelSpec, Workgroups};
use anyhow::Result;
use glam::DVec3;

pub const JCC: usize = 0;
pub const GC: usize = 21;
pub const JPP: usize = 28;
pub const GP: usize = 34;
pub const COST: usize = 37;
pub const JCP: usize = 40;
pub const BLOCK: usize = 60;
/// Words of an observation's camera-point block.
pub const JCP_WORDS: usize = 18;
/// Observation slots per invocation of `ba_linearize`, all of one camera
/// (`RUN` in `wgsl/common/ba_layout.wgsl`).
pub const RUN: usize = 16;
/// The point index of an empty slot (`PADDING` in the kernel).
const PADDING: u32 = u32::MAX;
/// Words of a camera's sums (`JCC`, `GC`, one zero) and of a point's (`JPP`, `GP`, `COST`, two zeros).
pub const CAMERA_WORDS: usize = 28;
pub const POINT_WORDS: usize = 12;

/// Index of entry (i, j), i <= j, of an n x n upper triangle stored by rows.
pub fn upper(n: usize, i: usize, j: usize) -> usize {
    let (i, j) = if i <= j { (i, j) } else { (j, i) };
    i * n - i * (i + 1) / 2 + j
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct LinearizeParams {
        /// Invocations: slots / `RUN`.
        pub lanes: u32,
        pub soft_l1: u32,
        pub scale: f32,
        pub _pad: u32,
    }
}

crate::uniform! {
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct ReduceParams {
        pub segments: u32,
        pub _pad: [u32; 3],
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct ObsGpu {
    e1: [f32; 3],
    _pad: u32,
    e2: [f32; 3],
    point: u32,
}

pub struct BaLinearize;
impl Kernel for BaLinearize {
    const SPEC: KernelSpec = KernelSpec {
        name: "ba_linearize",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::Read, Access::Read, Access::ReadWrite, Access::ReadWrite, Access::ReadWrite],
        workgroup: Some([64, 1, 1]),
        bindings: &["obs", "lane_cameras", "cameras", "points", "point_terms", "jcp", "camera_partials"],
    };
    type Params = LinearizeParams;
}

/// One workgroup per camera (a tree over 64 partial sums).
pub struct BaReduceCameras;
impl Kernel for BaReduceCameras {
    const SPEC: KernelSpec = KernelSpec {
        name: "ba_reduce_cameras",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::ReadWrite],
        workgroup: Some([64, 1, 1]),
        bindings: &["partials", "starts", "sums"],
    };
    type Params = ReduceParams;
}

/// One invocation per point.
pub struct BaReducePoints;
impl Kernel for BaReducePoints {
    const SPEC: KernelSpec = KernelSpec {
        name: "ba_reduce_points",
        entry: "main",
        storage: &[Access::Read, Access::Read, Access::Read, Access::ReadWrite],
        workgroup: Some([64, 1, 1]),
        bindings: &["point_terms", "members", "starts", "sums"],
    };
    type Params = ReduceParams;
}

/// Observations grouped by camera and by point (counting sorts, stable, so
/// the reductions add in observation order).
#[derive(Clone, Debug)]
pub struct Structure {
    pub cam_members: Vec<u32>,
    pub cam_starts: Vec<u32>,
    pub point_members: Vec<u32>,
    pub point_starts: Vec<u32>,
}

fn group(keys: impl Iterator<Item = usize> + Clone, n: usize) -> (Vec<u32>, Vec<u32>) {
    let mut starts = vec![0u32; n + 1];
    for k in keys.clone() {
        starts[k + 1] += 1;
    }
    for k in 0..n {
        starts[k + 1] += starts[k];
    }
    let mut fill = starts.clone();
    let mut members = vec![0u32; starts[n] as usize];
    for (i, k) in keys.enumerate() {
        members[fill[k] as usize] = i as u32;
        fill[k] += 1;
    }
    (members, starts)
}

impl Structure {
    pub fn new(p: &Problem) -> Self {
        let (cam_members, cam_starts) = group(p.observations.iter().map(|o| o.camera), p.cameras.len());
        let (point_members, point_starts) = group(p.observations.iter().map(|o| o.point), p.points.len());
        Self { cam_members, cam_starts, point_members, point_starts }
    }

    pub fn point_observations(&self, point: usize) -> &[u32] {
        &self.point_members[self.point_starts[point] as usize..self.point_starts[point + 1] as usize]
    }
}

/// Everything one Gauss-Newton step needs, in f64 whichever backend made
/// it: each observation's camera-point block (words `JCP..` of its block),
/// and the sums per camera and per point.
#[derive(Clone, Debug)]
pub struct Linearization {
    pub jcp: Vec<[f64; JCP_WORDS]>,
    pub cameras: Vec<[f64; CAMERA_WORDS]>,
    pub points: Vec<[f64; POINT_WORDS]>,
}

impl Linearization {
    pub fn cost(&self) -> f64 {
        self.points.iter().map(|p| p[COST - JPP]).sum()
    }
}

/// CPU twin of one invocation of `ba_linearize`.
pub fn observation_block(p: &Problem, i: usize, loss: Loss) -> [f64; BLOCK] {
    let o = &p.observations[i];
    let cam = &p.cameras[o.camera];
    let (e1, e2) = o.basis;
    let a = cam.rotation * p.points[o.point];
    let y = a + cam.translation;
    let len = y.length().max(1e-12);
    let d = y / len;
    let r = [d.dot(e1), d.dot(e2)];
    let q = r[0] * r[0] + r[1] * r[1];
    let (cost, w) = loss.evaluate(q);
    let jy = [(e1 - r[0] * d) / len, (e2 - r[1] * d) / len];
    let rt = cam.rotation.transpose();
    let row = |j: DVec3| {
        let rw = a.cross(j);
        [rw.x, rw.y, rw.z, j.x, j.y, j.z]
    };
    let jc = [row(jy[0]), row(jy[1])];
    let jp = [(rt * jy[0]).to_array(), (rt * jy[1]).to_array()];
    let mut b = [0.0; BLOCK];
    for k in 0..6 {
        for l in k..6 {
            b[JCC + upper(6, k, l)] = w * (jc[0][k] * jc[0][l] + jc[1][k] * jc[1][l]);
        }
        for m in 0..3 {
            b[JCP + k * 3 + m] = w * (jc[0][k] * jp[0][m] + jc[1][k] * jp[1][m]);
        }
        b[GC + k] = w * (jc[0][k] * r[0] + jc[1][k] * r[1]);
    }
    for m in 0..3 {
        for l in m..3 {
            b[JPP + upper(3, m, l)] = w * (jp[0][m] * jp[0][l] + jp[1][m] * jp[1][l]);
        }
        b[GP + m] = w * (jp[0][m] * r[0] + jp[1][m] * r[1]);
    }
    b[COST] = cost;
    b
}

fn reduce<const W: usize>(blocks: &[[f64; BLOCK]], members: &[u32], starts: &[u32], offset: usize) -> Vec<[f64; W]> {
    (0..starts.len() - 1)
        .map(|s| {
            let mut acc = [0.0; W];
            for &k in &members[starts[s] as usize..starts[s + 1] as usize] {
                for j in 0..W {
                    acc[j] += blocks[k as usize][offset + j];
                }
            }
            acc
        })
        .collect()
}

/// CPU reference of the three kernels (sums in observation order; the
/// GPU adds each camera's terms in runs and then a tree, within f32 rounding).
pub fn linearize_cpu(p: &Problem, s: &Structure, loss: Loss) -> Linearization {
    let blocks: Vec<[f64; BLOCK]> = (0..p.observations.len()).map(|i| observation_block(p, i, loss)).collect();
    let cameras = reduce::<CAMERA_WORDS>(&blocks, &s.cam_members, &s.cam_starts, JCC);
    let points = reduce::<POINT_WORDS>(&blocks, &s.point_members, &s.point_starts, JPP);
    let jcp = blocks.iter().map(|b| b[JCP..JCP + JCP_WORDS].try_into().unwrap()).collect();
    Linearization { jcp, cameras, points }
}

/// The GPU's order of observation slots: by camera, each camera's run
/// padded to a multiple of `RUN` with empty slots.
struct Slots {
    /// The observation in each slot (`PADDING` for an empty one).
    obs: Vec<u32>,
    /// Each observation's slot.
    slot_of: Vec<u32>,
    /// Camera c's lanes are `lane_starts[c]..lane_starts[c + 1]`.
    lane_starts: Vec<u32>,
    /// Each lane's camera.
    lane_cameras: Vec<u32>,
}

impl Slots {
    fn new(s: &Structure, n_obs: usize) -> Self {
        let n_cams = s.cam_starts.len() - 1;
        let (mut obs, mut slot_of, mut lane_starts, mut lane_cameras) = (vec![], vec![0u32; n_obs], vec![0u32], vec![]);
        for c in 0..n_cams {
            for &k in &s.cam_members[s.cam_starts[c] as usize..s.cam_starts[c + 1] as usize] {
                slot_of[k as usize] = obs.len() as u32;
                obs.push(k);
            }
            while !obs.len().is_multiple_of(RUN) {
                obs.push(PADDING);
            }
            lane_cameras.resize(obs.len() / RUN, c as u32);
            lane_starts.push((obs.len() / RUN) as u32);
        }
        Self { obs, slot_of, lane_starts, lane_cameras }
    }
}

/// The problem's observations, cameras and points on the GPU, with the
/// grouping and the kernels' outputs: allocated once per solve; cameras
/// and points are rewritten in place each step (`upload`).
pub struct GpuProblem {
    st: GpuState,
    obs: gpu::GpuBuffer,
    lane_cameras: gpu::GpuBuffer,
    lane_starts: gpu::GpuBuffer,
    point_members: gpu::GpuBuffer,
    point_starts: gpu::GpuBuffer,
    slot_of: Vec<u32>,
    lanes: usize,
    n_cams: usize,
    n_points: usize,
}

impl GpuProblem {
    pub fn new(ctx: &GpuContext, p: &Problem, s: &Structure) -> Result<Self> {
        let slots = Slots::new(s, p.observations.len());
        let obs: Vec<ObsGpu> = slots
            .obs
            .iter()
            .map(|&k| match p.observations.get(k as usize) {
                Some(o) => {
                    ObsGpu { e1: o.basis.0.as_vec3().to_array(), _pad: 0, e2: o.basis.1.as_vec3().to_array(), point: o.point as u32 }
                }
                None => ObsGpu { e1: [0.0; 3], _pad: 0, e2: [0.0; 3], point: PADDING },
            })
            .collect();
        // The points' observations as slots, in the CPU twin's order.
        let point_members: Vec<u32> = s.point_members.iter().map(|&k| slots.slot_of[k as usize]).collect();
        let (n_slots, n_cams, n_points) = (obs.len(), p.cameras.len(), p.points.len());
        let lanes = n_slots / RUN;
        let vec4s = |n: usize, per: usize| (n.max(1) * per * 16) as u64;
        let st = GpuState {
            cameras: gpu::buffer::storage_zeroed(ctx, "ba cameras", vec4s(n_cams, 3))?,
            points: gpu::buffer::storage_zeroed(ctx, "ba points", vec4s(n_points, 1))?,
            point_terms: gpu::buffer::storage_zeroed(ctx, "ba point terms", vec4s(n_slots, POINT_WORDS / 4))?,
            jcp: gpu::buffer::storage_zeroed(ctx, "ba camera-point blocks", vec4s(n_slots, JCP4))?,
            camera_partials: gpu::buffer::storage_zeroed(ctx, "ba camera partial sums", vec4s(lanes, CAMERA_WORDS / 4))?,
            camera_sums: gpu::buffer::storage_zeroed(ctx, "ba camera sums", vec4s(n_cams, CAMERA_WORDS / 4))?,
            point_sums: gpu::buffer::storage_zeroed(ctx, "ba point sums", vec4s(n_points, POINT_WORDS / 4))?,
        };
        Ok(Self {
            st,
            obs: gpu::buffer::upload_array(ctx, "ba observations", &obs)?,
            lane_cameras: gpu::buffer::upload_array(ctx, "ba lane cameras", &slots.lane_cameras)?,
            lane_starts: gpu::buffer::upload_array(ctx, "ba camera lane starts", &slots.lane_starts)?,
            point_members: gpu::buffer::upload_array(ctx, "ba point members", &point_members)?,
            point_starts: gpu::buffer::upload_array(ctx, "ba point starts", &s.point_starts)?,
            slot_of: slots.slot_of,
            lanes,
            n_cams,
            n_points,
        })
    }

    /// Write the current cameras and points of `p` (the problem `new` was given, moved).
    pub fn upload(&self, ctx: &GpuContext, p: &Problem) {
        let cams: Vec<[f32; 12]> = p.cameras.iter().map(crate::scene::camera::Pose::gpu_rows).collect();
        let pts: Vec<[f32; 4]> = p.points.iter().map(|x| [x.x as f32, x.y as f32, x.z as f32, 0.0]).collect();
        if !cams.is_empty() {
            ctx.queue.write_buffer(&self.st.cameras, 0, bytemuck::cast_slice(&cams));
        }
        if !pts.is_empty() {
            ctx.queue.write_buffer(&self.st.points, 0, bytemuck::cast_slice(&pts));
        }
    }

    /// Record the three dispatches (linearise, camera sums, point sums).
    pub fn encode(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        loss: Loss,
        mut profiler: Option<&mut gpu::Profiler>,
    ) -> Result<()> {
        let st = &self.st;
        if self.lanes == 0 {
            return Ok(());
        }
        let (soft_l1, scale) = match loss {
            Loss::Squared => (0, 1.0),
            Loss::SoftL1 { scale } => (1, scale as f32),
        };
        ctx.dispatch::<BaLinearize>(
            enc,
            &LinearizeParams { lanes: self.lanes as u32, soft_l1, scale, _pad: 0 },
            &[&self.obs, &self.lane_cameras, &st.cameras, &st.points, &st.point_terms, &st.jcp, &st.camera_partials],
            Workgroups::for_items(self.lanes as u64, 64),
            profiler.as_deref_mut(),
        )?;
        let params = |segments: usize| ReduceParams { segments: segments as u32, _pad: [0; 3] };
        ctx.dispatch::<BaReduceCameras>(
            enc,
            &params(self.n_cams),
            &[&st.camera_partials, &self.lane_starts, &st.camera_sums],
            Workgroups(self.n_cams as u64),
            profiler.as_deref_mut(),
        )?;
        if self.n_points > 0 {
            ctx.dispatch::<BaReducePoints>(
                enc,
                &params(self.n_points),
                &[&st.point_terms, &self.point_members, &self.point_starts, &st.point_sums],
                Workgroups::for_items(self.n_points as u64, 64),
                profiler,
            )?;
        }
        Ok(())
    }

    /// The three kernels on the current cameras and points of `p`.
    pub fn linearize(&self, ctx: &GpuContext, p: &Problem, loss: Loss) -> Result<Linearization> {
        if self.lanes == 0 {
            return Ok(Linearization {
                jcp: vec![],
                cameras: vec![[0.0; CAMERA_WORDS]; self.n_cams],
                points: vec![[0.0; POINT_WORDS]; self.n_points],
            });
        }
        self.upload(ctx, p);
        let st = &self.st;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        self.encode(ctx, &mut enc, loss, None)?;
        ctx.submit_checked("bundle adjustment linearisation", enc)?;
        let read = |b: &gpu::GpuBuffer| -> Result<Vec<f64>> {
            let v: Vec<f32> = bytemuck::pod_collect_to_vec(&gpu::readback(ctx, b, b.size)?);
            Ok(v.into_iter().map(|x| x as f64).collect())
        };
        let (j, c, q) = (read(&st.jcp)?, read(&st.camera_sums)?, read(&st.point_sums)?);
        let jcp_words = JCP4 * 4;
        Ok(Linearization {
            jcp: self.slot_of.iter().map(|&k| j[k as usize * jcp_words..][..JCP_WORDS].try_into().unwrap()).collect(),
            cameras: c.chunks_exact(CAMERA_WORDS).take(self.n_cams).map(|c| c.try_into().unwrap()).collect(),
            points: q.chunks_exact(POINT_WORDS).take(self.n_points).map(|c| c.try_into().unwrap()).collect(),
        })
    }
}

/// Vec4s of a slot's camera-point block (`JCP4` in the kernel).
const JCP4: usize = JCP_WORDS.div_ceil(4);

/// The parameters and the kernels' outputs.
struct GpuState {
    cameras: gpu::GpuBuffer,
    points: gpu::GpuBuffer,
    point_terms: gpu::GpuBuffer,
    jcp: gpu::GpuBuffer,
    camera_partials: gpu::GpuBuffer,
    camera_sums: gpu::GpuBuffer,
    point_sums: gpu::GpuBuffer,
}
