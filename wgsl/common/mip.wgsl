// Mip chains; twin: src/texture/mip.rs (MipChain::level).
// A mip chain keeps its levels one after another in one buffer, level 0
// (the texture itself) first. Each level halves its parent, rounding up, so
// an odd edge's last texel is its parent's only child on that side; the
// box filter and its adjoint are in mip_build.wgsl / mip_adjoint.wgsl.
struct MipLevel {
    // texels before this level
    offset: u32,
    width: u32,
    height: u32,
}

fn mip_level(width: u32, height: u32, k: u32) -> MipLevel {
    var o = 0u;
    var w = width;
    var h = height;
    for (var i = 0u; i < k; i++) {
        o += w * h;
        w = max(1u, (w + 1u) / 2u);
        h = max(1u, (h + 1u) / 2u);
    }
    return MipLevel(o, w, h);
}
