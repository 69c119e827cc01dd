//! dense_epipolar against its CPU reference (src/sfm/dense.rs), on a
//! textured box room seen from two panoramas.
//!
//! The kernel sweeps in f32 and the reference in f64, so an argmax can move
//! between two nearly equal peaks. Tolerances:
//! * the validity flag and the step count agree for at least 99% of queries;
//! * where the reference's peak is distinct (best - second >= 0.02), the
//!   matched bearings agree within 0.25 of a sweep step for at least 98%
//!   of queries, and the NCC within 1e-3;
//! * empty query lists give empty results; masked (alpha 0) regions give no
//!   matches.
//! * The probe (which queries a sweep searches, and how far) agrees with its
//!   reference on validity and step count for at least 99% of queries, and
//!   the compacted sweep (`search_gpu`) equals one dispatch over every
//!   query bit for bit.
//! * Batches: the sweeps and refinements of many poses over the layers of
//!   many panoramas, in one dispatch, equal each pose's own dispatch bit
//!   for bit, whatever the jobs' order; a query that names no job is
//!   unmatched.
//! * Stride 2 (every other step, then the peak's neighbours) has the same
//!   tolerances against its reference as stride 1, and of the peaks that
//!   pass the matcher's NCC and margin tests, at least 97% lie within one
//!   sweep step of stride 1's (98% measured on this room).

use glam::{DMat3, DVec3};
use im360::scene::camera::{Erp, Pose};
use im360::sfm::dense::{self, ImagePair, Job, SweepSettings};
use im360::synthetic::demo::textured_box_erp;
use kernels_tests::ctx;

fn pair(width: u32) -> (im360::raster::Raster, im360::raster::Raster, Pose) {
    let (ca, cb) = (DVec3::new(0.3, 0.2, -0.4), DVec3::new(-0.6, 0.0, 0.5));
    // Camera b is turned, so R is not the identity.
    let pa = Pose::from_center(DMat3::IDENTITY, ca);
    let pb = Pose::from_center(DMat3::from_rotation_y(0.5) * DMat3::from_rotation_x(0.1), cb);
    let (a, _) = textured_box_erp(width, &pa);
    let (b, _) = textured_box_erp(width, &pb);
    (a, b, im360::scene::camera::relative(&pa, &pb))
}

/// The GPU sweep `g` against its reference `c` (the module's tolerances):
/// validity and steps for 99% of queries; where the reference's peak is
/// distinct, bearing and NCC for 98% of them, and over a third of queries
/// distinct.
fn assert_matches_reference(g: &[dense::SweepResult], c: &[dense::SweepResult], s: &SweepSettings) {
    let n = g.len();
    let same_valid = g.iter().zip(c).filter(|(x, y)| x.valid == y.valid && x.steps == y.steps).count();
    assert!(same_valid as f64 >= 0.99 * n as f64, "validity/steps agree on {same_valid}/{n}");
    let (mut distinct, mut agree) = (0, 0);
    for (x, y) in g.iter().zip(c) {
        if x.valid == 1 && y.valid == 1 && y.ncc() - y.second >= 0.02 {
            distinct += 1;
            let ok = x.bearing().angle_between(y.bearing()) <= 0.25 * s.sweep_step && (x.ncc() - y.ncc()).abs() <= 1e-3;
            agree += ok as usize;
        }
    }
    assert!(distinct > n / 3, "only {distinct} distinct peaks");
    assert!(agree as f64 >= 0.98 * distinct as f64, "{agree}/{distinct} agree");
}

/// Queries over the whole sphere: a grid including the poles' rows and the
/// seam column, and a count that is not a multiple of 64.
fn queries(erp: &Erp) -> Vec<DVec3> {
    let mut q = vec![];
    for r in (0..erp.height).step_by(5) {
        for c in (0..erp.width).step_by(7) {
            q.push(erp.pixel_center_bearing(c, r));
        }
    }
    q.push(erp.pixel_to_bearing(0.0, erp.height as f64 * 0.5)); // on the seam
    q.push(erp.pixel_to_bearing(erp.width as f64 - 1e-3, erp.height as f64 * 0.4));
    q.push(DVec3::new(0.0, -1.0, 0.0)); // north pole
    q.push(DVec3::new(0.0, 1.0, 0.0));
    q
}

