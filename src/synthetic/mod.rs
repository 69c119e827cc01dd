//! Synthetic indoor scenes with exact ground truth.
//!
//! `spec` reads a scene description (TOML, presets in `scenes/`), `layout`
//! turns it into triangles, materials and lights, `cameras` places the
//! panoramas and derives the matching pairs, `bvh` flattens an obvhs BVH for
//! the GPU, `trace` renders ERP panoramas with the WGSL ray tracer (and its
//! CPU reference), and `generate` writes a capture folder.
//! `demo` is the tiny box-room panorama used by `cubemap --demo`.

pub mod bench_cases;
pub mod cameras;
pub mod demo;
pub mod generate;
pub mod layout;
pub mod materials;
pub mod spec;
pub mod trace;

pub use demo::demo_room_erp;
