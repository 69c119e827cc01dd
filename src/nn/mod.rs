//! Small networks and their optimiser, shared by the geometry stage (the
//! SDF's and colour's networks) and the texture stage (the specular
//! network): fully fused MLPs with their forward and backward kernels
//! (`mlp`), and Adam over GPU parameter buffers (`adam`).

pub mod adam;
pub mod bench_cases;
pub mod mlp;
