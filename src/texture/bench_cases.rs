//! The bench cases of these kernels (`im360-gpu bench`): each makes its
//! inputs, times the kernel on the GPU and its CPU reference on the same
//! input, and reports a throughput.

use crate::bench::{noise_rgba8, result, time_cpu, time_encoded, Bench, BenchCase, BenchResult, Case};
use crate::scene::camera::Pinhole;
use anyhow::Result;

/// Every case of this module, for the bench registry.
pub const BENCH: &[&dyn BenchCase] = &[
    &Case {
        kernels: &[
            "raster_mesh",
            "texture_sample_backward_fixed",
            "texture_sample_backward_cas",
            "texture_sample",
            "face_view_score",
            "texture_bake",
            "texture_lod",
            "mip_build",
            "mip_adjoint",
            "texture_sample_trilinear",
        ],
        run: raster_mesh,
    },
    &Case { kernels: &["texture_optimise_step"], run: texture_optimise_step },
    &Case { kernels: &["texture_pose_grad", "texture_vertex_grad_fixed"], run: texture_pose_grad },
];

/// `texture_pose_grad` (with `texture_pose_sum`) and
/// `texture_vertex_grad_fixed`: one 512 x 512 cube face of the tiny scene
/// (at full size) on a 4-level chain.
fn texture_pose_grad(b: &Bench) -> Result<Vec<BenchResult>> {
    use crate::texture::pose_grad::{self, GpuViewInputs, SumOptions, ViewInputs};
    use crate::texture::raster::{self, Lens};
    use crate::texture::{atlas, lod, mip, photo};
    let (ctx, o, k) = (b.ctx, b.o, b.k);
    let scene = crate::synthetic::generate::Scene::build(crate::synthetic::spec::SceneSpec::preset("tiny")?)?;
    let mesh = crate::scene::Mesh::from_triangles(scene.layout.tris.iter().map(|t| t.v));
    let bvh = raster::mesh_bvh(&mesh)?;
    let pose = scene.views[0].pose();
    let lens = Lens::Pinhole(Pinhole::from_fov(512 / k, 512 / k, std::f64::consts::FRAC_PI_2));
    let frags = raster::cpu(&bvh, &pose, &lens)?.frags;
    let n = frags.len();
    let at = atlas::build(&mesh, &atlas::AtlasOptions { max_size: 1024 / k, ..Default::default() })?;
    let chain = mip::MipChain::new(at.width, at.height, 3, 4);
    let mut texels: Vec<f32> = (0..chain.values()).map(|i| ((i as f32) * 0.377).fract()).collect();
    mip::cpu_build(&chain, &mut texels)?;
    let fp = lod::face_footprints(&mesh, &at.face_uv, at.width, at.height)?;
    let lods = lod::cpu(&frags, &fp, &pose, &lens)?;
    let target: Vec<u32> = noise_rgba8(512 / k, 512 / k, 8).words.iter().map(|w| w | 0xff00_0000).collect();
    let diffuse: Vec<f32> = (0..3 * n).map(|i| ((i as f32) * 0.618).fract()).collect();
    let planes = photo::cpu_compose(&frags, &target, &diffuse, None)?;
    let d_rgb: Vec<f32> = (0..3 * n).map(|i| ((i as f32) * 0.377).fract() - 0.5).collect();
    let verts = pose_grad::face_vertices(&mesh)?;
    let v = ViewInputs {
        frags: &frags,
        face_uv: &at.face_uv,
        face_verts: &verts,
        texels: &texels,
        chain,
        lod: &lods,
        d_rgb: &d_rgb,
        planes: &planes,
    };
    let so = SumOptions { center: pose.center().as_vec3(), lod_bias: 1.0, l1_scale: 0.8 / (3 * n) as f32, floor: 0.02 };
    let up = |label: &str, data: &[f32]| crate::gpu::buffer::upload_array(ctx, label, data);
    let fb = crate::gpu::buffer::upload_array(ctx, "bench fragments", &frags)?;
    let (uvb, vb, tb, lb) =
        (up("bench uvs", &at.face_uv)?, up("bench corners", &verts)?, up("bench texels", &texels)?, up("bench lod", &lods)?);
    let (db, pb) = (up("bench d_rgb", &d_rgb)?, up("bench planes", &planes)?);
    let partials = crate::gpu::buffer::storage_zeroed(ctx, "bench partials", pose_grad::partials_bytes(n as u32))?;
    let accum = crate::gpu::buffer::storage_zeroed(ctx, "bench sums", pose_grad::SUMS as u64 * 4)?;
    let inputs = GpuViewInputs { frags: &fb, face_uv: &uvb, face_verts: &vb, texels: &tb, lod: Some(&lb), d_rgb: &db, planes: &pb };
    let size = format!("{0}x{0} view, {1}x{2}x3 chain of 4", 512 / k, chain.width, chain.height);
    let mut out = Vec::new();
    if b.wants("texture_pose_grad") {
        let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| {
            pose_grad::encode(ctx, enc, n as u32, &chain, &inputs, &so, &partials, &accum, 0, Some(prof))
        })?;
        let c = time_cpu(o.cpu_reps, || pose_grad::cpu(&v, &so).map(drop))?;
        out.push(result("texture_pose_grad", size.clone(), g, c, n as f64, "Mpix/s", o));
    }
    if b.wants("texture_vertex_grad_fixed") {
        use crate::texture::vertex_grad::{self, GpuInputs, GradOptions, MeshInputs, Params};
        let mi = MeshInputs::new(&mesh)?;
        let go = GradOptions { center: so.center, lod_bias: so.lod_bias, scale: n as f32 };
        let (ids, normals) = (crate::gpu::buffer::upload_array(ctx, "bench face ids", &mi.face_ids)?, up("bench normals", &mi.normals)?);
        let sums = crate::gpu::buffer::storage_zeroed(ctx, "bench vertex sums", vertex_grad::sums_bytes(mi.vertices()))?;
        let gi = GpuInputs { view: inputs, face_ids: &ids, normals: &normals };
        let p = Params::new(n as u32, &chain, &go);
        let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| vertex_grad::encode(ctx, enc, &p, &gi, &sums, Some(prof)))?;
        let c = time_cpu(o.cpu_reps, || vertex_grad::cpu(&v, &mi, &go).map(drop))?;
        out.push(result("texture_vertex_grad_fixed", format!("{size}, {} vertices", mi.vertices()), g, c, n as f64, "Mpix/s", o));
    }
    Ok(out)
}

/// `raster_mesh`, `texture_sample_backward_fixed`, `texture_sample_backward_cas`, `texture_sample`, `face_view_score`, `texture_bake`, `texture_lod`, `mip_build`, `mip_adjoint`, `texture_sample_trilinear`.
fn raster_mesh(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let wants = |n: &str| b.wants(n);
    let _face = b.face;
    let mut out = Vec::new();
    // These two names hold those of all three backward kernels.
    let sample_bwd = ["texture_sample_backward_fixed", "texture_sample_backward_cas"].iter().any(|n| wants(n));
    let sample_fwd = wants("texture_sample");
    let (score_k, bake_k) = (wants("face_view_score"), wants("texture_bake"));
    let _mip_k = wants("texture_lod") || wants("mip_build") || wants("mip_adjoint");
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
        let g = time_encoded(ctx, o.gpu_reps, 1, |enc, prof| lod::encode(ctx, enc, &pose, &lens, &fb, &fpb, fp.len(), &lod_b, Some(prof)))?;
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
    Ok(out)
}

/// `texture_optimise_step`.
fn texture_optimise_step(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let _face = b.face;
    let mut out = Vec::new();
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
    Ok(out)
}
