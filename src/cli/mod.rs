pub mod bench;
pub mod cubemap;
pub mod eval;
pub mod geometry;
pub mod info;
pub mod matches;
pub mod scene;
pub mod sfm;
