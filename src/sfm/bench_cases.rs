//! The bench cases of these kernels (`im360-gpu bench`): each makes its
//! inputs, times the kernel on the GPU and its CPU reference on the same
//! input, and reports a throughput.

use crate::bench::{result, time_cpu, time_encoded, Bench, BenchCase, BenchResult, Case};
use crate::eval::median;
use crate::gpu::Timing;
use anyhow::{Context, Result};
use glam::{DMat3, DVec3};
use std::time::Instant;

/// Every case of this module, for the bench registry.
pub const BENCH: &[&dyn BenchCase] = &[
    &Case { kernels: &["match_descriptors"], run: match_descriptors },
    &Case { kernels: &["ransac_essential"], run: ransac_essential },
    &Case { kernels: &["dense_epipolar", "patch_refine"], run: dense_epipolar },
    &Case { kernels: &["vlad_aggregate"], run: vlad_aggregate },
    &Case { kernels: &["gaussian_blur", "downsample2", "gray_from_rgba8", "dog_extrema", "sift_describe"], run: gaussian_blur },
    &Case { kernels: &["ba_linearize"], run: ba_linearize },
    &Case { kernels: &["p3p_score"], run: p3p_score },
];

/// `match_descriptors`.
fn match_descriptors(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let mut out = Vec::new();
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
    Ok(out)
}

/// `ransac_essential`.
fn ransac_essential(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let mut out = Vec::new();
    use crate::sfm::ransac::{self, Problem};
    // 500 correspondences between two views, 40% outliers: a typical
    // sparse pair. Outliers do not change the cost; only n and the count do.
    let n = (500 / k as usize).max(16);
    let count = (8192 / k).max(64);
    let rel = crate::scene::camera::Pose::from_center(DMat3::from_rotation_y(0.5), DVec3::new(1.0, 0.1, 0.4));
    let mut seed = 77u32;
    let mut rnd = || {
        seed = crate::random::pcg_hash(seed);
        seed as f64 / u32::MAX as f64 * 2.0 - 1.0
    };
    let (mut u1, mut u2) = (vec![], vec![]);
    for i in 0..n {
        let x = DVec3::new(rnd() * 4.0, rnd() * 1.5, rnd() * 4.0 + 0.01);
        u1.push(x);
        u2.push(if i % 5 < 2 { DVec3::new(rnd(), rnd(), rnd() + 0.01) } else { rel.transform(x) });
    }
    let p = Problem::new(u1, u2);
    let th2 = crate::scene::camera::epipolar::sin2_threshold(0.5);
    let buf = ransac::upload_bearings(ctx, &p)?;
    let out_buf = crate::gpu::buffer::storage_zeroed(ctx, "hypotheses", count as u64 * 64)?;
    let passes = 1 + buf.blocks() as u32;
    let g =
        time_encoded(ctx, o.gpu_reps, passes, |enc, prof| ransac::encode(ctx, enc, &p, &buf, &out_buf, (1, 0, count), th2, Some(prof)))?;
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
    Ok(out)
}

/// `dense_epipolar`, `patch_refine`.
fn dense_epipolar(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let wants = |n: &str| b.wants(n);
    let (_w, _h) = (b.w, b.h);
    let _erp = &b.erp;
    let mut out = Vec::new();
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
    Ok(out)
}

/// `vlad_aggregate`.
fn vlad_aggregate(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let mut out = Vec::new();
    use crate::sfm::matching::Descriptors;
    use crate::sfm::retrieval::{self, VladAggregate};
    let (n, words) = ((2000 / k as usize).max(16), 64usize);
    let mut seed = 5u32;
    let mut bytes = |len: usize| -> Vec<u8> {
        (0..len)
            .map(|_| {
                seed = crate::random::pcg_hash(seed);
                (seed >> 24) as u8
            })
            .collect()
    };
    let d = Descriptors { bytes: bytes(n * 128) };
    let c = Descriptors { bytes: bytes(words * 128) };
    let assign: Vec<u32> = (0..n as u32).map(|i| crate::random::pcg_hash(i) % words as u32).collect();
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
    Ok(out)
}

/// `gaussian_blur`, `downsample2`, `gray_from_rgba8`, `dog_extrema`, `sift_describe`.
fn gaussian_blur(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let wants = |n: &str| b.wants(n);
    let (_w, _h) = (b.w, b.h);
    let mut out = Vec::new();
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
            ctx.dispatch::<planes::Downsample2>(enc, &params, &[&gp.buf, &half.buf], crate::gpu::Workgroups(per as u64 * 6), Some(prof))?;
            Ok(())
        })?;
        let c = time_cpu(o.cpu_reps, || {
            std::hint::black_box(planes::downsample2_cpu(&smooth));
            Ok(())
        })?;
        out.push(result("downsample2", format!("{size} -> half"), g, c, (6 * half.width * half.height) as f64, "Mpix/s", o));
    }
    if wants("gray_from_rgba8") {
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
            std::hint::black_box(detect::detect_cpu([&levels_cpu[1], &levels_cpu[2], &levels_cpu[3], &levels_cpu[4]], &ones, 0, 2, &opts));
            Ok(())
        })?;
        out.push(result("dog_extrema", format!("{size}, one level"), g, c, (6 * side * side) as f64, "Mpix/s", o));
    }
    if wants("sift_describe") {
        let kps = detect::detect_cpu([&levels_cpu[1], &levels_cpu[2], &levels_cpu[3], &levels_cpu[4]], &ones, 0, 2, &opts);
        let times: Vec<f64> = (0..o.gpu_reps.min(7))
            .map(|_| {
                let t = Instant::now();
                describe::describe_gpu(ctx, &levels[2], &kps, describe::Orientation::Dominant).map(|_| t.elapsed().as_secs_f64() * 1e3)
            })
            .collect::<Result<_>>()?;
        let c = time_cpu(o.cpu_reps, || {
            std::hint::black_box(describe::describe_cpu(&levels_cpu[2], &kps, describe::Orientation::Dominant));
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
    Ok(out)
}

/// `ba_linearize`.
fn ba_linearize(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let mut out = Vec::new();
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
    Ok(out)
}

/// `p3p_score`.
fn p3p_score(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let (_w, _h) = (b.w, b.h);
    let mut out = Vec::new();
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
    out.push(result("p3p_score", format!("{} poses x {n} correspondences", poses.len()), g, c, (poses.len() * n) as f64, "Mtests/s", o));
    Ok(out)
}
