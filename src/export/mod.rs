//! Files other tools read: PLY meshes, EXR maps, COLMAP text models.

pub mod colmap;
pub mod cubemap_rig;
pub mod exr;
pub mod ply;
pub mod transforms;
