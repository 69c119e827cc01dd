//! The pipeline's stages as a library: each module is one stage with its
//! `Options` (the command line's flags and a config file's table are the
//! same struct), a typed `Report` (what the stage also writes as JSON) and
//! a `run` that works in a [`Context`]: the output folder, the GPU,
//! progress and interruption.
//!
//! | stage | reads | writes |
//! | --- | --- | --- |
//! | [`matches`] | the capture | features, matches, tracks, two-view poses |
//! | [`sfm`] | the matches (made first when missing) | a COLMAP model in `sfm/` |
//! | [`priors`] | posed panoramas | depth and normal maps in `priors/` |
//! | [`geometry`] | posed panoramas, priors | `geometry/mesh.ply` |
//! | [`texture`] | posed panoramas, the mesh | `texture/mesh.glb` and the appearance model |
//! | [`render`] | the appearance model | an image from any pose |
//! | [`run`] | a capture | all of the above, `report.json` and `report.html` |
//!
//! Structure from motion on a generated capture:
//!
//! ```no_run
//! use im360::pipeline::{sfm, Context};
//! use im360::scene::capture::Capture;
//!
//! # fn main() -> anyhow::Result<()> {
//! let capture = Capture::open("captures/home".as_ref())?;
//! let ctx = Context::new("out/home");
//! let report = sfm::run(&ctx, &capture, &sfm::Options::default())?;
//! println!("{} of {} panoramas registered", report.registered, report.images);
//! # Ok(())
//! # }
//! ```
//!
//! Every option has its flag's default, and a config table sets some of them:
//!
//! ```
//! use im360::pipeline::{geometry, options};
//!
//! let table: toml::Table = "iterations = 150\nrays = 512".parse().unwrap();
//! let o: geometry::Options = options::from_table(&table).unwrap();
//! assert_eq!((o.iterations, o.rays, o.samples), (150, 512, geometry::Options::default().samples));
//! assert!(options::from_table::<geometry::Options>(&"iteratons = 5".parse().unwrap()).is_err());
//! ```

mod context;
pub mod eval;
pub mod fingerprint;
pub mod geometry;
pub mod interrupt;
pub mod matches;
pub mod options;
pub mod posed;
pub mod priors;
pub mod render;
pub mod run;
pub mod scene;
pub mod sfm;
pub mod texture;

pub use context::Context;