#[test]
fn dense_epipolar_matches_cpu() {
    let ctx = ctx();
    let (a, b, rel) = pair(192);
    let erp = Erp::new(192, 96);
    let q = queries(&erp);
    assert!(!q.len().is_multiple_of(64));
    let s = SweepSettings::for_width(192);
    let images = ImagePair { a: &a, b: &b };
    let g = dense::search_gpu(&ctx, &images, &rel, &q, &s).unwrap();
    let c = dense::search_cpu(&images, &rel, &q, &s).unwrap();
    assert_eq!(g.len(), q.len());
    assert_matches_reference(&g, &c, &s);
    assert!(dense::search_gpu(&ctx, &images, &rel, &[], &s).unwrap().is_empty());
}

#[test]
fn dense_epipolar_respects_masks_and_finds_true_matches() {
    let ctx = ctx();
    let (mut a, b, rel) = pair(256);
    // Mask the lower half of image a: no query there may match.
    let half = a.words.len() / 2;
    for w in &mut a.words[half..] {
        *w &= 0x00FF_FFFF;
    }
    let erp = Erp::new(256, 128);
    let q = queries(&erp);
    let s = SweepSettings::for_width(256);
    let g = dense::search_gpu(&ctx, &ImagePair { a: &a, b: &b }, &rel, &q, &s).unwrap();
    for (u, m) in q.iter().zip(&g) {
        let (_, y) = erp.bearing_to_pixel(*u);
        if y > 64.0 + 5.0 {
            assert_eq!(m.valid, 0, "masked query at row {y} matched");
        }
    }
    assert!(g.iter().filter(|m| m.valid == 1).count() > q.len() / 4);
}

#[test]
fn dense_match_pair_is_left_right_consistent_and_accurate() {
    let ctx = ctx();
    let (ca, cb) = (DVec3::new(0.3, 0.2, -0.4), DVec3::new(-0.6, 0.0, 0.5));
    let (a, b, rel) = pair(256);
    // Start from a pose that is 2 degrees off: the rounds of refinement and
    // re-estimation must bring it back.
    let start = Pose::new(DMat3::from_rotation_z(2f64.to_radians()) * rel.rotation, rel.translation);
    let dp = dense::match_pair(&ctx, &a, &b, &start, &dense::DenseOptions { grid: 4, min_ncc: 0.8, ..Default::default() }, 256)
        .unwrap()
        .expect("the pair verifies");
    assert!(dp.pose.rotation_angle_to(&rel).to_degrees() < 0.2, "rotation error {}", dp.pose.rotation_angle_to(&rel).to_degrees());
    let m = dp.matches;
    assert!(m.len() > 100, "{} matches", m.len());
    let erp = Erp::new(256, 128);
    let pb = Pose::from_center(DMat3::from_rotation_y(0.5) * DMat3::from_rotation_x(0.1), cb);
    let good = m
        .iter()
        .filter(|x| {
            let x3 = im360::synthetic::demo::textured_box_hit(ca, erp.pixel_to_bearing(x.a[0] as f64, x.a[1] as f64));
            let truth = pb.transform(x3);
            erp.pixel_to_bearing(x.b[0] as f64, x.b[1] as f64).angle_between(truth) < 2.0 * std::f64::consts::TAU / 256.0
        })
        .count();
    assert!(good as f64 >= 0.95 * m.len() as f64, "{good}/{} within 2 px of the truth", m.len());
}

