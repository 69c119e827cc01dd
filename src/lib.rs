//! im360: GPU-first indoor mapping from sparse 360-degree panoramas.
//!
//! The host is thin: `gpu` runs WGSL kernels (in `wgsl/`, one file each),
//! `scene` holds the core types (`scene::camera` every convention), `raster` is the pixel layout the kernels
//! share, and each kernel's host wrapper sits beside its CPU reference
//! (for example `resample::erp_to_cubemap` and `wgsl/erp_to_cubemap.wgsl`).

pub mod bench;
pub mod digest;
pub mod eval;
pub mod export;
pub mod faults;
pub mod geometry;
pub mod gpu;
pub mod io;
pub mod linalg;
pub mod memory;
pub mod nn;
pub mod pipeline;
pub mod random;
pub mod raster;
pub mod resample;
pub mod scene;
pub mod sfm;
pub mod synthetic;
pub mod texture;
pub mod timing;
