//! Files other tools read: PLY meshes, EXR maps, COLMAP text models.

pub mod colmap;
pub mod exr;
pub mod ply;