/// patch_refine against its CPU reference: matches displaced by up to two
/// pixels from the truth are pulled back. Tolerances: where the reference's
/// peak is inside the window (valid), the refined bearings agree within
/// a tenth of an offset step for at least
/// 97% of matches, and the NCC within 1e-3.
#[test]
fn patch_refine_matches_cpu_and_recovers_displaced_matches() {
    let ctx = ctx();
    let (ca, cb) = (DVec3::new(0.3, 0.2, -0.4), DVec3::new(-0.6, 0.0, 0.5));
    let (a, b, rel) = pair(256);
    let pb = Pose::from_center(DMat3::from_rotation_y(0.5) * DMat3::from_rotation_x(0.1), cb);
    let erp = Erp::new(256, 128);
    let px = std::f64::consts::TAU / 256.0;
    let mut pairs = vec![];
    let mut truth = vec![];
    for k in 0..301u32 {
        let u1 = erp.pixel_center_bearing((k * 53 + 7) % 256, 10 + (k * 29) % 108);
        let t = pb.transform(im360::synthetic::demo::textured_box_hit(ca, u1)).normalize();
        // Displace by up to ~1.5 px in a pseudo-random direction.
        let d = DVec3::new(((k * 7) % 11) as f64 - 5.0, ((k * 5) % 9) as f64 - 4.0, ((k * 3) % 7) as f64 - 3.0) * (0.3 * px);
        let u2 = (t + (d - t * t.dot(d))).normalize();
        pairs.push((u1, u2));
        truth.push(t);
    }
    // Edge cases: a query on the seam and one at the pole.
    pairs.push((erp.pixel_to_bearing(0.0, 64.0), erp.pixel_to_bearing(10.0, 64.0)));
    pairs.push((DVec3::new(0.0, 1.0, 0.0), DVec3::new(0.01, 1.0, 0.0).normalize()));
    let r = dense::RefineSettings::for_width(256);
    let images = ImagePair { a: &a, b: &b };
    let g = dense::refine_gpu(&ctx, &images, &rel, &pairs, &r).unwrap();
    let c = dense::refine_cpu(&images, &rel, &pairs, &r).unwrap();
    assert_eq!(g.len(), pairs.len());
    let (mut both, mut agree) = (0, 0);
    for (x, y) in g.iter().zip(&c) {
        if x.valid == 1 && y.valid == 1 {
            both += 1;
            agree += (x.bearing().angle_between(y.bearing()) <= 0.1 * r.offset_step && (x.dir[3] - y.dir[3]).abs() <= 1e-3) as usize;
        }
    }
    let same_valid = g.iter().zip(&c).filter(|(x, y)| x.valid == y.valid).count();
    assert!(same_valid as f64 >= 0.98 * pairs.len() as f64, "validity agrees on {same_valid}/{}", pairs.len());
    assert!(both > 150, "{both}");
    assert!(agree as f64 >= 0.97 * both as f64, "{agree}/{both}");
    // The refinement moves displaced matches back to the truth.
    let (mut before, mut after, mut n) = (0.0, 0.0, 0);
    for ((x, (_, u2)), t) in g.iter().zip(&pairs).zip(&truth) {
        if x.valid == 1 && x.dir[3] > 0.9 {
            before += u2.angle_between(*t);
            after += x.bearing().angle_between(*t);
            n += 1;
        }
    }
    assert!(n > 100 && after < 0.4 * before, "mean error {} -> {} px over {n}", before / n as f64 / px, after / n as f64 / px);
    assert!(dense::refine_gpu(&ctx, &images, &rel, &[], &r).unwrap().is_empty());
}

