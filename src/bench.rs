//! `im360-gpu bench`: every registered kernel on a stated problem size.
//! GPU time is the median of per-pass timestamp queries (wall clock when the
//! adapter has none); the CPU time is the median of the single-threaded
//! reference on the same input. Ratio = CPU / GPU.

use crate::eval::median;
use crate::gpu::Kernel;
use crate::gpu::{iota, GpuContext, Profiler, Timing};
use crate::raster::{PixelFormat, Raster};
use crate::resample::{cubemap_to_erp, erp_downsample, erp_to_cubemap, erp_to_perspective, ImageJob};
use crate::scene::camera::Pinhole;
use anyhow::{Context, Result};
use glam::{DMat3, DVec3};
use serde::Serialize;
use std::time::{Duration, Instant};

#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    pub kernel: String,
    pub size: String,
    pub gpu_median_ms: f64,
    pub gpu_timing: &'static str,
    pub cpu_median_ms: f64,
    /// CPU reference time over GPU time.
    pub speedup: f64,
    pub throughput: f64,
    pub throughput_unit: &'static str,
    pub gpu_reps: usize,
    pub cpu_reps: usize,
}

#[derive(Clone, Debug)]
pub struct BenchOptions {
    pub gpu_reps: usize,
    pub cpu_reps: usize,
    /// Only kernels whose name contains this.
    pub filter: Option<String>,
    /// Divide every linear problem dimension by this (for quick checks).
    pub shrink: u32,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self { gpu_reps: 15, cpu_reps: 3, filter: None, shrink: 1 }
    }
}

/// A deterministic noise image (content does not change these kernels' cost).
pub fn noise_rgba8(width: u32, height: u32, seed: u64) -> Raster {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut r = Raster::new(width, height, PixelFormat::Rgba8);
    for w in r.words.iter_mut() {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        *w = (s >> 32) as u32 | 0xFF00_0000;
    }
    r
}

fn time_gpu<K: Kernel>(ctx: &GpuContext, job: &ImageJob<K>, reps: usize) -> Result<(f64, Timing)> {
    time_encoded(ctx, reps, 1, |enc, prof| job.encode(ctx, enc, Some(prof)))
}

/// Median GPU time of what `encode` records (all its timed passes summed).
/// The first run is dropped: it includes pipeline JIT on some drivers.
fn time_encoded(
    ctx: &GpuContext,
    reps: usize,
    passes: u32,
    mut encode: impl FnMut(&mut wgpu::CommandEncoder, &mut Profiler) -> Result<()>,
) -> Result<(f64, Timing)> {
    let mut profiler = Profiler::new(ctx, passes);
    let mut times = Vec::new();
    for i in 0..reps + 1 {
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        encode(&mut enc, &mut profiler)?;
        let passes_t = profiler.submit_and_read(ctx, enc)?;
        log::debug!("passes: {passes_t:?}");
        let t: Duration = passes_t.iter().map(|(_, d)| *d).sum();
        if i > 0 {
            times.push(t.as_secs_f64() * 1e3);
        }
    }
    Ok((median(times), profiler.timing()))
}

fn time_cpu(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let mut times = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(times))
}

fn result(kernel: &str, size: String, gpu: (f64, Timing), cpu_ms: f64, items: f64, unit: &'static str, o: &BenchOptions) -> BenchResult {
    BenchResult {
        kernel: kernel.to_string(),
        size,
        gpu_median_ms: gpu.0,
        gpu_timing: match gpu.1 {
            Timing::Gpu => "timestamp",
            Timing::Wall => "wall",
        },
        cpu_median_ms: cpu_ms,
        speedup: cpu_ms / gpu.0,
        throughput: items / (gpu.0 * 1e-3) / 1e6,
        throughput_unit: unit,
        gpu_reps: o.gpu_reps,
        cpu_reps: o.cpu_reps,
    }
}

