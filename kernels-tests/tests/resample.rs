//! erp_to_cubemap, erp_to_perspective, erp_rotate, cubemap_to_erp, erp_downsample and lum_quads:
//! each GPU kernel against its CPU reference, on random and edge-case inputs
//! (sizes that are not multiples of the 16x16 tile, the seam, the poles, masks,
//! one-pixel outputs), plus checks that the references themselves are right.

use glam::{DMat3, DVec3};
use im360::raster::PixelFormat;
use im360::resample::{cubemap_to_erp, erp_downsample, erp_rotate, erp_to_cubemap, erp_to_perspective, lum_quads};
use im360::scene::camera::{Erp, Pinhole};
use kernels_tests::*;

const ERP_SIZES: &[(u32, u32)] = &[(2, 1), (18, 9), (130, 65), (256, 128), (402, 201)];

#[test]
fn erp_to_cubemap_rgba8_noise_matches_cpu() {
    let ctx = ctx();
    for (i, &(w, h)) in ERP_SIZES.iter().enumerate() {
        let src = noise(w, h, PixelFormat::Rgba8, 10 + i as u64);
        for &size in &[1u32, 7, 13, 50] {
            let g = erp_to_cubemap::gpu(&ctx, &src, size, false).unwrap();
            let c = erp_to_cubemap::cpu(&src, size, false).unwrap();
            assert_matches(&format!("erp_to_cubemap {w}x{h} -> {size}"), &g, &c);
        }
    }
}

#[test]
fn erp_to_cubemap_float_smooth_matches_cpu() {
    let ctx = ctx();
    for (i, &channels) in [1u32, 3, 4].iter().enumerate() {
        let src = SmoothField::new(20 + i as u64).erp(258, 129, channels);
        for &size in &[9u32, 64, 67] {
            let g = erp_to_cubemap::gpu(&ctx, &src, size, false).unwrap();
            let c = erp_to_cubemap::cpu(&src, size, false).unwrap();
            assert_matches(&format!("erp_to_cubemap f32x{channels} -> {size}"), &g, &c);
        }
    }
}

#[test]
fn erp_to_cubemap_masked_matches_cpu_and_hides_masked_pixels() {
    let ctx = ctx();
    let src = with_blob_mask(noise(200, 100, PixelFormat::Rgba8, 30), 0.2, 31);
    let g = erp_to_cubemap::gpu(&ctx, &src, 45, true).unwrap();
    let c = erp_to_cubemap::cpu(&src, 45, true).unwrap();
    assert_matches("erp_to_cubemap masked rgba8", &g, &c);
    let zero_alpha = (0..c.height).flat_map(|y| (0..c.width).map(move |x| (x, y))).filter(|&(x, y)| c.fetch(x, y)[3] == 0.0).count();
    assert!(zero_alpha > 100, "the mask must reach the faces ({zero_alpha} hidden pixels)");
    let fsrc = with_blob_mask(SmoothField::new(32).erp(200, 100, 4), 0.2, 33);
    let g = erp_to_cubemap::gpu(&ctx, &fsrc, 31, true).unwrap();
    let c = erp_to_cubemap::cpu(&fsrc, 31, true).unwrap();
    assert_matches_masked("erp_to_cubemap masked f32", &g, &c);
}

