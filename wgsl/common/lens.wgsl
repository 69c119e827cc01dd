// A view's pixel rays, the texture stage's convention (src/texture/raster.rs,
// Lens::ray): the unit camera-frame ray through the pixel centre (x, y)
// (already +0.5) of an ERP view (lens 0; k = its first row in the whole
// panorama, the whole panorama's height: a band of rows is a view too) or a
// pinhole one (lens 1, k = fx, fy, cx, cy).
#import erp

fn lens_ray(lens: u32, k: vec4<f32>, x: f32, y: f32, width: u32, height: u32) -> vec3<f32> {
    if lens == 0u {
        return erp_bearing(x, y + k.x, f32(width), k.y);
    }
    return normalize(vec3<f32>((x - k.z) / k.x, (y - k.w) / k.y, 1.0));
}
