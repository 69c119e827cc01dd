//! The GPU host itself: dispatch folding past 65535 workgroups (with the
//! `iota` kernel against its CPU reference), chunked and oversized bindings,
//! shader validation and overrides, and the timestamp profiler.

use im360::gpu::registry::validate;
use im360::gpu::source::ShaderSources;
use im360::gpu::{buffer, iota, GpuContext, GpuError, GpuOptions, Profiler, Workgroups};
use kernels_tests::ctx;
use std::path::PathBuf;

#[test]
fn iota_matches_cpu_for_empty_small_and_unaligned_sizes() {
    let ctx = ctx();
    for &n in &[0u32, 1, 63, 64, 65, 1000, 4097] {
        assert_eq!(iota::gpu(&ctx, n, 7, 3, None).unwrap(), iota::cpu(n, 7, 3), "n = {n}");
    }
}

#[test]
fn iota_folds_dispatches_past_65535_workgroups() {
    let ctx = ctx();
    // 65535 * 64 + 777 items need 65536 + 12 workgroups: more than one row.
    let n = 65535 * 64 + 777;
    assert!(Workgroups::for_items(n as u64, 64).0 > ctx.limits.max_compute_workgroups_per_dimension as u64);
    let got = iota::gpu(&ctx, n, 5, 11, None).unwrap();
    let want = iota::cpu(n, 5, 11);
    let bad = got.iter().zip(&want).position(|(a, b)| a != b);
    assert_eq!(bad, None, "first mismatch at {bad:?}");
    assert_eq!(got.len(), want.len());
}

#[test]
fn iota_chunks_outputs_across_bindings() {
    let ctx = ctx();
    assert_eq!(iota::gpu(&ctx, 5003, 2, 9, Some(1000)).unwrap(), iota::cpu(5003, 2, 9));
}

#[test]
fn oversized_binding_is_refused_with_a_clear_error() {
    let ctx = ctx();
    let limit = ctx.max_binding_size();
    if limit >= ctx.limits.max_buffer_size {
        eprintln!("this adapter binds whole buffers of any size; nothing to refuse");
        return;
    }
    let big = buffer::storage_zeroed(&ctx, "too big", limit + 256).unwrap();
    let params = iota::Params { n: 1, a: 1, b: 0, base: 0 };
    let err = ctx.run::<iota::Iota>(&params, &[&big], Workgroups(1)).unwrap_err();
    assert!(matches!(err, GpuError::BindingTooLarge { kernel: "iota", .. }), "{err}");
    assert!(err.to_string().contains("limit"), "{err}");
}

#[test]
fn every_embedded_kernel_validates_and_builds() {
    let ctx = ctx();
    let sources = ShaderSources::new(None).unwrap();
    let kernels = ShaderSources::embedded_kernels();
    for k in ["erp_to_cubemap", "erp_to_perspective", "cubemap_to_erp", "erp_downsample", "iota"] {
        assert!(kernels.contains(&k), "{k} is not embedded");
    }
    for k in kernels {
        let src = sources.kernel(k).unwrap();
        validate(&src, ctx.features).unwrap_or_else(|e| panic!("{k}: {e}"));
    }
    // Building through wgpu too (pipelines are cached afterwards).
    ctx.pipeline::<iota::Iota>().unwrap();
    let a = ctx.pipeline::<iota::Iota>().unwrap();
    let b = ctx.pipeline::<iota::Iota>().unwrap();
    assert!(std::sync::Arc::ptr_eq(&a, &b), "pipelines must be cached");
}

#[test]
fn pipelines_are_cached_per_pixel_format_constant() {
    use im360::raster::PixelFormat;
    use im360::resample::{erp_to_cubemap::ErpToCubemap, pixel_constants};
    let ctx = ctx();
    let rgba = ctx.pipeline_with::<ErpToCubemap>(&pixel_constants(PixelFormat::Rgba8)).unwrap();
    let f3 = ctx.pipeline_with::<ErpToCubemap>(&pixel_constants(PixelFormat::F32 { channels: 3 })).unwrap();
    let again = ctx.pipeline_with::<ErpToCubemap>(&pixel_constants(PixelFormat::Rgba8)).unwrap();
    assert!(std::sync::Arc::ptr_eq(&rgba, &again));
    assert!(!std::sync::Arc::ptr_eq(&rgba, &f3));
}