/// A panorama past the binding limit goes a face and a band of rows at a
/// time: forced here with small limits, the result is the unbanded one bit
/// for bit (each sample is taken once, by the band that holds both its
/// tap rows), on odd sizes, the poles, the seam and masks.
#[test]
fn erp_to_cubemap_in_row_bands_is_the_unbanded_result_exactly() {
    let ctx = ctx();
    let cases = [
        (noise(130, 65, PixelFormat::Rgba8, 40), 13u32, false),
        (with_blob_mask(noise(200, 100, PixelFormat::Rgba8, 41), 0.2, 42), 45, true),
        (SmoothField::new(43).erp(66, 33, 3), 17, false),
    ];
    for (src, size, masked) in &cases {
        let whole = erp_to_cubemap::gpu(&ctx, src, *size, *masked).unwrap();
        let row = 4 * src.width as u64 * src.format.words_per_pixel() as u64;
        let face = 4 * (*size as u64).pow(2) * src.format.words_per_pixel() as u64;
        // Two rows a band (the fewest), a few, and most of the image: and
        // a limit the faces alone pass (one band, faces one at a time).
        for rows in [2u64, 5, 7, src.height as u64 - 1] {
            // A face must fit whatever the bands: the limit is at least one.
            let limit = (row * rows).max(face);
            let banded = erp_to_cubemap::gpu_within(&ctx, src, *size, *masked, limit).unwrap();
            assert_eq!(banded.words, whole.words, "{}x{} in bands of {rows} rows, faces of {size}", src.width, src.height);
        }
    }
    // A face that alone passes the limit is refused, naming the limit.
    let src = noise(64, 32, PixelFormat::Rgba8, 44);
    let e = erp_to_cubemap::gpu_within(&ctx, &src, 16, false, 512).unwrap_err().to_string();
    assert!(e.contains("binding limit") && e.contains("smaller faces"), "{e}");
}

#[test]
fn erp_to_cubemap_samples_the_right_directions() {
    // On a smooth field, each face pixel must equal the field in its direction.
    let field = SmoothField::new(40);
    let src = field.erp(1024, 512, 4);
    let out = erp_to_cubemap::cpu(&src, 32, false).unwrap();
    for f in 0..6 {
        for &(x, y) in &[(0u32, 0u32), (31, 31), (16, 3), (5, 27)] {
            let want = field.eval(face_dir(f, 32, x, y));
            let got = out.fetch(x, f as u32 * 32 + y);
            for c in 0..4 {
                assert!((want[c] - got[c]).abs() < 2e-3, "face {f} ({x},{y}) ch {c}: {} vs {}", got[c], want[c]);
            }
        }
    }
}

#[test]
fn erp_to_perspective_matches_cpu_at_seam_poles_and_random_views() {
    let ctx = ctx();
    let src8 = noise(300, 150, PixelFormat::Rgba8, 50);
    let srcf = SmoothField::new(51).erp(300, 150, 3);
    let mut r = rng(52);
    use rand::Rng;
    let mut views = vec![
        // Looking straight back across the seam, straight up and straight down.
        (Pinhole::from_fov(61, 47, 1.6), DMat3::from_rotation_y(std::f64::consts::PI)),
        (Pinhole::from_fov(33, 33, 2.0), DMat3::from_rotation_x(std::f64::consts::FRAC_PI_2)),
        (Pinhole::from_fov(33, 35, 2.0), DMat3::from_rotation_x(-std::f64::consts::FRAC_PI_2)),
        (Pinhole::from_fov(1, 1, 1.0), DMat3::IDENTITY),
    ];
    for _ in 0..4 {
        let axis = DVec3::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)).normalize();
        let cam = Pinhole {
            width: r.random_range(9..90),
            height: r.random_range(9..70),
            fx: r.random_range(20.0..80.0),
            fy: r.random_range(20.0..80.0),
            cx: r.random_range(5.0..40.0),
            cy: r.random_range(5.0..30.0),
        };
        views.push((cam, DMat3::from_axis_angle(axis, r.random_range(0.0..6.3))));
    }
    for (i, (cam, rot)) in views.iter().enumerate() {
        let g = erp_to_perspective::gpu(&ctx, &src8, cam, *rot, false).unwrap();
        let c = erp_to_perspective::cpu(&src8, cam, *rot, false).unwrap();
        assert_matches(&format!("erp_to_perspective rgba8 view {i}"), &g, &c);
        let g = erp_to_perspective::gpu(&ctx, &srcf, cam, *rot, false).unwrap();
        let c = erp_to_perspective::cpu(&srcf, cam, *rot, false).unwrap();
        assert_matches(&format!("erp_to_perspective f32 view {i}"), &g, &c);
    }
    let masked = with_blob_mask(noise(300, 150, PixelFormat::Rgba8, 53), 0.3, 54);
    let (cam, rot) = &views[4];
    let g = erp_to_perspective::gpu(&ctx, &masked, cam, *rot, true).unwrap();
    let c = erp_to_perspective::cpu(&masked, cam, *rot, true).unwrap();
    assert_matches("erp_to_perspective masked", &g, &c);
    let fmasked = with_blob_mask(SmoothField::new(55).erp(300, 150, 4), 0.3, 56);
    let g = erp_to_perspective::gpu(&ctx, &fmasked, cam, *rot, true).unwrap();
    let c = erp_to_perspective::cpu(&fmasked, cam, *rot, true).unwrap();
    assert_matches_masked("erp_to_perspective masked f32", &g, &c);
}

