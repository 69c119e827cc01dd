//! The bench cases of these kernels (`im360-gpu bench`): each makes its
//! inputs, times the kernel on the GPU and its CPU reference on the same
//! input, and reports a throughput.

use crate::bench::{result, time_cpu, time_encoded, Bench, BenchCase, BenchResult, Case};
use crate::eval::median;
use crate::gpu::Timing;
use crate::raster::Raster;
use anyhow::Result;
use glam::{DMat3, DVec3};
use std::time::Instant;

/// Every case of this module, for the bench registry.
pub const BENCH: &[&dyn BenchCase] = &[
    &Case { kernels: &["mvs_sweep", "mvs_consistency"], run: mvs_sweep },
    &Case { kernels: &["marching_cubes"], run: marching_cubes },
    &Case { kernels: &["hash_encode", "fixed_resolve"], run: hash_encode },
    &Case { kernels: &["volume_render"], run: volume_render },
    &Case { kernels: &["field_glue"], run: field_glue },
    &Case { kernels: &["field_train_step"], run: field_train_step },
];

/// `mvs_sweep`, `mvs_consistency`.
fn mvs_sweep(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let wants = |n: &str| b.wants(n);
    let (_w, _h) = (b.w, b.h);
    let mut out = Vec::new();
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
    Ok(out)
}

/// `marching_cubes`.
fn marching_cubes(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let mut out = Vec::new();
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
    Ok(out)
}

/// `hash_encode`, `fixed_resolve`.
fn hash_encode(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let (_w, _h) = (b.w, b.h);
    let mut out = Vec::new();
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
    Ok(out)
}

/// `volume_render`.
fn volume_render(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let mut out = Vec::new();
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
    Ok(out)
}

/// `field_glue`.
fn field_glue(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let mut out = Vec::new();
    use crate::geometry::field::{self, ColourInputs, ColourInputsBackward, GlueParams, PackParams, Prior, SdfPack, SdfUnpack};
    use crate::gpu::buffer;
    let n = (1usize << 15) / (k * k) as usize;
    let (so, ci) = (field::SDF_OUTPUTS, field::COLOUR_INPUTS);
    let wave = |len: usize, a: f32| -> Vec<f32> { (0..len).map(|i| ((i as f32) * a).fract() - 0.5).collect() };
    let (pos, dirs, sdf_out, colour, d, d_in) =
        (wave(3 * n, 0.618), wave(3 * n, 0.377), wave(so * n, 0.291), wave(3 * n, 0.713), wave(4 * n, 0.157), wave(ci * n, 0.443));
    let prior = Prior::sphere(glam::Vec3::ZERO, 0.5, -1.0);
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
    Ok(out)
}

/// `field_train_step`.
fn field_train_step(b: &Bench) -> Result<Vec<BenchResult>> {
    let (ctx, o) = (b.ctx, b.o);
    let k = b.k;
    let mut out = Vec::new();
    use crate::geometry::field::{self, Field, FieldConfig, Prior, TrainOptions, Trainer};
    use crate::geometry::hash_grid::{Bounds, HashGridConfig};
    let data = field::sphere_rays(4, 32);
    let bounds = Bounds { min: glam::Vec3::splat(-1.0), size: glam::Vec3::splat(2.0) };
    let cfg = FieldConfig {
        hash: HashGridConfig::default(),
        hidden: 64,
        colour_hidden: 64,
        prior: Prior::sphere(glam::Vec3::ZERO, 0.5, 1.0),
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
    Ok(out)
}
