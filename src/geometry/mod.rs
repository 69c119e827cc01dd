//! Geometry: from a scalar field (a neural SDF, or an analytic one in the
//! tests) to a welded triangle mesh. `marching_cubes` runs on the GPU with
//! its case table derived in `mc_table`; `mesh` checks and cleans the result.

pub mod marching_cubes;
pub mod mc_table;
pub mod mesh;