#[test]
fn erp_to_perspective_agrees_with_the_cube_face_it_reproduces() {
    // A 90-degree view along +X with the face's rotation is exactly face +X.
    let src = noise(128, 64, PixelFormat::Rgba8, 60);
    let cube = erp_to_cubemap::cpu(&src, 20, false).unwrap();
    let face = im360::scene::camera::CubeFace::PosX;
    let view = erp_to_perspective::cpu(&src, &im360::scene::camera::CubeFace::pinhole(20), face.rotation().transpose(), false).unwrap();
    let posx = &im360::resample::split_faces(&cube)[0];
    assert!(view.max_abs_diff(posx) <= U8_TOL);
}

#[test]
fn erp_rotate_matches_cpu_on_small_tilts_half_turns_and_odd_sizes() {
    let ctx = ctx();
    let mut r = rng(57);
    use rand::Rng;
    // Identity, a half turn about the vertical (the seam lands mid-image),
    // a quarter turn about x (the poles come to the horizon), small tilts.
    let mut turns = vec![
        DMat3::IDENTITY,
        DMat3::from_rotation_y(std::f64::consts::PI),
        DMat3::from_rotation_x(std::f64::consts::FRAC_PI_2),
        DMat3::from_rotation_z(2f64.to_radians()),
    ];
    for _ in 0..3 {
        let axis = DVec3::new(r.random_range(-1.0..1.0), r.random_range(-0.2..0.2), r.random_range(-1.0..1.0)).normalize();
        turns.push(DMat3::from_axis_angle(axis, r.random_range(-3f64..3.0).to_radians()));
    }
    for (i, &(w, h)) in ERP_SIZES.iter().enumerate() {
        let src8 = noise(w, h, PixelFormat::Rgba8, 80 + i as u64);
        let srcf = SmoothField::new(85 + i as u64).erp(w, h, 3);
        for (k, rot) in turns.iter().enumerate() {
            let what = format!("erp_rotate {w}x{h} turn {k}");
            assert_matches(&what, &erp_rotate::gpu(&ctx, &src8, *rot, false).unwrap(), &erp_rotate::cpu(&src8, *rot, false).unwrap());
            assert_matches(&what, &erp_rotate::gpu(&ctx, &srcf, *rot, false).unwrap(), &erp_rotate::cpu(&srcf, *rot, false).unwrap());
        }
    }
    let masked = with_blob_mask(noise(202, 101, PixelFormat::Rgba8, 90), 0.3, 91);
    let g = erp_rotate::gpu(&ctx, &masked, turns[4], true).unwrap();
    let c = erp_rotate::cpu(&masked, turns[4], true).unwrap();
    assert_matches("erp_rotate masked", &g, &c);
}