#[test]
fn dense_epipolar_probe_matches_cpu_and_compaction_changes_no_result() {
    let ctx = ctx();
    let (a, b, rel) = pair(192);
    let erp = Erp::new(192, 96);
    let q = queries(&erp);
    let s = SweepSettings::for_width(192);
    let images = ImagePair { a: &a, b: &b };
    let img = images.upload(&ctx).unwrap();
    let job = [Job { rel, layers: (0, 1), items: &q[..] }];
    let probe = dense::dispatch_all(&ctx, &img, (192, 96), &job, &s, true).unwrap();
    let probe_cpu = dense::probe_cpu(&images, &rel, &q, &s).unwrap();
    let agree = probe.iter().zip(&probe_cpu).filter(|(g, c)| g.valid == c.valid && g.steps == c.steps).count();
    assert!(agree as f64 >= 0.99 * q.len() as f64, "probe agrees on {agree}/{}", q.len());
    let searched = probe.iter().filter(|p| p.valid == 1 && p.steps > 0).count();
    assert!(searched > q.len() / 3 && searched < q.len(), "{searched} of {} queries searched", q.len());
    let all = dense::dispatch_all(&ctx, &img, (192, 96), &job, &s, false).unwrap();
    let compacted = dense::search_gpu(&ctx, &images, &rel, &q, &s).unwrap();
    assert_eq!(bytemuck::cast_slice::<_, u8>(&all), bytemuck::cast_slice::<_, u8>(&compacted), "compaction changed a result");
    for (p, r) in probe.iter().zip(&all) {
        assert!(r.valid == 0 || (p.valid == 1 && p.steps == r.steps), "a query the probe ruled out matched");
    }
    let none = [Job { rel, layers: (0, 1), items: &[][..] }];
    assert!(dense::dispatch_all(&ctx, &img, (192, 96), &none, &s, true).unwrap().is_empty());
}

#[test]
fn dense_epipolar_at_stride_two_matches_cpu_and_stride_one() {
    let ctx = ctx();
    let (a, b, rel) = pair(192);
    let erp = Erp::new(192, 96);
    let q = queries(&erp);
    let s1 = SweepSettings::for_width(192);
    let s2 = SweepSettings { stride: 2, ..s1 };
    let images = ImagePair { a: &a, b: &b };
    let g = dense::search_gpu(&ctx, &images, &rel, &q, &s2).unwrap();
    let c = dense::search_cpu(&images, &rel, &q, &s2).unwrap();
    let one = dense::search_cpu(&images, &rel, &q, &s1).unwrap();
    assert_matches_reference(&g, &c, &s2);
    let (mut kept, mut near_one) = (0, 0);
    let defaults = dense::DenseOptions::default();
    for (y, z) in c.iter().zip(&one) {
        // The peaks the matcher keeps (its NCC and margin tests).
        if y.valid == 1 && y.ncc() >= defaults.min_ncc && y.ncc() - y.second >= defaults.min_margin {
            kept += 1;
            near_one += (z.valid == 1 && y.bearing().angle_between(z.bearing()) <= s1.sweep_step) as usize;
        }
    }
    eprintln!("stride 2: {near_one}/{kept} kept peaks within a step of stride 1's");
    assert!(kept > q.len() / 10 && near_one as f64 >= 0.97 * kept as f64, "{near_one}/{kept} kept peaks within a step of stride 1's");
    let s3 = SweepSettings { stride: 3, ..s1 };
    let e = dense::search_gpu(&ctx, &images, &rel, &q, &s3).unwrap_err().to_string();
    assert!(e.contains("stride 3"), "{e}");
}

/// A pose and the layers of its two panoramas.
type PoseOnLayers = (Pose, (u32, u32));

/// Two pairs of the room in one four-layer texture (a0, b0, b1, a1: the
/// second pair's layers swapped), and jobs over both pairs in both
/// directions.
fn two_pairs() -> (Vec<im360::raster::Raster>, Vec<PoseOnLayers>) {
    let (a0, b0, rel0) = pair(192);
    let (ca, cb) = (DVec3::new(-0.2, 0.1, 0.6), DVec3::new(0.5, -0.1, -0.3));
    let pa = Pose::from_center(DMat3::from_rotation_y(-1.1), ca);
    let pb = Pose::from_center(DMat3::from_rotation_y(2.0) * DMat3::from_rotation_z(0.05), cb);
    let (a1, _) = textured_box_erp(192, &pa);
    let (b1, _) = textured_box_erp(192, &pb);
    let rel1 = im360::scene::camera::relative(&pa, &pb);
    let jobs = vec![(rel0, (0, 1)), (rel1, (3, 2)), (rel0.inverse(), (1, 0)), (rel1.inverse(), (2, 3))];
    (vec![a0, b0, b1, a1], jobs)
}

