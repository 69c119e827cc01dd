//! SIFT-style features on cube faces. `planes` holds the scale-space
//! kernels (grey conversion, separable Gaussian blur, octave downsampling).
//! Detection, orientation and descriptors follow.

pub mod describe;
pub mod detect;
pub mod planes;