fn override_dir(tag: &str, files: &[(&str, &str)]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("im360-override-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("common")).unwrap();
    for (name, text) in files {
        std::fs::write(dir.join(name), text).unwrap();
    }
    dir
}

fn context_with(dir: &std::path::Path) -> std::sync::Arc<GpuContext> {
    GpuContext::new(&GpuOptions { wgsl_dir: Some(dir.to_path_buf()) }).unwrap()
}

const IOTA_SEVEN: &str = "#import dispatch
struct Params { n: u32, a: u32, b: u32, base: u32, }
@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> out: array<u32>;
@compute @workgroup_size(32, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 32u + li;
    if i < params.n { out[i] = 7u; }
}
";

#[test]
fn override_dir_replaces_a_kernel_by_file_name() {
    let dir = override_dir("ok", &[("iota.wgsl", IOTA_SEVEN)]);
    let ctx = context_with(&dir);
    // The override's own workgroup size (32) is honoured by the host.
    assert_eq!(ctx.pipeline::<iota::Iota>().unwrap().workgroup_size, [32, 1, 1]);
    let out = iota::gpu(&ctx, 100, 1, 0, None).unwrap();
    assert!(out.iter().all(|&v| v == 7), "override not used: {:?}", &out[..4]);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn override_syntax_error_names_file_line_and_column() {
    let bad = IOTA_SEVEN.replace("if i < params.n { out[i] = 7u; }", "if i < params.n { out[i] = 7u }");
    let dir = override_dir("syntax", &[("iota.wgsl", &bad)]);
    let ctx = context_with(&dir);
    let err = ctx.pipeline::<iota::Iota>().map(|_| ()).unwrap_err();
    let msg = err.to_string();
    match &err {
        GpuError::Shader { file, line, .. } => {
            assert!(file.ends_with("iota.wgsl") && file.contains(dir.to_str().unwrap()), "{msg}");
            assert_eq!(*line, 8, "{msg}");
        }
        other => panic!("expected a shader error, got {other}"),
    }
    assert!(!msg.contains('\n'), "one line: {msg}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn errors_in_imported_modules_point_at_the_module() {
    let dir = override_dir(
        "import",
        &[(
            "common/dispatch.wgsl",
            "\nfn workgroup_linear(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {\n    return wid.x + undefined_thing;\n}\n",
        )],
    );
    let ctx = context_with(&dir);
    let err = ctx.pipeline::<iota::Iota>().map(|_| ()).unwrap_err();
    match &err {
        GpuError::Shader { file, line, .. } => assert!(file.ends_with("common/dispatch.wgsl") && *line == 3, "{err}"),
        other => panic!("expected a shader error, got {other}"),
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn override_with_the_wrong_interface_is_refused() {
    let wrong = IOTA_SEVEN.replace("@binding(1) var<storage, read_write>", "@binding(2) var<storage, read_write>");
    let dir = override_dir("iface", &[("iota.wgsl", &wrong)]);
    let ctx = context_with(&dir);
    let err = ctx.pipeline::<iota::Iota>().map(|_| ()).unwrap_err();
    assert!(matches!(err, GpuError::ShaderInterface { .. }), "{err}");
    // Uniform and storage bindings are not interchangeable, either way round:
    // p3p_score's correspondences are a uniform block (Access::Uniform).
    let p3p = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../wgsl/p3p_score.wgsl")).unwrap();
    let as_storage = p3p.replace("var<uniform> corr: array<vec4<f32>, 4096>", "var<storage, read> corr: array<vec4<f32>>");
    let as_uniform = p3p.replace("var<storage, read> poses: array<Pose>", "var<uniform> poses: array<Pose, 4>");
    assert!(as_storage != p3p && as_uniform != p3p);
    for (tag, src) in [("ustor", as_storage), ("sunif", as_uniform)] {
        let d = override_dir(tag, &[("p3p_score.wgsl", &src)]);
        let err = context_with(&d).pipeline::<im360::sfm::absolute_pose::P3pScore>().map(|_| ()).unwrap_err();
        assert!(matches!(err, GpuError::ShaderInterface { .. }), "{tag}: {err}");
        std::fs::remove_dir_all(d).unwrap();
    }
    // The patch matchers' images are a u32 texture array (Access::Texture):
    // a storage buffer or a float texture in its place is refused.
    let rest = "@group(0) @binding(2) var<storage, read> jobs: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> queries: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> out: array<vec4<f32>>;
@compute @workgroup_size(64, 1, 1)
fn main() { out[0] = vec4<f32>(IMAGE + queries[0].x + jobs[0].x); }
";
    for (tag, decl, read) in [
        ("tstor", "var<storage, read> images: array<vec4<u32>>;", "f32(images[0].x)"),
        ("tf32", "var images: texture_2d_array<f32>;", "textureLoad(images, vec2<i32>(0), 0, 0).x"),
    ] {
        let src = format!("@group(0) @binding(1) {decl}\n{}", rest.replace("IMAGE", read));
        let d = override_dir(tag, &[("dense_epipolar.wgsl", &src)]);
        let err = context_with(&d).pipeline::<im360::sfm::dense::DenseEpipolar>().map(|_| ()).unwrap_err();
        assert!(matches!(err, GpuError::ShaderInterface { .. }), "{tag}: {err}");
        std::fs::remove_dir_all(d).unwrap();
    }
    // A tile kernel's TILE x TILE workgroup is part of its contract with the host.
    let tile = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../wgsl/erp_downsample.wgsl")).unwrap();
    let dir3 = override_dir("wg", &[("erp_downsample.wgsl", &tile.replace("@workgroup_size(TILE, TILE, 1)", "@workgroup_size(16, 4, 1)"))]);
    let err = context_with(&dir3).pipeline::<im360::resample::erp_downsample::ErpDownsample>().map(|_| ()).unwrap_err();
    assert!(err.to_string().contains("workgroup"), "{err}");
    std::fs::remove_dir_all(dir3).unwrap();
    let no_main = IOTA_SEVEN.replace("fn main(", "fn not_main(");
    let dir2 = override_dir("entry", &[("iota.wgsl", &no_main)]);
    let err = context_with(&dir2).pipeline::<iota::Iota>().map(|_| ()).unwrap_err();
    assert!(err.to_string().contains("entry point"), "{err}");
    std::fs::remove_dir_all(dir).unwrap();
    std::fs::remove_dir_all(dir2).unwrap();
}

/// A buffer where the kernel reads a texture (and the reverse) is an
/// error naming the binding, not a wgpu panic.
#[test]
fn a_binding_of_the_wrong_kind_is_refused() {
    use im360::gpu::Bind;
    use im360::sfm::dense::{DenseEpipolar, Params};
    let ctx = ctx();
    let buf = buffer::storage_zeroed(&ctx, "b", 64).unwrap();
    let params: Params = bytemuck::Zeroable::zeroed();
    let err =
        ctx.run_bound::<DenseEpipolar>(&params, &[(&buf).into(), (&buf).into(), (&buf).into(), (&buf).into()], Workgroups(1)).unwrap_err();
    assert!(err.to_string().contains("binding 1 is Texture"), "{err}");
    let tex = im360::resample::lum_quads::upload(&ctx, &[0u32; 8], 4, 2).unwrap();
    let err = ctx
        .run_bound::<DenseEpipolar>(&params, &[(&tex).into(), Bind::from(&tex), (&buf).into(), (&buf).into()], Workgroups(1))
        .unwrap_err();
    assert!(err.to_string().contains("binding 2 is Read"), "{err}");
}

#[test]
fn profiler_reports_gpu_time_per_pass() {
    let ctx = ctx();
    let n = 1 << 20;
    let buf = buffer::storage_zeroed(&ctx, "iota", n as u64 * 4).unwrap();
    let mut profiler = Profiler::new(&ctx, 4);
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let params = iota::Params { n, a: 1, b: 0, base: 0 };
    for _ in 0..3 {
        ctx.dispatch::<iota::Iota>(
            &mut enc,
            &params,
            &[&buf],
            Workgroups::for_items(n as u64, ctx.pipeline::<iota::Iota>().unwrap().group_size()),
            Some(&mut profiler),
        )
        .unwrap();
    }
    let times = profiler.submit_and_read(&ctx, enc).unwrap();
    if ctx.has_timestamps() {
        assert_eq!(times.len(), 3);
        assert!(times.iter().all(|(l, d)| *l == "iota" && d.as_nanos() > 0), "{times:?}");
        // One pass cannot take longer than a whole second for 4 MiB of writes.
        assert!(times.iter().all(|(_, d)| d.as_secs_f64() < 1.0), "{times:?}");
    } else {
        assert_eq!(times.len(), 1);
    }
}

/// Bindings are checked by name as well as by kind: a shader whose
/// buffers were renamed or renumbered would be handed a buffer meant for
/// another.
#[test]
fn a_binding_the_host_does_not_name_is_refused() {
    let renamed = IOTA_SEVEN.replace(" out:", " result:").replace("out[", "result[");
    assert!(renamed != IOTA_SEVEN);
    let d = override_dir("names", &[("iota.wgsl", &renamed)]);
    let err = context_with(&d).pipeline::<iota::Iota>().map(|_| ()).unwrap_err();
    assert!(err.to_string().contains("`result` is at @binding(1), where the host binds `out`"), "{err}");
    std::fs::remove_dir_all(d).unwrap();
}