#[test]
fn erp_rotate_identity_reproduces_the_panorama_and_a_turn_undoes() {
    // At pixel centres the identity samples each texel exactly.
    let src = SmoothField::new(92).erp(160, 80, 1);
    let same = erp_rotate::cpu(&src, DMat3::IDENTITY, false).unwrap();
    assert!(same.max_abs_diff(&src) < 1e-4, "{}", same.max_abs_diff(&src));
    // A smooth field turned by 2 degrees and back comes home to within the
    // two bilinear resamplings' blur.
    let q = DMat3::from_axis_angle(DVec3::new(0.3, 0.1, 1.0).normalize(), 2f64.to_radians());
    let back = erp_rotate::cpu(&erp_rotate::cpu(&src, q, false).unwrap(), q.transpose(), false).unwrap();
    let diff = back.max_abs_diff(&src);
    assert!(diff < 0.05, "turned and back: {diff}");
    assert!(erp_rotate::cpu(&src, q, false).unwrap().max_abs_diff(&src) > 2.0 * diff, "the turn must move the field");
}

#[test]
fn cubemap_to_erp_matches_cpu() {
    let ctx = ctx();
    for (i, &size) in [1u32, 5, 16, 37].iter().enumerate() {
        let faces = noise(size, 6 * size, PixelFormat::Rgba8, 70 + i as u64);
        for &(w, h) in &[(2u32, 1u32), (50, 25), (202, 101)] {
            let g = cubemap_to_erp::gpu(&ctx, &faces, w, h, false).unwrap();
            let c = cubemap_to_erp::cpu(&faces, w, h, false).unwrap();
            assert_matches(&format!("cubemap_to_erp {size} -> {w}x{h}"), &g, &c);
        }
    }
    let field = SmoothField::new(75);
    for &ch in &[1u32, 4] {
        let faces = field.cube(40, ch);
        let g = cubemap_to_erp::gpu(&ctx, &faces, 162, 81, false).unwrap();
        let c = cubemap_to_erp::cpu(&faces, 162, 81, false).unwrap();
        assert_matches(&format!("cubemap_to_erp f32x{ch}"), &g, &c);
    }
    let masked = noise(24, 144, PixelFormat::Rgba8, 76);
    let g = cubemap_to_erp::gpu(&ctx, &masked, 98, 49, true).unwrap();
    let c = cubemap_to_erp::cpu(&masked, 98, 49, true).unwrap();
    assert_matches("cubemap_to_erp masked", &g, &c);
}

#[test]
fn cubemap_round_trip_recovers_a_smooth_panorama_without_seams() {
    // ERP -> cube -> ERP on a smooth field: errors stay at interpolation
    // level everywhere, including along cube edges, the seam and the poles.
    let ctx = ctx();
    let field = SmoothField::new(80);
    let src = field.erp(256, 128, 4);
    let cube = erp_to_cubemap::gpu(&ctx, &src, 96, false).unwrap();
    let back = cubemap_to_erp::gpu(&ctx, &cube, 256, 128, false).unwrap();
    let erp = Erp::new(256, 128);
    let mut worst = 0.0f32;
    for y in 0..128 {
        for x in 0..256 {
            let want = field.eval(erp.pixel_center_bearing(x, y));
            let got = back.fetch(x, y);
            for c in 0..4 {
                worst = worst.max((want[c] - got[c]).abs());
            }
        }
    }
    assert!(worst < 5e-3, "round trip error {worst}");
}

