//! Geometry: the neural SDF's building blocks and the mesh it becomes.
//! `hash_grid` is the multiresolution hash encoding and `mlp` the small
//! networks (forward and backward on the GPU), `render` the VolSDF volume
//! renderer (forward and backward), `adam` their optimiser, and `field` the
//! neural SDF and its training loop built from them, fed by `views` (rays
//! from cube faces or ERP pixels, with their priors), sampled through
//! `occupancy`, with the patch depth loss of `depth_loss` and per-view
//! pose corrections learned alongside (`pose_refine`); `mvs` and
//! `planar` make the built-in priors, kept between the building's floor and
//! ceiling by `vertical_span`;
//! `marching_cubes` turns a sampled field into a welded mesh on the GPU,
//! with its case table derived in `mc_table`; `mesh` checks and cleans the
//! result, `holes` closes its openings that no camera sees through, and `simplify` collapses it to a face budget before texturing.

pub mod bench_cases;
pub mod depth_loss;
pub mod field;
pub mod hash_grid;
pub mod holes;
pub mod marching_cubes;
pub mod mc_table;
pub mod mesh;
pub mod mvs;
pub mod occupancy;
pub mod planar;
pub mod pose_refine;
pub mod render;
pub mod simplify;
pub mod vertical_span;
pub mod views;