#[test]
fn a_batch_of_sweeps_equals_each_sweep_alone() {
    let ctx = ctx();
    let (panoramas, poses) = two_pairs();
    let erp = Erp::new(192, 96);
    let q = queries(&erp);
    let s = SweepSettings::for_width(192);
    let words: Vec<u32> = panoramas.iter().flat_map(|p| p.words.iter().copied()).collect();
    let img = im360::resample::lum_quads::upload(&ctx, &words, 192, 96).unwrap();
    // Each job over its own share of the queries, so that lengths differ.
    let shares: Vec<Vec<DVec3>> = (0..poses.len()).map(|k| q.iter().skip(k).step_by(k + 1).copied().collect()).collect();
    let jobs: Vec<Job<DVec3>> = poses.iter().zip(&shares).map(|(&(rel, layers), items)| Job { rel, layers, items }).collect();
    let batch = dense::search_batch(&ctx, &img, (192, 96), &jobs, &s).unwrap();
    let mut reversed = jobs.clone();
    reversed.reverse();
    let backwards = dense::search_batch(&ctx, &img, (192, 96), &reversed, &s).unwrap();
    for (k, job) in jobs.iter().enumerate() {
        let alone = dense::search_batch(&ctx, &img, (192, 96), std::slice::from_ref(job), &s).unwrap().remove(0);
        assert_eq!(batch[k].len(), job.items.len());
        assert_eq!(bytemuck::cast_slice::<_, u8>(&batch[k]), bytemuck::cast_slice::<_, u8>(&alone), "job {k} in a batch");
        assert_eq!(
            bytemuck::cast_slice::<_, u8>(&backwards[jobs.len() - 1 - k]),
            bytemuck::cast_slice::<_, u8>(&alone),
            "job {k} reordered"
        );
        // The job alone against the CPU reference of its two panoramas.
        let (pa, pb) = (&panoramas[job.layers.0 as usize], &panoramas[job.layers.1 as usize]);
        let c = dense::search_cpu(&ImagePair { a: pa, b: pb }, &job.rel, job.items, &s).unwrap();
        if k == 0 {
            assert_matches_reference(&alone, &c, &s);
        }
        let agree = alone.iter().zip(&c).filter(|(g, c)| g.valid == c.valid).count();
        assert!(agree as f64 >= 0.99 * c.len() as f64, "job {k}: validity agrees on {agree}/{}", c.len());
        assert!(alone.iter().filter(|r| r.valid == 1).count() > job.items.len() / 4, "job {k} matched too little");
    }
    // A query naming no job (w past the jobs, or negative) is unmatched.
    let poses_gpu: Vec<dense::PoseJob> = poses.iter().map(|(rel, l)| dense::PoseJob::new(rel, *l)).collect();
    let stray: Vec<glam::Vec4> = [4.0, -1.0, 0.0].iter().map(|&w| q[40].as_vec3().extend(w)).collect();
    let b = dense::SweepBuffers::new(&ctx, (192, 96), &poses_gpu, &stray, &s).unwrap();
    ctx.run_bound::<dense::DenseEpipolar>(&b.params, &b.binds(&img), im360::gpu::Workgroups(1)).unwrap();
    let out: Vec<dense::SweepResult> = im360::gpu::buffer::readback_array(&ctx, &b.out).unwrap();
    assert_eq!((out[0].valid, out[1].valid), (0, 0), "a query without a job matched");
    assert_eq!(out[2].valid, batch[0][40].valid, "job 0 named by its index");
}

