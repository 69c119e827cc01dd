//! Files other tools read: PLY meshes, textured OBJ and GLB, EXR maps, COLMAP text models.

pub mod colmap;
pub mod cubemap_rig;
pub mod exr;
pub mod glb;
pub mod obj;
pub mod ply;
pub mod transforms;
