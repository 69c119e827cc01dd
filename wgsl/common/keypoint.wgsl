// A detected keypoint: position in octave pixels (pixel centres at
// integers), absolute scale in octave pixels, DoG response, face, octave and
// level. Rust twin: `Keypoint` in src/sfm/features/detect.rs.
struct Keypoint {
    x: f32,
    y: f32,
    sigma: f32,
    response: f32,
    layer: u32,
    octave: u32,
    level: u32,
    _pad: u32,
}