#[test]
fn erp_downsample_matches_cpu() {
    let ctx = ctx();
    for (i, &(w, h)) in [(2u32, 1u32), (4, 2), (18, 9), (66, 33), (256, 128), (130, 64)].iter().enumerate() {
        let src = noise(w, h, PixelFormat::Rgba8, 90 + i as u64);
        let g = erp_downsample::gpu(&ctx, &src, false).unwrap();
        let c = erp_downsample::cpu(&src, false).unwrap();
        assert_matches(&format!("erp_downsample {w}x{h}"), &g, &c);
        let fsrc = SmoothField::new(95 + i as u64).erp(w, h, 2);
        let g = erp_downsample::gpu(&ctx, &fsrc, false).unwrap();
        let c = erp_downsample::cpu(&fsrc, false).unwrap();
        assert_matches(&format!("erp_downsample f32 {w}x{h}"), &g, &c);
    }
    let masked = with_blob_mask(noise(98, 49, PixelFormat::Rgba8, 99), 0.25, 100);
    let g = erp_downsample::gpu(&ctx, &masked, true).unwrap();
    let c = erp_downsample::cpu(&masked, true).unwrap();
    assert_matches("erp_downsample masked", &g, &c);
    let fmasked = with_blob_mask(SmoothField::new(101).erp(98, 49, 4), 0.25, 102);
    let g = erp_downsample::gpu(&ctx, &fmasked, true).unwrap();
    let c = erp_downsample::cpu(&fmasked, true).unwrap();
    assert_matches_masked("erp_downsample masked f32", &g, &c);
}

#[test]
fn erp_downsample_is_continuous_across_the_seam_and_poles() {
    // Downsampling a smooth field must stay close to the field everywhere;
    // clamping at the seam or the poles would show up in the first and last
    // columns and rows.
    let field = SmoothField::new(110);
    let src = field.erp(512, 256, 1);
    let d = erp_downsample::gpu(&ctx(), &src, false).unwrap();
    let erp = Erp::new(256, 128);
    for &(x, y) in &[(0u32, 0u32), (255, 0), (0, 127), (255, 127), (128, 64)] {
        let want = field.eval(erp.pixel_center_bearing(x, y))[0];
        assert!((d.fetch(x, y)[0] - want).abs() < 3e-3, "({x},{y}) {} vs {want}", d.fetch(x, y)[0]);
    }
}

#[test]
fn bad_kernel_inputs_are_errors_not_panics() {
    let ctx = ctx();
    let grey = noise(20, 10, PixelFormat::F32 { channels: 1 }, 1);
    assert!(erp_to_cubemap::gpu(&ctx, &grey, 8, true).is_err(), "mask needs an alpha channel");
    assert!(erp_to_cubemap::gpu(&ctx, &grey, 0, false).is_err());
    assert!(cubemap_to_erp::gpu(&ctx, &grey, 10, 5, false).is_err(), "not six stacked faces");
    let empty = im360::raster::Raster::new(0, 0, PixelFormat::Rgba8);
    assert!(erp_downsample::gpu(&ctx, &empty, false).is_err());
    assert!(erp_to_cubemap::cpu(&empty, 4, false).is_err());
}

#[test]
fn erp_to_cubemap_with_margin_matches_cpu_and_the_widened_pinhole() {
    let ctx = ctx();
    let src = noise(202, 101, PixelFormat::Rgba8, 120);
    for &(size, margin) in &[(13u32, 3u32), (40, 5), (1, 1)] {
        let g = erp_to_cubemap::job_with_margin(&ctx, &src, size, margin, false).unwrap().run(&ctx).unwrap();
        let c = erp_to_cubemap::cpu_with_margin(&src, size, margin, false).unwrap();
        assert_eq!((g.width, g.height), (size + 2 * margin, 6 * (size + 2 * margin)));
        assert_matches(&format!("erp_to_cubemap {size} + margin {margin}"), &g, &c);
    }
    // Face +Z with a margin is the pinhole with f = size / 2 over the wider view.
    let (size, margin) = (40u32, 5u32);
    let view = size + 2 * margin;
    let cam = Pinhole { width: view, height: view, fx: 20.0, fy: 20.0, cx: 0.5 * view as f64, cy: 0.5 * view as f64 };
    let faces = erp_to_cubemap::cpu_with_margin(&src, size, margin, false).unwrap();
    let posz = &im360::resample::split_faces(&faces)[4];
    let persp = erp_to_perspective::cpu(&src, &cam, DMat3::IDENTITY, false).unwrap();
    assert!(posz.max_abs_diff(&persp) <= U8_TOL);
    // Margin 0 is the plain cubemap.
    assert_eq!(erp_to_cubemap::cpu_with_margin(&src, 16, 0, false).unwrap(), erp_to_cubemap::cpu(&src, 16, false).unwrap());
}