#[test]
fn a_batch_of_refinements_equals_each_alone() {
    let ctx = ctx();
    let (panoramas, poses) = two_pairs();
    let erp = Erp::new(192, 96);
    let words: Vec<u32> = panoramas.iter().flat_map(|p| p.words.iter().copied()).collect();
    let img = im360::resample::lum_quads::upload(&ctx, &words, 192, 96).unwrap();
    let s = SweepSettings::for_width(192);
    let r = dense::RefineSettings::for_width(192);
    // Each job refines its own sweep's matches.
    let q = queries(&erp);
    let sweeps: Vec<Vec<(DVec3, DVec3)>> = poses
        .iter()
        .map(|&(rel, layers)| {
            let m = dense::search_batch(&ctx, &img, (192, 96), &[Job { rel, layers, items: &q[..] }], &s).unwrap().remove(0);
            q.iter().zip(m).filter(|(_, m)| m.valid == 1).map(|(u, m)| (*u, m.bearing())).collect()
        })
        .collect();
    let jobs: Vec<Job<(DVec3, DVec3)>> = poses.iter().zip(&sweeps).map(|(&(rel, layers), items)| Job { rel, layers, items }).collect();
    let batch = dense::refine_batch(&ctx, &img, (192, 96), &jobs, &r).unwrap();
    for (k, job) in jobs.iter().enumerate() {
        assert!(job.items.len() > 100, "job {k}: {} matches to refine", job.items.len());
        let alone = dense::refine_batch(&ctx, &img, (192, 96), std::slice::from_ref(job), &r).unwrap().remove(0);
        assert_eq!(bytemuck::cast_slice::<_, u8>(&batch[k]), bytemuck::cast_slice::<_, u8>(&alone), "job {k} in a batch");
        let (pa, pb) = (&panoramas[job.layers.0 as usize], &panoramas[job.layers.1 as usize]);
        let c = dense::refine_cpu(&ImagePair { a: pa, b: pb }, &job.rel, job.items, &r).unwrap();
        let agree = alone.iter().zip(&c).filter(|(g, c)| g.valid == c.valid).count();
        assert!(agree as f64 >= 0.97 * c.len() as f64, "job {k}: validity agrees on {agree}/{}", c.len());
    }
    let empty: Vec<Job<(DVec3, DVec3)>> = poses.iter().map(|&(rel, layers)| Job { rel, layers, items: &[][..] }).collect();
    assert!(dense::refine_batch(&ctx, &img, (192, 96), &empty, &r).unwrap().iter().all(|v| v.is_empty()));
}

/// The pose search (`im360::sfm::pose_search`, batches of the sweep over a
/// grid of upright poses) finds the pose of two level panoramas of the
/// textured room with no sparse matches: its best peak within 3 degrees of
/// the truth, also when the truth's yaw lies across the grid's seam (358
/// degrees) and its azimuth between grid steps.
#[test]
fn the_pose_search_finds_an_upright_pair_from_the_sweeps_alone() {
    use im360::sfm::pose_search::{self, SearchOptions};
    let ctx = ctx();
    let o = SearchOptions { coarse_step_deg: 10.0, peaks: 3, ..Default::default() };
    let d = dense::DenseOptions::default();
    for yaw_deg in [358.0f64, 121.0] {
        let (ca, cb) = (DVec3::new(0.3, 0.1, -0.4), DVec3::new(-1.1, 0.1, 1.3));
        let pa = Pose::from_center(DMat3::IDENTITY, ca);
        let pb = Pose::from_center(DMat3::from_rotation_y(yaw_deg.to_radians()), cb);
        let (a, _) = textured_box_erp(256, &pa);
        let (b, _) = textured_box_erp(256, &pb);
        let truth = im360::scene::camera::relative(&pa, &pb);
        let found = pose_search::search(&ctx, &a, &b, &d, &o, 10.0).unwrap();
        assert!(!found.is_empty() && found.len() <= 3, "yaw {yaw_deg}: {} peaks", found.len());
        assert!(found.windows(2).all(|w| w[0].score >= w[1].score), "best first");
        let err = found[0].pose.relative_pose_difference_deg(&truth);
        assert!(err < 3.0, "yaw {yaw_deg}: the best peak is {err:.1} degrees off ({:?})", found[0]);
        assert!(found[0].pose.tilt() < 1e-9, "hypotheses are upright");
    }
}

