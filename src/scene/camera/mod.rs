//! The one place for geometric conventions (see `shared/DESIGN.md`).
//!
//! * ERP: COLMAP 4.x `EQUIRECTANGULAR`. Pixel centres at +0.5;
//!   `theta = 2*pi*x/W - pi`, `phi = pi*y/H - pi/2` on *continuous* pixel
//!   coordinates `(x, y) = (c + 0.5, r + 0.5)`; bearing
//!   `(sin(theta)cos(phi), sin(phi), cos(theta)cos(phi))`.
//! * Camera frame: x right, y down, z forward.
//! * Poses are `cam_from_world` (`X_c = R X_w + t`), quaternions (w, x, y, z).
//! * Cube faces: 90-degree pinholes, `f = size/2`, ordered +X, -X, +Y, -Y, +Z, -Z.
//!
//! Host-side maths is f64. The WGSL twins of these functions live in
//! `wgsl/common/erp.wgsl` and `wgsl/common/cube.wgsl`.

pub mod cube;
pub mod epipolar;
pub mod erp;
pub mod pinhole;
pub mod pose;

pub use cube::{CubeFace, CUBE_FACES};
pub use erp::Erp;
pub use pinhole::Pinhole;
pub use pose::{relative, Pose};
