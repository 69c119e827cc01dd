// ERP conventions; the f64 twin is src/scene/camera/erp.rs.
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
// atan2 to about 2e-8 relative error on every adapter. The built-in's
// accuracy is left to the driver (Vulkan allows 4096 ulp) and on lavapipe it
// is slow. This reduces to a = min/max in [0, 1] and evaluates the
// Abramowitz-Stegun 4.4.49 polynomial, with one division.
// atan2(0, 0) is 0, as in src/scene/camera/erp.rs.
fn atan2_accurate(y: f32, x: f32) -> f32 {
    let ax = abs(x);
    let ay = abs(y);
    let mx = max(ax, ay);
    let a = select(min(ax, ay) / mx, 0.0, mx == 0.0);
    let z = a * a;
    var p = 0.0028662257;
    p = p * z - 0.0161657367;
    p = p * z + 0.0429096138;
    p = p * z - 0.0752896400;
    p = p * z + 0.1065626393;
    p = p * z - 0.1420889944;
    p = p * z + 0.1999355085;
    p = p * z - 0.3333314528;
    var r = (p * z + 1.0) * a;
    r = select(r, HALF_PI - r, ay > ax);
    r = select(r, PI - r, x < 0.0);
    return select(r, -r, y < 0.0);
}

// Exactly at a pole theta is 0.
fn erp_project(d: vec3<f32>, w: f32, h: f32) -> vec2<f32> {
    let theta = atan2_accurate(d.x, d.z);
    let phi = atan2_accurate(d.y, length(d.xz));
    var x = (theta + PI) * (w / TAU);
    if x >= w {
        x -= w;
    }
    return vec2<f32>(x, (phi + HALF_PI) * (h / PI));
}

// Index of texel (c, r) of a w x h ERP with the sphere's topology: columns
// wrap across the seam, and a row past a pole is the edge row half a turn
// away. Taps stay within one turn of the image, so one add or subtract
// wraps them (integer division would be scalarised on SIMD drivers).
fn erp_texel_index(c: i32, r: i32, width: u32, height: u32) -> u32 {
    let w = i32(width);
    let h = i32(height);
    var cc = c;
    var rr = r;
    if rr < 0 {
        rr = -1 - rr;
        cc += w / 2;
    } else if rr >= h {
        rr = 2 * h - 1 - rr;
        cc += w / 2;
    }
    cc = select(cc, cc + w, cc < 0);
    cc = select(cc, cc - w, cc >= w);
    // Zero-weight taps of small images can reach two rows past a pole.
    rr = clamp(rr, 0, h - 1);
    return u32(rr) * width + u32(cc);
}