/// The pose search's hypotheses from sparse matches
/// (`pose_search::seeded_peaks`): four true matches among forty make the
/// pose of two level panoramas of the textured room, and the sweeps at
/// the seeded width rank it first, within 3 degrees of the truth; with no
/// two matches that make a pose, there is no peak (the caller then
/// searches the grid).
#[test]
fn four_true_sparse_matches_seed_the_pose_search() {
    use im360::sfm::pose_search::{self, SearchOptions};
    let ctx = ctx();
    let o = SearchOptions::default();
    let d = dense::DenseOptions::default();
    let (ca, cb) = (DVec3::new(0.3, 0.1, -0.4), DVec3::new(-1.1, 0.1, 1.3));
    let pa = Pose::from_center(DMat3::IDENTITY, ca);
    let pb = Pose::from_center(DMat3::from_rotation_y(121f64.to_radians()), cb);
    let (a, _) = textured_box_erp(256, &pa);
    let (b, _) = textured_box_erp(256, &pb);
    let truth = im360::scene::camera::relative(&pa, &pb);
    let r = |k: u32| (im360::random::pcg_hash(0x5eed ^ im360::random::pcg_hash(k)) as f64 / u32::MAX as f64) * 2.0 - 1.0;
    let (mut u1, mut u2) = (vec![], vec![]);
    for k in 0..4u32 {
        let x = DVec3::new(1.5 * r(3 * k), 0.8 * r(3 * k + 1), 1.5 * r(3 * k + 2));
        u1.push(pa.transform(x).normalize());
        u2.push(pb.transform(x).normalize());
    }
    for k in 0..36u32 {
        let v = |o: u32| DVec3::new(r(100 + 6 * k + o), 0.5 * r(101 + 6 * k + o), r(102 + 6 * k + o)).normalize();
        u1.push(v(0));
        u2.push(v(3));
    }
    let found = pose_search::seeded_peaks(&ctx, (&a, &b), &u1, &u2, &d, &o, 10.0).unwrap();
    assert!(!found.is_empty() && found.len() <= o.peaks, "{} peaks", found.len());
    assert!(found.windows(2).all(|w| w[0].score >= w[1].score), "best first");
    let err = found[0].pose.relative_pose_difference_deg(&truth);
    assert!(err < 3.0, "the best peak is {err:.1} degrees off ({:?})", found[0]);
    assert!(pose_search::seeded_peaks(&ctx, (&a, &b), &u1[..1], &u2[..1], &d, &o, 10.0).unwrap().is_empty());
}

/// The sweep's patches lie on the tangent plane at each bearing, with axes
/// along and across the epipolar circle, so they are small perspective views
/// aimed at the surface and rectified to the pair in both panoramas. Turning
/// panorama b toward a (a yaw, an exact column shift) therefore leaves the
/// sweep's matches where they were: validity for 99% of queries, and the
/// distinct peaks' bearings within a quarter of a sweep step for 98%.
#[test]
fn turning_a_panorama_toward_the_other_leaves_the_sweep_unchanged() {
    use im360::sfm::features::turned::turn_columns;
    let ctx = ctx();
    let width = 256;
    let (a, b, rel) = pair(width);
    let shift = 37; // not a divisor of the width: any yaw of whole columns
    let turn = DMat3::from_rotation_y(std::f64::consts::TAU * shift as f64 / width as f64);
    let turned_b = turn_columns(&b, shift);
    let turned_rel = Pose::new(turn.transpose() * rel.rotation, turn.transpose() * rel.translation);
    let erp = Erp::new(width, width / 2);
    let q = queries(&erp);
    let s = SweepSettings::for_width(width);
    let plain = dense::search_gpu(&ctx, &ImagePair { a: &a, b: &b }, &rel, &q, &s).unwrap();
    let mut turned = dense::search_gpu(&ctx, &ImagePair { a: &a, b: &turned_b }, &turned_rel, &q, &s).unwrap();
    for m in &mut turned {
        let u = (turn * m.bearing()).as_vec3();
        m.dir = [u.x, u.y, u.z, m.dir[3]];
    }
    assert_matches_reference(&turned, &plain, &s);
}
