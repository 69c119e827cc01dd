//! `im360-gpu`: the command-line front end. Each subcommand lives in `cli/`.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

mod cli;

#[derive(Parser)]
#[command(name = "im360-gpu", version, about = "GPU-first indoor mapping from sparse 360-degree panoramas")]
struct Args {
    /// Override kernels by file name from DIR (DIR/erp_to_cubemap.wgsl, DIR/common/erp.wgsl, ...).
    #[arg(long, global = true, env = "IM360_WGSL_DIR", value_name = "DIR")]
    wgsl_dir: Option<PathBuf>,

    /// More logging (-v debug, -vv trace). RUST_LOG, when set, takes precedence.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,

    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The whole pipeline into one folder: sfm, geometry (with its priors),
    /// texture; a stage whose outputs exist is skipped (--force redoes it).
    Run(cli::stages::RunArgs),
    /// Adapter, driver, limits and features.
    Info(cli::info::InfoArgs),
    /// Write the six cube faces of an ERP panorama.
    Cubemap(cli::cubemap::CubemapArgs),
    /// Benchmark every kernel against its CPU reference.
    Bench(cli::bench::BenchArgs),
    /// Generate a synthetic indoor capture with exact ground truth.
    Scene(cli::stages::SceneArgs),
    /// Score poses, images or a mesh against ground truth.
    Eval(cli::eval::EvalArgs),
    /// Features, matches and tracks for a capture's pairs.
    Match(cli::stages::MatchArgs),
    /// Matching, then incremental mapping: a COLMAP model in OUT/sfm.
    Sfm(cli::stages::SfmArgs),
    /// Depth and normal priors by multi-view stereo on the posed panoramas: OUT/priors.
    Priors(cli::stages::PriorsArgs),
    /// Train the neural SDF on the posed panoramas, then marching cubes: OUT/geometry/mesh.ply.
    Geometry(cli::stages::GeometryArgs),
    /// Texture the mesh from the posed panoramas (TexRecon-style, then diffuse + specular optimisation): OUT/texture/mesh.glb (and .obj).
    Texture(cli::stages::TextureArgs),
    /// Render the textured model of OUT/texture from a pose, as a panorama or a pinhole view.
    Render(cli::stages::RenderArgs),
}

impl Command {
    /// The folder the command writes into, which a failure leaves as it found it.
    fn output(&self) -> Option<PathBuf> {
        match self {
            Command::Run(a) => Some(a.output.clone()),
            Command::Cubemap(a) => Some(a.output.clone()),
            Command::Scene(a) => Some(a.output.clone()),
            Command::Match(a) => Some(a.output.clone()),
            Command::Sfm(a) => Some(a.output.clone()),
            Command::Priors(a) => Some(a.posed.out.clone()),
            Command::Geometry(a) => Some(a.posed.out.clone()),
            Command::Texture(a) => Some(a.posed.out.clone()),
            // It makes no folder, and a failed write takes its own temporary file back.
            Command::Info(_) | Command::Bench(_) | Command::Eval(_) | Command::Render(_) => None,
        }
    }
}

fn init_logging(verbose: u8) {
    let default = match verbose {
        0 => "warn,im360=info,im360_gpu=info",
        1 => "warn,im360=debug,im360_gpu=debug",
        _ => "info,im360=trace,im360_gpu=trace",
    };
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or(default)).format_timestamp(None).format_target(false).init();
}

fn main() -> ExitCode {
    // Mesa's Vulkan loader probes Wayland and prints an alarming
    // "XDG_RUNTIME_DIR is invalid" on headless machines; compute needs no
    // display, so give it a private directory. Done before any thread starts.
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        let dir = std::env::temp_dir().join("im360-xdg-runtime");
        if std::fs::create_dir_all(&dir).is_ok() {
            std::env::set_var("XDG_RUNTIME_DIR", &dir);
        }
    }
    // A file size limit (`ulimit -f`) makes a write fail with EFBIG, which
    // names the file, rather than kill the process mid-write.
    #[cfg(unix)]
    // SAFETY: setting a signal's disposition to ignore, before any thread starts.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    let args = Args::parse();
    init_logging(args.verbose);
    let g = cli::Globals { gpu: im360::gpu::GpuOptions { wgsl_dir: args.wgsl_dir }, interrupt: Default::default() };
    cli::interrupt::install(g.interrupt.clone());
    let gpu = &g.gpu;
    let output = args.command.output();
    if let Some(o) = &output {
        im360::io::sweep_stale_temporaries(o);
    }
    let tidy = output.map(|o| im360::io::Tidy::snapshot(&o));
    let result = match args.command {
        Command::Run(a) => cli::stages::run_all(&g, a),
        Command::Info(a) => cli::info::run(gpu, a),
        Command::Cubemap(a) => cli::cubemap::run(gpu, a),
        Command::Bench(a) => cli::bench::run(gpu, a),
        Command::Scene(a) => cli::stages::run_scene(&g, a),
        Command::Eval(a) => cli::eval::run(a),
        Command::Match(a) => cli::stages::run_match(&g, a),
        Command::Sfm(a) => cli::stages::run_sfm(&g, a),
        Command::Priors(a) => cli::stages::run_priors(&g, a),
        Command::Geometry(a) => cli::stages::run_geometry(&g, a),
        Command::Texture(a) => cli::stages::run_texture(&g, a),
        Command::Render(a) => cli::stages::run_render(&g, a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if let Some(t) = tidy {
                t.undo();
            }
            // One line: the context chain joined, as `error: file: what: why`.
            eprintln!("error: {e:#}");
            if e.chain().any(|c| c.is::<im360::pipeline::interrupt::Interrupted>()) {
                return ExitCode::from(im360::pipeline::interrupt::EXIT_INTERRUPTED as u8);
            }
            ExitCode::FAILURE
        }
    }
}
