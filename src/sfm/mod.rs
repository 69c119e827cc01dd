//! Spherical structure from motion. So far: descriptor matching on the GPU
//! (`matching`), matching pairs from files (`pairs`), imported matches from
//! other matchers (`external`), and quantised multi-view tracks (`tracks`).

pub mod absolute_pose;
pub mod bench_cases;
pub mod bundle;
pub mod degenerate;
pub mod dense;
pub mod essential;
pub mod external;
pub mod features;
pub mod floor;
pub mod homography;
pub mod levelling;
pub mod loops;
pub mod mapper;
pub mod matcher;
pub mod matching;
pub mod pair_cache;
pub mod pairs;
pub mod pose_search;
pub mod ransac;
pub mod relative_pose;
pub mod retrieval;
pub mod tracks;
pub mod triangulation;
pub mod upright;
pub mod vertical;
