//! Evaluation: pose accuracy (`pose`), image quality (`image`) and surface
//! accuracy (`geometry`), each against ground truth.

pub mod geometry;
pub mod image;
pub mod matches;
pub mod pose;