pub fn run(ctx: &GpuContext, o: &BenchOptions, mut progress: impl FnMut(&str)) -> Result<Vec<BenchResult>> {
    let wants = |name: &str| o.filter.as_deref().is_none_or(|f| name.contains(f));
    let k = o.shrink.max(1);
    let (w, h) = (2048 / k, 1024 / k);
    let face = 512 / k;
    let erp = noise_rgba8(w, h, 1);
    let mut out = Vec::new();

    if wants("erp_to_cubemap") {
        progress("erp_to_cubemap");
        let job = erp_to_cubemap::job(ctx, &erp, face, false)?;
        let g = time_gpu(ctx, &job, o.gpu_reps)?;
        let c = time_cpu(o.cpu_reps, || erp_to_cubemap::cpu(&erp, face, false).map(drop))?;
        let px = 6.0 * (face * face) as f64;
        out.push(result("erp_to_cubemap", format!("{w}x{h} rgba8 -> 6x{face}x{face}"), g, c, px, "Mpix/s", o));
    }
    if wants("erp_to_perspective") {
        progress("erp_to_perspective");
        let cam = Pinhole::from_fov(1024 / k, 768 / k, 90f64.to_radians());
        let rot = DMat3::from_axis_angle(DVec3::new(0.2, 1.0, 0.1).normalize(), 2.5);
        let job = erp_to_perspective::job(ctx, &erp, &cam, rot, false)?;
        let g = time_gpu(ctx, &job, o.gpu_reps)?;
        let c = time_cpu(o.cpu_reps, || erp_to_perspective::cpu(&erp, &cam, rot, false).map(drop))?;
        let px = (cam.width * cam.height) as f64;
        out.push(result("erp_to_perspective", format!("{w}x{h} rgba8 -> {}x{} 90deg", cam.width, cam.height), g, c, px, "Mpix/s", o));
    }
    if wants("cubemap_to_erp") {
        progress("cubemap_to_erp");
        let faces = noise_rgba8(face, 6 * face, 2);
        let job = cubemap_to_erp::job(ctx, &faces, w, h, false)?;
        let g = time_gpu(ctx, &job, o.gpu_reps)?;
        let c = time_cpu(o.cpu_reps, || cubemap_to_erp::cpu(&faces, w, h, false).map(drop))?;
        out.push(result("cubemap_to_erp", format!("6x{face}x{face} rgba8 -> {w}x{h}"), g, c, (w * h) as f64, "Mpix/s", o));
    }
    if wants("erp_downsample") {
        progress("erp_downsample");
        let job = erp_downsample::job(ctx, &erp, false)?;
        let g = time_gpu(ctx, &job, o.gpu_reps)?;
        let c = time_cpu(o.cpu_reps, || erp_downsample::cpu(&erp, false).map(drop))?;
        let (dw, dh) = erp_downsample::level_size(w, h);
        out.push(result("erp_downsample", format!("{w}x{h} rgba8 -> {dw}x{dh}"), g, c, (dw * dh) as f64, "Mpix/s", o));
    }
    if wants("trace_erp") {
        progress("trace_erp");
        let scene = crate::synthetic::generate::Scene::build(crate::synthetic::spec::SceneSpec::preset("tiny")?)?;
        let data = scene.data();
        let gpu = crate::synthetic::trace::GpuScene::upload(ctx, &data)?;
        let pose = scene.views[0].pose();
        let (tw, ss) = (512 / k, 2);
        let mut profiler = Profiler::new(ctx, 1);
        let mut times = Vec::new();
        for i in 0..o.gpu_reps.min(5) + 1 {
            let t = Instant::now();
            let (_, gpu_time) = gpu.render_timed(ctx, &pose, tw, ss, Some(&mut profiler))?;
            if i > 0 {
                times.push(gpu_time.unwrap_or_else(|| t.elapsed()).as_secs_f64() * 1e3);
            }
        }
        let g = (median(times), profiler.timing());
        let c = time_cpu(o.cpu_reps.min(2), || crate::synthetic::trace::cpu(&data, &pose, tw, ss).map(drop))?;
        let rays = (tw * tw / 2 * ss * ss) as f64;
        out.push(result(
            "trace_erp",
            format!("tiny scene {tw}x{} {ss}x{ss} spp, {} tris", tw / 2, scene.bvh.tris.len()),
            g,
            c,
            rays,
            "Mray/s",
            o,
        ));
    }
    // These two names hold those of all three backward kernels.
    let sample_bwd = ["texture_sample_backward_fixed", "texture_sample_backward_cas"].iter().any(|n| wants(n));
    let sample_fwd = wants("texture_sample");
    let (score_k, bake_k) = (wants("face_view_score"), wants("texture_bake"));
    let mip_k = wants("texture_lod") || wants("mip_build") || wants("mip_adjoint");
    if wants("raster_mesh") || sample_fwd || sample_bwd || score_k || bake_k || mip_k {
        progress("raster_mesh, texture_sample");
        use crate::texture::raster::{self, GpuMesh, Lens};
        use crate::texture::sample::{self, Texture};
        let scene = crate::synthetic::generate::Scene::build(crate::synthetic::spec::SceneSpec::preset("tiny")?)?;
        let mesh = crate::scene::Mesh::from_triangles(scene.layout.tris.iter().map(|t| t.v));
        let bvh = raster::mesh_bvh(&mesh)?;
        let gpu = GpuMesh::upload(ctx, &bvh)?;
        let pose = scene.views[0].pose();
        let lens = Lens::Pinhole(Pinhole::from_fov(512 / k, 512 / k, std::f64::consts::FRAC_PI_2));
        let (pw, ph) = lens.size();
        let n = pw * ph;
        let frags = crate::gpu::buffer::storage_zeroed(ctx, "bench fragments", n as u64 * 16)?;
        if wants("raster_mesh") {
            let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| gpu.encode(ctx, enc, &pose, &lens, &frags, Some(prof)))?;
            let c = time_cpu(o.cpu_reps, || raster::cpu(&bvh, &pose, &lens).map(drop))?;
            let size = format!("tiny scene, {pw}x{ph} pinhole, {} tris", bvh.tris.len());
            out.push(result("raster_mesh", size, g, c, n as f64, "Mpix/s", o));
        }
        if score_k {
            use crate::texture::score;
            let erp_lens = Lens::Erp { width: 1024 / k };
            let (ew, eh) = erp_lens.size();
            let fr = raster::cpu(&bvh, &pose, &erp_lens)?.frags;
            let img = noise_rgba8(ew, eh, 5);
            let fb = crate::gpu::buffer::upload_array(ctx, "bench fragments", &fr)?;
            let pix = crate::gpu::upload_words(ctx, "bench panorama", &img.words)?;
            let scores = crate::gpu::buffer::storage_zeroed(ctx, "bench scores", mesh.faces.len() as u64 * 4)?;
            let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| score::encode(ctx, enc, &img, false, &fb, &pix, &scores, Some(prof)))?;
            let c = time_cpu(o.cpu_reps, || score::cpu(&fr, &img, false, mesh.faces.len()).map(drop))?;
            out.push(result("face_view_score", format!("tiny scene, {ew}x{eh} panorama"), g, c, (ew * eh) as f64, "Mpix/s", o));
        }
        if bake_k {
            use crate::texture::{atlas, bake};
            let at = atlas::build(&mesh, &atlas::AtlasOptions { max_size: 1024 / k, ..Default::default() })?;
            let tf = at.texel_fragments();
            let labels = vec![0u32; mesh.faces.len()];
            let img = noise_rgba8(1024 / k, 512 / k, 6);
            let view = bake::BakeView { pose, image: &img, masked: false };
            let baker = bake::GpuBaker::new(ctx, &mesh, &bvh, &tf)?;
            let lb = crate::gpu::buffer::upload_array(ctx, "bench labels", &labels)?;
            let pix = crate::gpu::upload_words(ctx, "bench panorama", &img.words)?;
            let dst = crate::gpu::buffer::storage_zeroed(ctx, "bench baked", tf.len() as u64 * 16)?;
            // The kernel skips texels an earlier pass wrote, so each timed run starts from zero.
            let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| {
                enc.clear_buffer(&dst, 0, None);
                baker.encode_view(ctx, enc, 0, &view, &lb, &pix, [0, 0], &dst, Some(prof))
            })?;
            let c = time_cpu(o.cpu_reps, || bake::cpu(&mesh, &bvh, &tf, std::slice::from_ref(&labels), &[view]).map(drop))?;
            let size = format!("tiny scene, {}x{} atlas, one {}x{} view", at.width, at.height, img.width, img.height);
            out.push(result("texture_bake", size, g, c, tf.len() as f64, "Mtexel/s", o));
        }
        if sample_fwd || sample_bwd {
            let fr = raster::cpu(&bvh, &pose, &lens)?.frags;
            let frag_buf = crate::gpu::buffer::upload_array(ctx, "bench fragments", &fr)?;
            let face_uv: Vec<f32> = (0..6 * mesh.faces.len()).map(|i| ((i as f32) * 0.618).fract()).collect();
            let mut tex = Texture::new(1024 / k, 1024 / k, 3);
            tex.data.iter_mut().enumerate().for_each(|(i, v)| *v = ((i as f32) * 0.377).fract());
            let uvb = crate::gpu::buffer::upload_array(ctx, "bench face uvs", &face_uv)?;
            let tb = crate::gpu::buffer::upload_array(ctx, "bench texels", &tex.data)?;
            let sampled = crate::gpu::buffer::storage_zeroed(ctx, "bench sampled", n as u64 * 12)?;
            let size = format!("{pw}x{ph} fragments, {}x{}x3 texture", tex.width, tex.height);
            let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| {
                sample::encode_forward(ctx, enc, n, &tex, &frag_buf, &uvb, &tb, &sampled, 3, None, Some(prof))
            })?;
            let c = time_cpu(o.cpu_reps, || sample::cpu_forward(&fr, &face_uv, &tex, 3).map(drop))?;
            if sample_fwd {
                out.push(result("texture_sample", size.clone(), g, c, n as f64, "Mpix/s", o));
            }
            let d: Vec<f32> = (0..n as usize * 3).map(|i| ((i as f32) * 0.377).fract() - 0.5).collect();
            let db = crate::gpu::buffer::upload_array(ctx, "bench d sampled", &d)?;
            let c = time_cpu(o.cpu_reps, || sample::cpu_backward(&fr, &face_uv, &tex, &d, 3).map(drop))?;
            for s in crate::gpu::Scatter::available(ctx) {
                let name = format!("texture_sample_backward{}", s.suffix());
                if !wants(&name) {
                    continue;
                }
                let len = tex.data.len() as u32;
                let d_tex = crate::gpu::ScatterTarget::new(ctx, "bench d texels", len, len as u64 * 4, s)?;
                // With the fixed-point scatter's resolve to f32.
                let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| {
                    sample::encode_backward(ctx, enc, n, &tex, &frag_buf, &uvb, &db, &d_tex, 3, None, Some(&mut *prof))?;
                    Ok(d_tex.encode_resolve(ctx, enc, Some(prof))?)
                })?;
                out.push(result(&name, size.clone(), g, c, n as f64, "Mpix/s", o));
            }
        }
        let (lod_k, build_k, adjoint_k) = (wants("texture_lod"), wants("mip_build"), wants("mip_adjoint"));
        if lod_k || build_k || adjoint_k || sample_fwd {
            use crate::texture::{atlas, lod, mip};
            let at = atlas::build(&mesh, &atlas::AtlasOptions { max_size: 1024 / k, ..Default::default() })?;
            let fp = lod::face_footprints(&mesh, &at.face_uv, at.width, at.height)?;
            let fr = raster::cpu(&bvh, &pose, &lens)?.frags;
            let fb = crate::gpu::buffer::upload_array(ctx, "bench fragments", &fr)?;
            let fpb = crate::gpu::buffer::upload_array(ctx, "bench footprints", &fp)?;
            let lod_b = crate::gpu::buffer::storage_zeroed(ctx, "bench lod", n as u64 * 4)?;
            let g =
                time_encoded(ctx, o.gpu_reps, 1, |enc, prof| lod::encode(ctx, enc, &pose, &lens, &fb, &fpb, fp.len(), &lod_b, Some(prof)))?;
            let c = time_cpu(o.cpu_reps, || lod::cpu(&fr, &fp, &pose, &lens).map(drop))?;
            if lod_k {
                out.push(result("texture_lod", format!("tiny scene, {pw}x{ph} pinhole"), g, c, n as f64, "Mpix/s", o));
            }
            let chain = mip::MipChain::new(1024 / k, 1024 / k, 3, 4);
            let mut data: Vec<f32> = (0..chain.values()).map(|i| ((i as f32) * 0.377).fract()).collect();
            let cb = crate::gpu::buffer::upload_array(ctx, "bench mip chain", &data)?;
            let size = format!("{}x{}x3 texture, {} levels", chain.width, chain.height, chain.levels);
            let texels = (chain.texels() - (chain.width * chain.height) as usize) as f64;
            if build_k {
                let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| mip::encode_build(ctx, enc, &chain, &cb, Some(prof)))?;
                let c = time_cpu(o.cpu_reps, || mip::cpu_build(&chain, &mut data))?;
                out.push(result("mip_build", size.clone(), g, c, texels, "Mtexel/s", o));
            }
            if adjoint_k {
                let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| mip::encode_adjoint(ctx, enc, &chain, &cb, Some(prof)))?;
                let c = time_cpu(o.cpu_reps, || mip::cpu_adjoint(&chain, &mut data))?;
                out.push(result("mip_adjoint", size.clone(), g, c, texels, "Mtexel/s", o));
            }
            if sample_fwd {
                let lodv = lod::cpu(&fr, &fp, &pose, &lens)?;
                let uvb = crate::gpu::buffer::upload_array(ctx, "bench face uvs", &at.face_uv)?;
                let ac = mip::MipChain::new(at.width, at.height, 3, 4);
                let ad: Vec<f32> = (0..ac.values()).map(|i| ((i as f32) * 0.377).fract()).collect();
                let ab = crate::gpu::buffer::upload_array(ctx, "bench atlas chain", &ad)?;
                let sampled = crate::gpu::buffer::storage_zeroed(ctx, "bench sampled", n as u64 * 12)?;
                let m = Some(sample::Mip { levels: ac.levels, lod: &lod_b });
                let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| {
                    sample::encode_forward(ctx, enc, n, &ac.dims(), &fb, &uvb, &ab, &sampled, 3, m, Some(prof))
                })?;
                let c = time_cpu(o.cpu_reps, || sample::cpu_forward_mip(&fr, &at.face_uv, &ac, &ad, &lodv, 3).map(drop))?;
                let size = format!("{pw}x{ph} fragments, {}x{}x3 atlas, trilinear over {} levels", at.width, at.height, ac.levels);
                out.push(result("texture_sample_trilinear", size, g, c, n as f64, "Mpix/s", o));
            }
        }
    }
    if wants("texture_optimise_step") {
        progress("texture_optimise_step");
        use crate::scene::camera::cube::CubeFace;
        use crate::texture::bake::BakeView;
        use crate::texture::optimise::{self, OptimiseOptions};
        use crate::texture::raster::{self, GpuMesh, Lens};
        use crate::texture::sample::Texture;
        use crate::texture::{atlas, photo, specular};
        let scene = crate::synthetic::generate::Scene::build(crate::synthetic::spec::SceneSpec::preset("tiny")?)?;
        let mesh = crate::scene::Mesh::from_triangles(scene.layout.tris.iter().map(|t| t.v));
        let bvh = raster::mesh_bvh(&mesh)?;
        let gpu = GpuMesh::upload(ctx, &bvh)?;
        let at = atlas::build(&mesh, &atlas::AtlasOptions { max_size: 1024 / k, ..Default::default() })?;
        let mut init = Texture::new(at.width, at.height, 3);
        init.data.iter_mut().enumerate().for_each(|(i, v)| *v = ((i as f32) * 0.377).fract());
        let pose = scene.views[0].pose();
        let img = noise_rgba8(1024 / k, 512 / k, 7);
        let views = [BakeView { pose, image: &img, masked: false }];
        let size = 512 / k;
        let opts = OptimiseOptions { iterations: usize::MAX, size, ..Default::default() };
        let footprints = crate::texture::lod::face_footprints(&mesh, &at.face_uv, at.width, at.height)?;
        let mut opt = optimise::Optimiser::new(ctx, &gpu, &at.face_uv, &footprints, &init, &views, &opts)?;
        let mut t = 0;
        let g = time_encoded(ctx, o.gpu_reps, 32, |enc, prof| {
            t += 1;
            opt.encode_step(enc, t - 1, Some(prof))
        })?;
        // The CPU reference of one iteration on one of those views.
        let face = CubeFace::PosZ;
        let rf = face.rotation();
        let fpose = crate::scene::camera::Pose::new(rf * pose.rotation, rf * pose.translation);
        let pin = CubeFace::pinhole(size);
        let lens = Lens::Pinhole(pin);
        let frags = raster::cpu(&bvh, &fpose, &lens)?.frags;
        let lod = crate::texture::lod::cpu(&frags, &footprints, &fpose, &lens)?;
        let target = crate::resample::erp_to_perspective::cpu(&img, &pin, rf.transpose(), false)?.words;
        let cfg = specular::network(opts.hidden, opts.hidden_layers);
        let mut wts = specular::init_weights(&cfg, 0);
        let mut ks = Texture::new(at.width, at.height, 3);
        let mut kd = init.clone();
        let c = time_cpu(o.cpu_reps.min(3), || {
            let s = optimise::cpu_step(
                &frags,
                &target,
                &at.face_uv,
                &kd,
                Some((&ks, &cfg, &wts)),
                Some((opts.mip_levels, &lod)),
                &fpose,
                &lens,
                &photo::LossWeights::default(),
            )?;
            let p = crate::nn::adam::params(&crate::nn::adam::AdamOptions { lr: opts.lr, beta1: 0.9, beta2: 0.99, eps: 1e-8 }, 0, 1, 1.0);
            let mut m = vec![0f32; kd.data.len()];
            let mut v = m.clone();
            crate::nn::adam::step_cpu(&p, &mut kd.data, &s.d_kd, &mut m, &mut v);
            crate::nn::adam::step_cpu(&p, &mut ks.data, &s.d_ks, &mut m, &mut v);
            let (mut m, mut v) = (vec![0f32; wts.len()], vec![0f32; wts.len()]);
            crate::nn::adam::step_cpu(&p, &mut wts, &s.d_weights, &mut m, &mut v);
            Ok(())
        })?;
        // One item per iteration, scaled so that the throughput column reads iterations/s.
        let size = format!(
            "{size}x{size} view, {}x{} atlas of {} mip levels, diffuse + specular ({} training views)",
            at.width,
            at.height,
            opts.mip_levels,
            opt.views()
        );
        out.push(result("texture_optimise_step", size, g, c, 1e6, "it/s", o));
    }
    if wants("match_descriptors") {
        progress("match_descriptors");
        use crate::sfm::matching::{self, Descriptors};
        let n = (4096 / k as usize).max(64);
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut desc = || Descriptors {
            bytes: (0..n * matching::DESC_BYTES)
                .map(|_| {
                    seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    (seed >> 56) as u8
                })
                .collect(),
        };
        let (a, b) = (desc(), desc());
        let (ga, gb) = (matching::GpuDescriptors::new(ctx, &a)?, matching::GpuDescriptors::new(ctx, &b)?);
        let out_buf = crate::gpu::buffer::storage_zeroed(ctx, "nearest", n as u64 * 16)?;
        let g = time_encoded(ctx, o.gpu_reps.min(7), gb.blocks() as u32, |enc, prof| {
            matching::encode_nearest(ctx, enc, &ga, &gb, &out_buf, Some(prof))
        })?;
        let c = time_cpu(o.cpu_reps.min(2), || {
            std::hint::black_box(matching::nearest_cpu(&a, &b));
            Ok(())
        })?;
        out.push(result("match_descriptors", format!("{n} x {n} x 128 B"), g, c, (n * n) as f64, "Mpair/s", o));
    }
    if wants("ransac_essential") {
        progress("ransac_essential");
        use crate::sfm::ransac::{self, Problem};
        // 500 correspondences between two views, 40% outliers: a typical
        // sparse pair. Outliers do not change the cost; only n and the count do.
        let n = (500 / k as usize).max(16);
        let count = (8192 / k).max(64);
        let rel = crate::scene::camera::Pose::from_center(DMat3::from_rotation_y(0.5), DVec3::new(1.0, 0.1, 0.4));
        let mut seed = 77u32;
        let mut rnd = || {
            seed = ransac::pcg_hash(seed);
            seed as f64 / u32::MAX as f64 * 2.0 - 1.0
        };
        let (mut u1, mut u2) = (vec![], vec![]);
        for i in 0..n {
            let x = DVec3::new(rnd() * 4.0, rnd() * 1.5, rnd() * 4.0 + 0.01);
            u1.push(x);
            u2.push(if i % 5 < 2 { DVec3::new(rnd(), rnd(), rnd() + 0.01) } else { rel.transform(x) });
        }
        let p = Problem::new(u1, u2);
        let th2 = crate::sfm::epipolar::sin2_threshold(0.5);
        let buf = ransac::upload_bearings(ctx, &p)?;
        let out_buf = crate::gpu::buffer::storage_zeroed(ctx, "hypotheses", count as u64 * 64)?;
        let passes = 1 + buf.blocks() as u32;
        let g = time_encoded(ctx, o.gpu_reps, passes, |enc, prof| {
            ransac::encode(ctx, enc, &p, &buf, &out_buf, (1, 0, count), th2, Some(prof))
        })?;
        let c = time_cpu(o.cpu_reps, || {
            std::hint::black_box(ransac::hypotheses_cpu(&p, 1, 0, count, th2));
            Ok(())
        })?;
        out.push(result(
            "ransac_essential",
            format!("{count} hypotheses x {n} correspondences"),
            g,
            c,
            (count as usize * n) as f64,
            "Mscore/s",
            o,
        ));
    }
    if wants("dense_epipolar") || wants("patch_refine") {
        use crate::scene::camera::{Erp, Pose};
        use crate::sfm::dense::{self, DenseEpipolar, PatchRefine};
        // Two panoramas of the textured box room at the dense working width.
        let w = (512 / k).max(64);
        let (ca, cb) = (DVec3::new(0.3, 0.2, -0.4), DVec3::new(-0.6, 0.0, 0.5));
        let pa = Pose::from_center(DMat3::IDENTITY, ca);
        let pb = Pose::from_center(DMat3::from_rotation_y(0.5), cb);
        let (a, _) = crate::synthetic::demo::textured_box_erp(w, &pa);
        let (b, _) = crate::synthetic::demo::textured_box_erp(w, &pb);
        let rel = crate::scene::camera::relative(&pa, &pb);
        let erp = Erp::new(w, w / 2);
        let queries: Vec<DVec3> = (0..w / 2)
            .step_by(8)
            .flat_map(|r| (0..w).step_by(8).map(move |c| (c, r)))
            .map(|(c, r)| erp.pixel_center_bearing(c + 4, r + 4))
            .collect();
        let images = dense::ImagePair { a: &a, b: &b };
        let img = images.upload(ctx)?;
        // Stride 2 scores every other step of the arc: its throughput counts
        // the steps of the arc it covers, so the two rows compare directly.
        for stride in [1, 2] {
            if !wants("dense_epipolar") {
                break;
            }
            progress("dense_epipolar");
            let s = dense::SweepSettings { stride, ..dense::SweepSettings::for_width(w) };
            let job = dense::Job { rel, layers: (0, 1), items: &queries[..] };
            let b = dense::SweepBuffers::for_jobs(ctx, (w, w / 2), &[job], &s)?;
            let groups = crate::gpu::Workgroups::for_items(queries.len() as u64, 64);
            let g = time_encoded(ctx, o.gpu_reps.min(7), 1, |enc, prof| {
                ctx.dispatch_bound::<DenseEpipolar>(enc, &Default::default(), &b.params, &b.binds(&img), groups, Some(prof))?;
                Ok(())
            })?;
            let c = time_cpu(o.cpu_reps.min(2), || {
                std::hint::black_box(dense::search_cpu(&images, &rel, &queries, &s)?);
                Ok(())
            })?;
            let steps = std::f64::consts::PI / s.sweep_step;
            out.push(result(
                "dense_epipolar",
                format!("{} queries, {w}x{} ERP, 7x7 NCC, stride {stride}", queries.len(), w / 2),
                g,
                c,
                queries.len() as f64 * steps,
                "Mstep/s",
                o,
            ));
        }
        if wants("patch_refine") {
            progress("patch_refine");
            let r = dense::RefineSettings::for_width(w);
            let pairs: Vec<(DVec3, DVec3)> =
                queries.iter().map(|u| (*u, pb.transform(crate::synthetic::demo::textured_box_hit(ca, *u)).normalize())).collect();
            let job = dense::Job { rel, layers: (0, 1), items: &pairs[..] };
            let b = dense::RefineBuffers::for_jobs(ctx, (w, w / 2), &[job], &r)?;
            let groups = crate::gpu::Workgroups::for_items(pairs.len() as u64, 64);
            let g = time_encoded(ctx, o.gpu_reps.min(7), 1, |enc, prof| {
                ctx.dispatch_bound::<PatchRefine>(enc, &Default::default(), &b.params, &b.binds(&img), groups, Some(prof))?;
                Ok(())
            })?;
            let c = time_cpu(o.cpu_reps.min(2), || {
                std::hint::black_box(dense::refine_cpu(&images, &rel, &pairs, &r)?);
                Ok(())
            })?;
            let offsets = ((2 * r.search + 1) * (2 * r.search + 1)) as f64;
            out.push(result(
                "patch_refine",
                format!("{} matches, {}^2 offsets", pairs.len(), 2 * r.search + 1),
                g,
                c,
                pairs.len() as f64 * offsets,
                "Moffset/s",
                o,
            ));
        }
    }
    if wants("mvs_sweep") || wants("mvs_consistency") {
        use crate::geometry::mvs::{self, ConsistencyInput, ConsistencyJob, ConsistencySettings, SweepInput, SweepJob, SweepSettings};
        use crate::scene::camera::Pose;
        // Three panoramas of the textured box room; the reference swept
        // against two sources over the whole depth range.
        let w = (128 / k).max(32);
        let poses = [
            Pose::from_center(DMat3::IDENTITY, DVec3::new(0.3, 0.2, -0.4)),
            Pose::from_center(DMat3::from_rotation_y(0.5), DVec3::new(-0.6, 0.0, 0.5)),
            Pose::from_center(DMat3::from_rotation_y(-1.2), DVec3::new(1.1, -0.3, 0.2)),
        ];
        let views: Vec<(Raster, Vec<f32>)> = poses.iter().map(|p| crate::synthetic::demo::textured_box_erp(w, p)).collect();
        let rel = |k: usize| crate::scene::camera::relative(&poses[0], &poses[k]);
        if wants("mvs_sweep") {
            progress("mvs_sweep");
            let sources: Vec<(&Raster, Pose)> = (1..3).map(|k| (&views[k].0, rel(k))).collect();
            let range = vec![[1.0 / 12.0f32, 1.0 / 0.3]; (w * w / 2) as usize];
            let input = SweepInput { reference: &views[0].0, sources: &sources, range: &range };
            let s = SweepSettings { steps: 64, best_k: 2, patch_step: 1.5 * std::f64::consts::TAU / w as f64, min_std: 0.02 };
            let job = SweepJob::new(ctx, &input, &s)?;
            let g = time_encoded(ctx, o.gpu_reps.min(7), 1, |enc, prof| job.encode(ctx, enc, Some(prof)))?;
            let c = time_cpu(o.cpu_reps.min(2), || {
                std::hint::black_box(mvs::sweep_cpu(&input, &s)?);
                Ok(())
            })?;
            out.push(result("mvs_sweep", format!("{w}x{} ERP, 2 sources, 64 depths, 5x5 NCC", w / 2), g, c, job.steps(), "Mdepth/s", o));
        }
        if wants("mvs_consistency") {
            progress("mvs_consistency");
            let w = w * 4;
            let views: Vec<Vec<f32>> = poses.iter().map(|p| crate::synthetic::demo::textured_box_erp(w, p).1).collect();
            let sources: Vec<(&[f32], Pose)> = (1..3).map(|k| (views[k].as_slice(), rel(k))).collect();
            let input = ConsistencyInput { width: w, height: w / 2, reference: &views[0], sources: &sources };
            let s = ConsistencySettings { min_agree: 1, angle_tol: 2.0 * std::f64::consts::TAU / w as f64, rel_tol: 0.015 };
            let job = ConsistencyJob::new(ctx, &input, &s)?;
            let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| job.encode(ctx, enc, Some(prof)))?;
            let c = time_cpu(o.cpu_reps, || {
                std::hint::black_box(mvs::consistency_cpu(&input, &s)?);
                Ok(())
            })?;
            out.push(result("mvs_consistency", format!("{w}x{} depth, 2 sources", w / 2), g, c, (w * w / 2) as f64, "Mpix/s", o));
        }
    }
    if wants("vlad_aggregate") {
        progress("vlad_aggregate");
        use crate::sfm::matching::Descriptors;
        use crate::sfm::retrieval::{self, VladAggregate};
        let (n, words) = ((2000 / k as usize).max(16), 64usize);
        let mut seed = 5u32;
        let mut bytes = |len: usize| -> Vec<u8> {
            (0..len)
                .map(|_| {
                    seed = crate::sfm::ransac::pcg_hash(seed);
                    (seed >> 24) as u8
                })
                .collect()
        };
        let d = Descriptors { bytes: bytes(n * 128) };
        let c = Descriptors { bytes: bytes(words * 128) };
        let assign: Vec<u32> = (0..n as u32).map(|i| crate::sfm::ransac::pcg_hash(i) % words as u32).collect();
        let (params, [db, mb, sb, cb]) = retrieval::vlad_buffers(ctx, &d, &assign, &c)?;
        let out_buf = crate::gpu::buffer::storage_zeroed(ctx, "vlad", (words * 128 * 4) as u64)?;
        let groups = crate::gpu::Workgroups::for_items(words as u64, 1);
        let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| {
            ctx.dispatch::<VladAggregate>(enc, &params, &[&db, &mb, &sb, &cb, &out_buf], groups, Some(prof))?;
            Ok(())
        })?;
        let cpu = time_cpu(o.cpu_reps, || {
            std::hint::black_box(retrieval::vlad_cpu(&d, &assign, &c)?);
            Ok(())
        })?;
        out.push(result("vlad_aggregate", format!("{n} descriptors, {words} words"), g, cpu, (n * 128) as f64, "Melem/s", o));
    }
    if ["gaussian_blur", "downsample2", "gray_from_rgba8", "dog_extrema", "sift_describe"].iter().any(|k| wants(k)) {
        use crate::sfm::features::{describe, detect, planes};
        let side = 640 / k;
        let mut p = planes::Planes::new(side, side, 6);
        let mut seed = 12345u64;
        for v in p.data.iter_mut() {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            *v = (seed >> 40) as f32 / (1u64 << 24) as f32;
        }
        let smooth = planes::blur_cpu(&p, 1.2)?;
        let gp = planes::GpuPlanes::upload(ctx, &smooth)?;
        let size = format!("6 x {side}x{side} f32");
        if wants("gaussian_blur") {
            progress("gaussian_blur");
            let w = planes::gaussian_weights(1.6)?;
            let tmp = planes::GpuPlanes::zeroed(ctx, side, side, 6)?;
            let out_p = planes::GpuPlanes::zeroed(ctx, side, side, 6)?;
            let (px, py) = (planes::blur_params(&gp, 0, &w), planes::blur_params(&gp, 1, &w));
            let g = time_encoded(ctx, o.gpu_reps, 2, |enc, prof| {
                ctx.dispatch::<planes::GaussianBlur>(enc, &px, &[&gp.buf, &tmp.buf], planes::blur_groups(&px), Some(prof))?;
                ctx.dispatch::<planes::GaussianBlur>(enc, &py, &[&tmp.buf, &out_p.buf], planes::blur_groups(&py), Some(prof))?;
                Ok(())
            })?;
            let c = time_cpu(o.cpu_reps, || planes::blur_cpu(&smooth, 1.6).map(drop))?;
            out.push(result("gaussian_blur", format!("{size}, sigma 1.6, both passes"), g, c, (6 * side * side) as f64, "Mpix/s", o));
        }
        if wants("downsample2") {
            progress("downsample2");
            let half = planes::GpuPlanes::zeroed(ctx, planes::half(side), planes::half(side), 6)?;
            let (tx, per) = crate::resample::tiles(half.width, half.height);
            let params = planes::DownParams {
                src_width: side,
                src_height: side,
                width: half.width,
                height: half.height,
                layers: 6,
                tiles_x: tx,
                tiles_per_layer: per,
                _pad: 0,
            };
            let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| {
                ctx.dispatch::<planes::Downsample2>(
                    enc,
                    &params,
                    &[&gp.buf, &half.buf],
                    crate::gpu::Workgroups(per as u64 * 6),
                    Some(prof),
                )?;
                Ok(())
            })?;
            let c = time_cpu(o.cpu_reps, || {
                std::hint::black_box(planes::downsample2_cpu(&smooth));
                Ok(())
            })?;
            out.push(result("downsample2", format!("{size} -> half"), g, c, (6 * half.width * half.height) as f64, "Mpix/s", o));
        }
        if wants("gray_from_rgba8") {
            progress("gray_from_rgba8");
            let words: Vec<u32> = (0..6 * side * side).map(|i| i.wrapping_mul(2654435761) | 0xff00_0000).collect();
            let rgba = crate::gpu::upload_words(ctx, "rgba", &words)?;
            let (gray, valid_p) = (planes::GpuPlanes::zeroed(ctx, side, side, 6)?, planes::GpuPlanes::zeroed(ctx, side, side, 6)?);
            let (tx, per) = crate::resample::tiles(side, side);
            let params = planes::GrayParams { width: side, height: side, layers: 6, tiles_x: tx, tiles_per_layer: per, _pad: [0; 3] };
            let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| {
                ctx.dispatch::<planes::GrayFromRgba8>(
                    enc,
                    &params,
                    &[&rgba, &gray.buf, &valid_p.buf],
                    crate::gpu::Workgroups(per as u64 * 6),
                    Some(prof),
                )?;
                Ok(())
            })?;
            let c = time_cpu(o.cpu_reps, || {
                std::hint::black_box(planes::gray_cpu(&words, side, side, 6));
                Ok(())
            })?;
            out.push(result("gray_from_rgba8", format!("6 x {side}x{side} rgba8"), g, c, (6 * side * side) as f64, "Mpix/s", o));
        }
        let opts = detect::DetectOptions::default();
        let levels_cpu = detect::octave_cpu(smooth.clone(), &opts)?;
        let levels: Vec<planes::GpuPlanes> = levels_cpu.iter().map(|l| planes::GpuPlanes::upload(ctx, l)).collect::<Result<_>>()?;
        let mut ones = planes::Planes::new(side, side, 6);
        ones.data.iter_mut().for_each(|v| *v = 1.0);
        let valid = planes::GpuPlanes::upload(ctx, &ones)?;
        if wants("dog_extrema") {
            progress("dog_extrema");
            let kp_buf = crate::gpu::buffer::storage_zeroed(ctx, "keypoints", opts.max_keypoints as u64 * 32)?;
            let counter = crate::gpu::buffer::storage_zeroed(ctx, "counts", 8)?;
            let cand = crate::gpu::buffer::storage_zeroed(ctx, "candidates", 6 * side as u64 * side as u64 * 4)?;
            let mut params = detect::params(side, side, 6, 0, 2, &opts).context("bench planes inside the border")?;
            let bufs = [&levels[1].buf, &levels[2].buf, &levels[3].buf, &levels[4].buf, &valid.buf, &kp_buf, &counter, &cand].map(|b| &**b);
            let all = detect::candidate_groups(&params);
            // The second dispatch's size is the first's count: one untimed run finds it.
            ctx.run::<detect::DogCandidates>(&params, &bufs, all)?;
            params.candidates = crate::gpu::readback_words(ctx, &counter)?[1];
            let g = time_encoded(ctx, o.gpu_reps, 2, |enc, prof| {
                enc.clear_buffer(&counter, 0, None);
                ctx.dispatch::<detect::DogCandidates>(enc, &params, &bufs, all, Some(&mut *prof))?;
                let refine = crate::gpu::Workgroups::for_items(params.candidates as u64, 64);
                Ok(ctx.dispatch::<detect::DogExtrema>(enc, &params, &bufs, refine, Some(prof))?)
            })?;
            let c = time_cpu(o.cpu_reps, || {
                std::hint::black_box(detect::detect_cpu(
                    [&levels_cpu[1], &levels_cpu[2], &levels_cpu[3], &levels_cpu[4]],
                    &ones,
                    0,
                    2,
                    &opts,
                ));
                Ok(())
            })?;
            out.push(result("dog_extrema", format!("{size}, one level"), g, c, (6 * side * side) as f64, "Mpix/s", o));
        }
        if wants("sift_describe") {
            progress("sift_describe");
            let kps = detect::detect_cpu([&levels_cpu[1], &levels_cpu[2], &levels_cpu[3], &levels_cpu[4]], &ones, 0, 2, &opts);
            let times: Vec<f64> = (0..o.gpu_reps.min(7))
                .map(|_| {
                    let t = Instant::now();
                    describe::describe_gpu(ctx, &levels[2], &kps).map(|_| t.elapsed().as_secs_f64() * 1e3)
                })
                .collect::<Result<_>>()?;
            let c = time_cpu(o.cpu_reps, || {
                std::hint::black_box(describe::describe_cpu(&levels_cpu[2], &kps));
                Ok(())
            })?;
            out.push(result(
                "sift_describe",
                format!("{} keypoints (with upload and readback)", kps.len()),
                (median(times), Timing::Wall),
                c,
                // result() reports items per microsecond: scale to thousands per second.
                kps.len() as f64 * 1e3,
                "kkp/s",
                o,
            ));
        }
    }
    if wants("ba_linearize") {
        progress("ba_linearize");
        use crate::sfm::bundle::{self, linearize};
        let (p, _, _) = bundle::synthetic(64, (40_000 / (k * k)) as usize, 0.01);
        let st = linearize::Structure::new(&p);
        let gp = linearize::GpuProblem::new(ctx, &p, &st)?;
        gp.upload(ctx, &p);
        let loss = bundle::Loss::soft_l1_deg(0.5);
        let g = time_encoded(ctx, o.gpu_reps, 3, |enc, prof| gp.encode(ctx, enc, loss, Some(prof)))?;
        let c = time_cpu(o.cpu_reps, || {
            std::hint::black_box(linearize::linearize_cpu(&p, &st, loss));
            Ok(())
        })?;
        let n = p.observations.len();
        out.push(result(
            "ba_linearize",
            format!("{n} observations, {} cameras, {} points (with both reductions)", p.cameras.len(), p.points.len()),
            g,
            c,
            n as f64,
            "Mobs/s",
            o,
        ));
    }
    if wants("p3p_score") {
        progress("p3p_score");
        use crate::sfm::absolute_pose;
        let n = (4000 / k) as usize;
        let x: Vec<glam::DVec3> = (0..n)
            .map(|i| glam::DVec3::new((i as f64 * 1.3).sin() * 4.0, (i as f64 * 0.7).cos() * 1.5, (i as f64 * 2.9).cos() * 4.0))
            .collect();
        let truth = crate::scene::camera::Pose::from_center(glam::DMat3::from_rotation_y(0.8), glam::DVec3::new(0.2, 0.0, 0.5));
        let u: Vec<glam::DVec3> = x.iter().map(|p| truth.transform(*p).normalize()).collect();
        let poses: Vec<crate::scene::camera::Pose> = (0..1024)
            .map(|i| {
                let w = glam::DVec3::new((i as f64).sin(), (i as f64 * 0.3).cos(), 0.2) * 0.001 * (i % 50) as f64;
                crate::scene::camera::Pose::new(crate::linalg::exp_so3(w) * truth.rotation, truth.translation + w)
            })
            .collect();
        let cos_th = 1f64.to_radians().cos();
        let corr = absolute_pose::GpuCorrespondences::new(ctx, &u, &x)?;
        let blocks = n.div_ceil(absolute_pose::SCORE_CHUNK) as u32;
        let g = time_encoded(ctx, o.gpu_reps, blocks, |enc, prof| corr.encode(ctx, enc, &poses, cos_th, Some(prof)).map(|_| ()))?;
        let c = time_cpu(o.cpu_reps, || {
            std::hint::black_box(absolute_pose::score_cpu(&u, &x, &poses, cos_th));
            Ok(())
        })?;
        out.push(result(
            "p3p_score",
            format!("{} poses x {n} correspondences", poses.len()),
            g,
            c,
            (poses.len() * n) as f64,
            "Mtests/s",
            o,
        ));
    }
    if wants("marching_cubes") {
        progress("marching_cubes");
        use crate::geometry::marching_cubes::{self, GpuSlab, Grid};
        let d = (160 / k).max(8);
        // A torus in a box, as a stand-in for an SDF's level set.
        let g = Grid::sample([d, d, d], glam::Vec3::splat(-1.0), 2.0 / (d - 1) as f32, |p| {
            glam::Vec2::new(glam::Vec2::new(p.x, p.z).length() - 0.55, p.y).length() - 0.25
        });
        let table = marching_cubes::upload_table(ctx)?;
        let mut slab = GpuSlab::new(ctx, &g, 0, 0.0)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        let _keep = slab.encode_count(ctx, &mut enc, &table, None)?;
        ctx.submit_checked("marching_cubes bench", enc)?;
        let (nv, nt) = slab.totals(ctx)?;
        slab.allocate(ctx, nv, nt)?;
        let g_time = time_encoded(ctx, o.gpu_reps, 16, |enc, prof| {
            let _keep = slab.encode_count(ctx, enc, &table, Some(&mut *prof))?;
            slab.encode_emit(ctx, enc, &table, Some(prof))
        })?;
        let c = time_cpu(o.cpu_reps, || marching_cubes::cpu(&g, 0.0).map(drop))?;
        out.push(result(
            "marching_cubes",
            format!("{d}^3 grid -> {nv} vertices, {nt} triangles (classify, 2 scans, emit)"),
            g_time,
            c,
            g.len() as f64,
            "Mvoxel/s",
            o,
        ));
    }
    if wants("hash_encode") {
        progress("hash_encode");
        use crate::geometry::hash_grid::{self, Bounds, GpuHashGrid, HashGridConfig};
        use crate::gpu::Scatter;
        let cfg = HashGridConfig::default();
        let b = Bounds { min: glam::Vec3::splat(-4.0), size: glam::Vec3::splat(8.0) };
        let table: Vec<f32> = (0..cfg.table_entries() * hash_grid::FEATURES).map(|i| ((i as f32) * 0.618).fract() - 0.5).collect();
        let n = (1u32 << 16) / (k * k);
        let pts: Vec<glam::Vec3> = (0..n)
            .map(|i| glam::Vec3::new((i as f32 * 0.7548).fract(), (i as f32 * 0.5698).fract(), (i as f32 * 0.3341).fract()) * 8.0 - 4.0)
            .collect();
        let grid = GpuHashGrid::new(ctx, cfg, b, &table)?;
        let pos = hash_grid::upload_positions(ctx, &pts)?;
        let dim = cfg.output_dim();
        let feats = crate::gpu::buffer::storage_zeroed(ctx, "bench features", (n as usize * dim * 4) as u64)?;
        let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| grid.encode_forward(ctx, enc, n, &pos, &feats, Some(prof)))?;
        let c = time_cpu(o.cpu_reps, || hash_grid::encode_cpu(&cfg, &b, &table, &pts).map(drop))?;
        let size = format!("{n} points x {} levels x 2 features, 2^{} entries per level", cfg.levels, cfg.log2_table);
        out.push(result("hash_encode", size.clone(), g, c, n as f64, "Mpoint/s", o));
        let d: Vec<f32> = (0..n as usize * dim).map(|i| ((i as f32) * 0.377).fract() - 0.5).collect();
        let dbuf = crate::gpu::buffer::upload_array(ctx, "bench d_features", &d)?;
        let c = time_cpu(o.cpu_reps, || hash_grid::backward_cpu(&cfg, &b, &pts, &d).map(drop))?;
        // The scatter alone, as training runs it: the fixed-point sums go
        // straight to `adam_fixed`, so no resolve (its own row below).
        for s in Scatter::available(ctx) {
            let d_table = grid.gradient(ctx, s)?;
            let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| grid.encode_backward(ctx, enc, n, &pos, &dbuf, &d_table, Some(prof)))?;
            out.push(result(&format!("hash_encode_backward{}", s.suffix()), size.clone(), g, c, n as f64, "Mpoint/s", o));
            if s == Scatter::FixedPoint {
                // The resolve alone, of the whole table: the part of the
                // above that does not shrink with the batch.
                let values = d_table.n as usize;
                let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| Ok(d_table.encode_resolve(ctx, enc, Some(prof))?))?;
                let words: Vec<u64> = (0..values).map(|i| (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)).collect();
                let c = time_cpu(o.cpu_reps, || {
                    std::hint::black_box(words.iter().map(|&w| crate::gpu::scatter::fixed_decode(w)).collect::<Vec<f32>>());
                    Ok(())
                })?;
                out.push(result("fixed_resolve", format!("{values} values (the hash table)"), g, c, values as f64, "Mvalue/s", o));
            }
        }
    }
    if wants("mlp") {
        progress("mlp");
        use crate::nn::mlp::{self, Activation, GpuBatch, MlpConfig};
        let cfg = MlpConfig { dims: vec![35, 64, 16], activation: Activation::Softplus { beta: 100.0 } };
        let n = (1usize << 14) / (k * k) as usize;
        let w = cfg.init(1);
        let x: Vec<f32> = (0..n * cfg.input_dim()).map(|i| ((i as f32) * 0.618).fract() - 0.5).collect();
        let d: Vec<f32> = (0..n * cfg.output_dim()).map(|i| ((i as f32) * 0.377).fract() - 0.5).collect();
        let wbuf = crate::gpu::buffer::upload_array(ctx, "bench mlp weights", &w)?;
        let batch = GpuBatch::new(ctx, &cfg, n)?;
        ctx.queue.write_buffer(&batch.inputs, 0, bytemuck::cast_slice(&x));
        ctx.queue.write_buffer(&batch.d_outputs, 0, bytemuck::cast_slice(&d));
        let size = format!("{n} points, {:?} softplus", cfg.dims);
        let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| mlp::encode_forward(ctx, enc, &cfg, &wbuf, &batch, Some(prof)))?;
        let c = time_cpu(o.cpu_reps, || mlp::forward_cpu(&cfg, &w, &x).map(drop))?;
        out.push(result("mlp_forward", size.clone(), g, c, n as f64, "Mpoint/s", o));
        let (_, trace) = mlp::forward_cpu(&cfg, &w, &x)?;
        let g = time_encoded(ctx, o.gpu_reps, 3, |enc, prof| mlp::encode_backward(ctx, enc, &cfg, &wbuf, &batch, Some(prof)))?;
        let c = time_cpu(o.cpu_reps, || mlp::backward_cpu(&cfg, &w, &trace, &d).map(drop))?;
        out.push(result("mlp_backward (+ weight_grad, grad_reduce)", size, g, c, n as f64, "Mpoint/s", o));
    }
    if wants("volume_render") {
        progress("volume_render");
        use crate::geometry::render::{self, GpuRays, RayOut, Sample};
        let (n, per) = ((1usize << 14) / (k * k) as usize, 128usize);
        let ranges: Vec<[u32; 2]> = (0..n).map(|r| [(r * per) as u32, per as u32]).collect();
        let samples: Vec<Sample> = (0..n * per)
            .map(|i| {
                let t = 0.05 + 0.03 * (i % per) as f32;
                let surface = 1.0 + ((i / per) as f32 * 0.618).fract() * 2.0;
                Sample { t, delta: 0.03, sdf: surface - t, _pad: 0.0, color: [0.5, 0.4, 0.3, 0.0] }
            })
            .collect();
        let beta = 0.02;
        let rays = GpuRays::new(ctx, &ranges, &samples, beta)?;
        let d = vec![RayOut { color: [0.1, -0.2, 0.3], depth: 0.5, opacity: -0.1, _pad: [0.0; 3] }; n];
        ctx.queue.write_buffer(&rays.d_rays, 0, bytemuck::cast_slice(&d));
        let size = format!("{n} rays x {per} samples");
        let g = time_encoded(ctx, o.gpu_reps, 2, |enc, prof| {
            rays.encode_forward(ctx, enc, beta, Some(&mut *prof))?;
            rays.encode_backward(ctx, enc, beta, Some(prof))
        })?;
        let c = time_cpu(o.cpu_reps, || render::backward_cpu(&ranges, &samples, beta, &d).map(drop))?;
        out.push(result("volume_render (+ backward)", size, g, c, (n * per) as f64, "Msample/s", o));
    }
    if wants("field_glue") {
        progress("field_glue");
        use crate::geometry::field::{self, ColourInputs, ColourInputsBackward, GlueParams, PackParams, Prior, SdfPack, SdfUnpack};
        use crate::gpu::buffer;
        let n = (1usize << 15) / (k * k) as usize;
        let (so, ci) = (field::SDF_OUTPUTS, field::COLOUR_INPUTS);
        let wave = |len: usize, a: f32| -> Vec<f32> { (0..len).map(|i| ((i as f32) * a).fract() - 0.5).collect() };
        let (pos, dirs, sdf_out, colour, d, d_in) =
            (wave(3 * n, 0.618), wave(3 * n, 0.377), wave(so * n, 0.291), wave(3 * n, 0.713), wave(4 * n, 0.157), wave(ci * n, 0.443));
        let prior = Prior { centre: glam::Vec3::ZERO, radius: 0.5, sign: -1.0 };
        let up = |v: &[f32]| buffer::upload_array(ctx, "bench glue", v);
        let (bpos, bdirs, bout, bcol, bd, bdin) = (up(&pos)?, up(&dirs)?, up(&sdf_out)?, up(&colour)?, up(&d)?, up(&d_in)?);
        let z = |words: usize| buffer::storage_zeroed(ctx, "bench glue out", (words * 4) as u64);
        let (cin, samples, dcol, dout) = (z(ci * n)?, z(8 * n)?, z(3 * n)?, z(so * n)?);
        let groups = crate::gpu::Workgroups::for_items(n as u64, ctx.pipeline::<SdfPack>()?.group_size());
        let (glue, pack) = (GlueParams::new(n), PackParams::new(&prior, n));
        let g = time_encoded(ctx, o.gpu_reps, 4, |enc, prof| {
            ctx.dispatch::<ColourInputs>(enc, &glue, &[&bdirs, &bout, &cin], groups, Some(&mut *prof))?;
            ctx.dispatch::<SdfPack>(enc, &pack, &[&bpos, &bout, &bcol, &samples], groups, Some(&mut *prof))?;
            ctx.dispatch::<SdfUnpack>(enc, &glue, &[&bcol, &bd, &dcol], groups, Some(&mut *prof))?;
            ctx.dispatch::<ColourInputsBackward>(enc, &glue, &[&bd, &bdin, &dout], groups, Some(prof))?;
            Ok(())
        })?;
        let v3 = |v: &[f32], i: usize| glam::Vec3::from_slice(&v[3 * i..3 * i + 3]);
        let c = time_cpu(o.cpu_reps, || {
            let mut sink = 0f32;
            for i in 0..n {
                sink += field::colour_inputs_cpu(v3(&dirs, i), &sdf_out[so * i..so * (i + 1)])[3];
                let rgb = [colour[3 * i], colour[3 * i + 1], colour[3 * i + 2]];
                sink += field::pack_cpu(&prior, v3(&pos, i), sdf_out[so * i], rgb).0;
                sink += field::unpack_cpu(rgb, [d[4 * i], d[4 * i + 1], d[4 * i + 2], d[4 * i + 3]])[0];
                sink += field::colour_inputs_backward_cpu(d[4 * i + 3], &d_in[ci * i..ci * (i + 1)])[1];
            }
            std::hint::black_box(sink);
            Ok(())
        })?;
        let size = format!("{n} samples: colour_inputs, sdf_pack, sdf_unpack, colour_inputs_backward");
        out.push(result("field_glue", size, g, c, n as f64, "Msample/s", o));
    }
    if wants("field_train_step") {
        progress("field_train_step");
        use crate::geometry::field::{self, Field, FieldConfig, Prior, TrainOptions, Trainer};
        use crate::geometry::hash_grid::{Bounds, HashGridConfig};
        let data = field::sphere_rays(4, 32);
        let bounds = Bounds { min: glam::Vec3::splat(-1.0), size: glam::Vec3::splat(2.0) };
        let cfg = FieldConfig {
            hash: HashGridConfig::default(),
            hidden: 64,
            colour_hidden: 64,
            prior: Prior { centre: glam::Vec3::ZERO, radius: 0.5, sign: 1.0 },
            seed: 1,
        };
        let f = Field::new(ctx, cfg, bounds)?;
        let (rays, spr) = ((512 / k) as usize, (64 / k.min(8)) as usize);
        let opts = TrainOptions { rays_per_batch: rays, samples_per_ray: spr, ..Default::default() };
        let mut t = Trainer::new(ctx, &f, opts)?;
        t.step(ctx, &f, &data)?;
        let times: Vec<f64> = (0..o.gpu_reps.min(5))
            .map(|_| {
                let s = Instant::now();
                t.step(ctx, &f, &data).map(|_| s.elapsed().as_secs_f64() * 1e3)
            })
            .collect::<Result<_>>()?;
        out.push(result(
            "field_train_step",
            format!("{rays} rays x {spr} samples + eikonal, 16x2 hash levels 2^19, 64 hidden (no CPU twin of a whole step)"),
            (median(times), Timing::Wall),
            f64::NAN,
            // result() reports items per microsecond: scale to thousands per second.
            rays as f64 * 1e3,
            "kray/s",
            o,
        ));
    }
    if wants("adam") {
        progress("adam");
        use crate::nn::adam::{self, AdamOptions, GpuAdam};
        let n = (1usize << 24) / (k * k) as usize;
        let vals: Vec<f32> = (0..n).map(|i| ((i as f32) * 0.618).fract()).collect();
        let grads: Vec<f32> = (0..n).map(|i| ((i as f32) * 0.377).fract() - 0.5).collect();
        let vbuf = crate::gpu::buffer::upload_array(ctx, "bench adam values", &adam::pad(&vals))?;
        let gbuf = crate::gpu::buffer::upload_array(ctx, "bench adam grads", &adam::pad(&grads))?;
        let mut opt = GpuAdam::new(ctx, AdamOptions::default(), n)?;
        let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| opt.encode_step(ctx, enc, &vbuf, &gbuf, 1.0, Some(prof)))?;
        let (mut v2, mut m, mut vv) = (vals.clone(), vec![0f32; n], vec![0f32; n]);
        let p = adam::params(&AdamOptions::default(), n as u32, 1, 1.0);
        let c = time_cpu(o.cpu_reps, || {
            adam::step_cpu(&p, &mut v2, &grads, &mut m, &mut vv);
            Ok(())
        })?;
        out.push(result("adam", format!("{n} parameters (the default hash table)"), g, c, n as f64, "Mparam/s", o));
        // From fixed-point sums, decoded in the step: what training runs.
        use crate::gpu::{scatter, Scatter, ScatterTarget};
        let fixed = ScatterTarget::new(ctx, "bench adam sums", adam::padded(n) as u32, adam::padded(n) as u64 * 4, Scatter::FixedPoint)?;
        let sums: Vec<u64> = grads.iter().map(|&x| scatter::fixed_encode(x)).collect();
        fixed.write_sums(ctx, &sums)?;
        let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| opt.encode_step_scattered(ctx, enc, &vbuf, &fixed, 1.0, Some(prof)))?;
        let c = time_cpu(o.cpu_reps, || {
            let decoded: Vec<f32> = sums.iter().map(|&s| scatter::fixed_decode(s)).collect();
            adam::step_cpu(&p, &mut v2, &decoded, &mut m, &mut vv);
            Ok(())
        })?;
        out.push(result("adam_fixed", format!("{n} parameters from fixed-point sums"), g, c, n as f64, "Mparam/s", o));
    }
    if wants("scan") {
        progress("scan");
        let n = (1u32 << 22) / (k * k);
        let words: Vec<u32> = (0..n).map(|i| i % 4).collect();
        let buf = crate::gpu::buffer::upload_words(ctx, "scan bench", &words)?;
        let g = time_encoded(ctx, o.gpu_reps, 8, |enc, prof| {
            crate::gpu::scan::encode_exclusive(ctx, enc, &buf, n, Some(prof))?;
            Ok(())
        })?;
        let c = time_cpu(o.cpu_reps, || {
            std::hint::black_box(crate::gpu::scan::cpu(&words));
            Ok(())
        })?;
        out.push(result("scan", format!("exclusive prefix sum of {n} u32"), g, c, n as f64, "Mword/s", o));
    }
    if wants("iota") {
        progress("iota");
        let n = (1u32 << 24) / (k * k);
        let buf = crate::gpu::buffer::storage_zeroed(ctx, "iota", n as u64 * 4)?;
        let params = iota::Params { n, a: 3, b: 1, base: 0 };
        let groups = crate::gpu::Workgroups::for_items(n as u64, ctx.pipeline::<iota::Iota>()?.group_size());
        let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| {
            ctx.dispatch::<iota::Iota>(enc, &params, &[&buf], groups, Some(prof))?;
            Ok(())
        })?;
        let c = time_cpu(o.cpu_reps, || {
            std::hint::black_box(iota::cpu(n, 3, 1));
            Ok(())
        })?;
        out.push(result("iota", format!("{n} u32 writes"), g, c, n as f64 * 4.0 / 1e3, "GB/s", o));
    }
    Ok(out)
}

pub fn format_table(adapter: &str, rows: &[BenchResult]) -> String {
    let mut s = format!("adapter: {adapter}\n");
    s.push_str(&format!("{:<20} {:<36} {:>10} {:>10} {:>9} {:>14}\n", "kernel", "size", "gpu ms", "cpu ms", "cpu/gpu", "throughput"));
    for r in rows {
        let gpu = format!("{:.3}{}", r.gpu_median_ms, if r.gpu_timing == "wall" { "*" } else { "" });
        s.push_str(&format!(
            "{:<20} {:<36} {:>10} {:>10} {:>9} {:>9.1} {}\n",
            r.kernel,
            r.size,
            gpu,
            if r.cpu_median_ms.is_nan() { "-".to_string() } else { format!("{:.3}", r.cpu_median_ms) },
            if r.speedup.is_nan() { "-".to_string() } else { format!("{:.1}x", r.speedup) },
            r.throughput,
            r.throughput_unit
        ));
    }
    if rows.iter().any(|r| r.gpu_timing == "wall") {
        s.push_str("* wall clock: the row includes upload and readback, or the adapter has no timestamp queries\n");
    }
    s
}
