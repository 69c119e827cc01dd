//! `im360-gpu eval`: poses, images or a mesh against ground truth, printed
//! (and written) as JSON.

use anyhow::{bail, Context, Result};
use im360::pipeline::eval::{gt_path, score_images, score_mesh, score_model, ImageScores, MeshScores, PoseScores};
use serde::Serialize;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Ground truth: a gt.json, or a capture folder holding one.
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// A COLMAP text model folder (cameras.txt, images.txt) to score against --gt.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Rendered images folder, scored against --reference by file name (PSNR, SSIM).
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// Reference images folder for --images.
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// A mesh (PLY) to score against --gt-mesh.
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// The COLMAP model whose frame --mesh is in (for example OUT/sfm): the
    /// mesh is first moved into the ground truth's frame by the similarity
    /// that best maps the model's camera centres onto the true ones (needs --gt).
    #[arg(long, value_name = "MODEL")]
    pub align: Option<PathBuf>,
    /// Ground-truth mesh (PLY); defaults to mesh_gt.ply beside --gt.
    #[arg(long)]
    pub gt_mesh: Option<PathBuf>,
    /// Distance threshold for precision/recall/F-score, metres.
    #[arg(long, default_value_t = 0.05)]
    pub threshold: f32,
    /// Points sampled on each mesh.
    #[arg(long, default_value_t = 200_000)]
    pub samples: usize,
    /// Write the report here as JSON (it is always printed).
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Default, Serialize)]
struct Scores {
    #[serde(skip_serializing_if = "Option::is_none")]
    poses: Option<PoseScores>,
    #[serde(skip_serializing_if = "Option::is_none")]
    images: Option<ImageScores>,
    #[serde(skip_serializing_if = "Option::is_none")]
    geometry: Option<MeshScores>,
}

pub fn run(a: EvalArgs) -> Result<()> {
    let mut s = Scores::default();
    if let Some(model) = &a.model {
        s.poses = Some(score_model(&gt_path(a.gt.as_ref().context("--model needs --gt (a gt.json or its capture folder)")?), model)?);
    }
    if let Some(dir) = &a.images {
        s.images = Some(score_images(dir, a.reference.as_ref().context("--images needs --reference (the ground-truth images folder)")?)?);
    }
    if let Some(mesh) = &a.mesh {
        let gt_mesh = match (&a.gt_mesh, &a.gt) {
            (Some(p), _) => p.clone(),
            (None, Some(g)) => gt_path(g).with_file_name("mesh_gt.ply"),
            _ => bail!("--mesh needs --gt-mesh (or --gt beside a mesh_gt.ply)"),
        };
        let align = match &a.align {
            Some(dir) => Some((dir.as_path(), gt_path(a.gt.as_ref().context("--align needs --gt (a gt.json or its capture folder)")?))),
            None => None,
        };
        s.geometry = Some(score_mesh(mesh, &gt_mesh, align, a.samples, a.threshold)?);
    }
    if s.poses.is_none() && s.images.is_none() && s.geometry.is_none() {
        bail!("nothing to evaluate: give --model with --gt, --images with --reference, or --mesh");
    }
    let text = serde_json::to_string_pretty(&s)?;
    if let Some(p) = &a.json {
        im360::io::write_atomic(p, text.as_bytes())?;
    }
    println!("{text}");
    Ok(())
}