/// lum_quads against its CPU twin: every 16-bit code within one (the kernel
/// forms luminance in f32, the twin in f64), on noise with a blob mask
/// (alpha 0 and 255) and soft alpha, for several panoramas in one buffer;
/// the seam column, the pole rows (-1 and h - 1) and 2x1 included. Then the
/// topology itself: quad (c, -1)'s top pair is row 0 half a turn away.
#[test]
fn lum_quads_match_cpu_across_seam_and_poles() {
    let ctx = ctx();
    for (i, &(w, h)) in ERP_SIZES.iter().enumerate() {
        let mut imgs =
            [with_blob_mask(noise(w, h, PixelFormat::Rgba8, 40 + i as u64), 0.3, 7), noise(w, h, PixelFormat::Rgba8, 60 + i as u64)];
        // Soft alpha on the second.
        for (k, px) in imgs[1].words.iter_mut().enumerate() {
            *px = (*px & 0x00ff_ffff) | (((k * 37) % 256) as u32) << 24;
        }
        let words: Vec<u32> = imgs.iter().flat_map(|r| r.words.iter().copied()).collect();
        let (buf, images) = lum_quads::quads(&ctx, &words, w, h).unwrap();
        assert_eq!(images, 2);
        // Rows are a texture copy's pitch apart; the padding is never read.
        let padded: Vec<[u32; 4]> = im360::gpu::buffer::readback_array(&ctx, &buf).unwrap();
        let pitch = im360::gpu::buffer::texture_row_pitch(w) as usize;
        assert_eq!(padded.len(), 2 * (h as usize + 1) * pitch);
        let g: Vec<[u32; 4]> = padded.chunks(pitch).flat_map(|row| row[..w as usize].iter().copied()).collect();
        let per = lum_quads::quads_per_image(w, h) as usize;
        assert_eq!(g.len(), 2 * per);
        for (k, img) in imgs.iter().enumerate() {
            let c = lum_quads::cpu(img);
            assert_eq!(c.len(), per);
            for (q, (a, b)) in g[k * per..(k + 1) * per].iter().zip(&c).enumerate() {
                for lane in 0..4 {
                    for half in [0, 16] {
                        let (x, y) = ((a[lane] >> half) & 0xffff, (b[lane] >> half) & 0xffff);
                        assert!(x.abs_diff(y) <= 1, "{w}x{h} image {k} quad {q} word {lane}: {x} vs {y}");
                    }
                }
            }
            // Quad (c, -1) holds texels (c + w/2, 0) and (c + 1 + w/2, 0) on top, (c, 0) and (c + 1, 0) below.
            let (wi, hi) = (w as i64, h as i64);
            for col in [0i64, wi / 2, wi - 1] {
                let q = c[col as usize];
                let top = lum_quads::lum_texel(img, (col + wi / 2) % wi, 0);
                let below = lum_quads::lum_texel(img, col, 0);
                assert!(
                    ((q[0] & 0xffff) as f64 / 65535.0 - top.0).abs() < 1e-9 && ((q[1] & 0xffff) as f64 / 65535.0 - below.0).abs() < 1e-9
                );
                // And quad (c, h - 1)'s bottom pair is row h - 1 half a turn away.
                let q = c[(hi * wi + col) as usize];
                let under = lum_quads::lum_texel(img, (col + wi / 2) % wi, hi - 1);
                assert!(((q[1] & 0xffff) as f64 / 65535.0 - under.0).abs() < 1e-9);
            }
        }
    }
    // Words that are not whole panoramas are an error, not a panic.
    assert!(lum_quads::upload(&ctx, &[0u32; 5], 2, 2).is_err());
    assert!(lum_quads::upload(&ctx, &[], 2, 2).is_err());
}
