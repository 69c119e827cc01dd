//! Structure from motion from Rust: generate the small synthetic capture,
//! map it, and score the poses against its ground truth.
//!
//! ```sh
//! cargo run --release --example sfm -- [OUT]   # default: out/example-sfm
//! ```

use anyhow::Result;
use im360::pipeline::{eval, scene, sfm, Context};
use im360::scene::capture::Capture;
use std::path::PathBuf;

fn main() -> Result<()> {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "out/example-sfm".into()));
    let capture = out.join("capture");
    let generated = scene::run(&Context::new(&capture), &scene::Spec::Preset("tiny"), &scene::Options::default())?;
    println!("{generated}");

    let ctx = Context::new(&out).with_progress(true);
    let report = sfm::run(&ctx, &Capture::open(&capture)?, &sfm::Options::default())?;
    println!("{report}");

    let scores = eval::score_model(&capture.join("gt.json"), &out.join("sfm"))?;
    println!("poses against the ground truth: {}", serde_json::to_string(&scores.poses)?);
    Ok(())
}
