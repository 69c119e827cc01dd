//! The core types every stage shares, below all of them: the capture and
//! its images (`capture`), cameras, poses and the ERP model with every
//! convention (`camera`), COLMAP models (`colmap`), two panoramas' matches (`matches`), triangle meshes (`mesh`), and the BVH over
//! triangles that ray queries use (`bvh`). Stages import from here, never
//! from each other, for these.

pub mod bvh;
pub mod camera;
pub mod capture;
pub mod colmap;
pub mod matches;
pub mod mesh;

pub use bvh::{Bvh, Tri};
pub use mesh::Mesh;
