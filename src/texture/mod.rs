//! The texture stage: the UV atlas (`atlas`), which face each pixel of a
//! view sees (`raster`), and the bilinear or trilinear texture lookup with
//! its adjoint (`sample`, on mip chains from `mip` at levels of detail from
//! `lod`), the two halves of the differentiable rasteriser that the
//! texture optimisation runs on, and the bake of an atlas from the
//! panoramas (`bake`); then the optimisation (`optimise`) of the diffuse
//! texture, the specular features and their network (`specular`) under the
//! photometric loss (`photo`, with `ssim`), the panoramas' pose
//! corrections that the same loss drives (`pose_grad`), and its gradient
//! to the mesh's vertices (`vertex_grad`), which refines the mesh
//! (`mesh_refine`). Each kernel's module sits
//! beside its WGSL file and holds its CPU reference.

pub mod atlas;
pub mod bake;
pub mod bench_cases;
pub mod init;
pub mod level;
pub mod lod;
pub mod mesh_refine;
pub mod mip;
pub mod model;
pub mod optimise;
pub mod photo;
pub mod pose_grad;
pub mod raster;
pub mod sample;
pub mod score;
pub mod select;
pub mod specular;
pub mod ssim;
pub mod vertex_grad;
