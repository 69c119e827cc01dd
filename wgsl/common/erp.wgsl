// ERP conventions; the f64 twin is src/camera/erp.rs.
// theta = TAU * x / W - PI, phi = PI * y / H - PI/2 on continuous pixel coordinates.

const PI: f32 = 3.14159265358979;
const TAU: f32 = 6.28318530717959;
const HALF_PI: f32 = 1.57079632679490;

fn erp_bearing(x: f32, y: f32, w: f32, h: f32) -> vec3<f32> {
    let theta = TAU * x / w - PI;
    let phi = PI * y / h - HALF_PI;
    let cp = cos(phi);
    return vec3<f32>(sin(theta) * cp, sin(phi), cos(theta) * cp);
}

// Continuous pixel coordinates of a direction; x in [0, W).
fn erp_project(d: vec3<f32>, w: f32, h: f32) -> vec2<f32> {
    let theta = atan2(d.x, d.z);
    let phi = atan2(d.y, length(d.xz));
    var x = (theta + PI) * (w / TAU);
    if x >= w {
        x -= w;
    }
    return vec2<f32>(x, (phi + HALF_PI) * (h / PI));
}
