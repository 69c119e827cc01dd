// The SSIM passes' image planes, four to a vec4: plane p of pixel i of an
// n-pixel image is f32 number plane_at(p, i, n), so that ssim_blur.wgsl
// moves four planes per load (llvmpipe turns each storage load into a
// per-lane loop, whatever its width). Twin: src/texture/ssim.rs `at`.
fn plane_at(p: u32, i: u32, n: u32) -> u32 {
    return (p / 4u) * 4u * n + 4u * i + (p % 4u);
}
