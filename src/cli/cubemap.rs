use anyhow::{bail, Result};
use im360::gpu::{GpuContext, GpuOptions};
use im360::resample::{erp_to_cubemap, split_faces};
use im360::scene::camera::CUBE_FACES;
use im360::scene::capture;
use im360::{io, synthetic};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct CubemapArgs {
    /// An ERP panorama (JPEG or PNG, 2:1).
    input: Option<PathBuf>,
    /// Use a built-in procedural room panorama instead of a file.
    #[arg(long, conflicts_with = "input")]
    demo: bool,
    /// Output directory.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Face size in pixels [default: width / 4].
    #[arg(long)]
    size: Option<u32>,
    /// A mask image (0 = ignore) of the panorama's size; masked faces get alpha.
    #[arg(long)]
    mask: Option<PathBuf>,
    /// Use the CPU reference instead of the GPU.
    #[arg(long)]
    cpu: bool,
}

pub fn run(gpu: &GpuOptions, a: CubemapArgs) -> Result<()> {
    let (mut erp, stem) = match (&a.input, a.demo) {
        (Some(p), _) => (capture::load_erp(p)?, p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or("pano".into())),
        (None, true) => (synthetic::demo_room_erp(1024), "demo".to_string()),
        (None, false) => bail!("give an ERP image (im360-gpu cubemap IN.jpg -o DIR), or --demo for the built-in one"),
    };
    if let Some(m) = &a.mask {
        capture::apply_mask(&mut erp, m)?;
    }
    let size = a.size.unwrap_or_else(|| erp_to_cubemap::default_face_size(erp.width));
    if size == 0 || size > 16384 {
        bail!("--size {size}: the face size must be between 1 and 16384 pixels");
    }
    // The six faces, stacked, and each face's PNG as it is written.
    im360::memory::check_host(&format!("--size {size}"), Some(6 * size as u64 * size as u64 * 12), "give a smaller face")?;
    io::create_dir(&a.output)?;
    if a.demo {
        io::save_png(&a.output.join("demo.png"), &erp.to_rgba8())?;
    }
    let masked = a.mask.is_some();
    let stacked = if a.cpu {
        erp_to_cubemap::cpu(&erp, size, masked)?
    } else {
        let ctx = GpuContext::new(gpu)?;
        erp_to_cubemap::gpu(&ctx, &erp, size, masked)?
    };
    for (face, img) in CUBE_FACES.iter().zip(split_faces(&stacked)) {
        let path = a.output.join(format!("{stem}_{}.png", face.name()));
        io::save_png(&path, &img.to_rgba8())?;
    }
    println!("wrote 6 faces of {size}x{size} to {}/{stem}_{{posx,negx,posy,negy,posz,negz}}.png", a.output.display());
    Ok(())
}
