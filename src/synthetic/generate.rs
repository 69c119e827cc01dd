//! `im360-gpu scene`: a capture folder with exact ground truth.
//!
//! `images/` and `test/` (PNG panoramas), `depth/` (EXR, distance along each
//! ray, 0 = nothing hit) and `normals/` (EXR, world-space normals) for both,
//! `gt.json`, `pairs.txt`, `mesh_gt.ply` and `scene.json`.

use super::cameras::{self, View};
use super::layout::{self, Layout};
use super::spec::SceneSpec;
use super::trace::{self, GpuScene, Render, SceneData};
use crate::export::{exr, ply};
use crate::gpu::GpuContext;
use crate::io;
use crate::scene::bvh::Bvh;
use crate::scene::capture::gt::{GroundTruth, GtImage};
use anyhow::Result;
use std::path::Path;
use std::time::Instant;

pub struct Scene {
    pub spec: SceneSpec,
    pub layout: Layout,
    pub bvh: Bvh,
    pub views: Vec<View>,
}

impl Scene {
    pub fn build(spec: SceneSpec) -> Result<Self> {
        let layout = layout::build(&spec)?;
        let bvh = Bvh::build(&layout.tris);
        let views = cameras::place(&spec, &layout, &bvh)?;
        Ok(Self { spec, layout, bvh, views })
    }

    /// Keep only the views named in `names` (file names, with or without
    /// `.png`), for renders of a few views of a large scene: its layout,
    /// lighting and the kept views' poses are those of the whole scene.
    pub fn retain_views(&mut self, names: &[String]) -> Result<()> {
        let stem = |n: &str| n.trim_end_matches(".png").to_string();
        let wanted: Vec<String> = names.iter().map(|n| stem(n.trim())).collect();
        if let Some(missing) = wanted.iter().find(|w| !self.views.iter().any(|v| stem(&v.name) == **w)) {
            let known: Vec<String> = self.views.iter().take(6).map(|v| stem(&v.name)).collect();
            anyhow::bail!(
                "--views: scene {} has no view {missing:?} (it has {} views: {}, ...)",
                self.spec.name,
                self.views.len(),
                known.join(", ")
            );
        }
        self.views.retain(|v| wanted.contains(&stem(&v.name)));
        Ok(())
    }

    pub fn data(&self) -> SceneData<'_> {
        SceneData { bvh: &self.bvh, materials: &self.layout.materials, lights: &self.layout.lights }
    }
}

pub struct Summary {
    pub images: usize,
    pub test: usize,
    pub seconds: f64,
    pub seconds_per_image: f64,
}

/// `scene.json`: what was generated, and how long it took.
#[derive(serde::Serialize)]
struct SceneInfo<'a> {
    name: &'a str,
    seed: u64,
    width: u32,
    height: u32,
    supersample: u32,
    world: &'a str,
    ceiling_height: f32,
    floor_area_m2: f32,
    views_per_m2: f32,
    views_per_m2_requested: f32,
    images: usize,
    test_images: usize,
    pairs: usize,
    triangles: usize,
    lights: usize,
    rooms: Vec<RoomInfo>,
    doors: Vec<DoorInfo>,
    renderer: &'a str,
    render_seconds_per_image: f64,
    seconds_total: f64,
    spec: &'a SceneSpec,
}

#[derive(serde::Serialize)]
struct RoomInfo {
    name: String,
    min: [f32; 2],
    max: [f32; 2],
    area_m2: f32,
    images: Vec<String>,
    test: Vec<String>,
}

#[derive(serde::Serialize)]
struct DoorInfo {
    a: String,
    b: String,
    center: [f32; 3],
    width: f32,
    height: f32,
}

/// Renders with the GPU tracer, or with the CPU reference when `ctx` is `None`.
pub fn generate(ctx: Option<&GpuContext>, scene: &Scene, out: &Path, mut progress: impl FnMut(usize, usize)) -> Result<Summary> {
    let spec = &scene.spec;
    for d in ["images", "test", "depth", "normals"] {
        io::create_dir(&out.join(d))?;
    }
    let start = Instant::now();
    let gpu = ctx.map(|c| GpuScene::upload(c, &scene.data())).transpose()?;
    let (w, h) = (spec.width, spec.height());
    let mut render_seconds = 0.0;
    for (k, v) in scene.views.iter().enumerate() {
        progress(k, scene.views.len());
        let pose = v.pose();
        let t = Instant::now();
        let r: Render = match (&gpu, ctx) {
            (Some(g), Some(c)) => g.render(c, &pose, w, spec.supersample)?,
            _ => trace::cpu(&scene.data(), &pose, w, spec.supersample)?,
        };
        render_seconds += t.elapsed().as_secs_f64();
        let stem = v.name.trim_end_matches(".png");
        let dir = if v.test { "test" } else { "images" };
        io::save_png(&out.join(dir).join(&v.name), &r.color.to_rgba8())?;
        exr::write_depth(&out.join("depth").join(format!("{stem}.exr")), w, h, &r.depth)?;
        exr::write_vectors(&out.join("normals").join(format!("{stem}.exr")), w, h, &r.normal)?;
    }
    progress(scene.views.len(), scene.views.len());

    let lay = &scene.layout;
    let room_name = |v: &View| Some(lay.rooms[v.room].name.clone());
    let gt = GroundTruth {
        images: scene.views.iter().filter(|v| !v.test).map(|v| GtImage::new(&v.name, &v.pose(), room_name(v))).collect(),
        test: scene.views.iter().filter(|v| v.test).map(|v| GtImage::new(&v.name, &v.pose(), room_name(v))).collect(),
    };
    gt.save(&out.join("gt.json"))?;
    let pairs = cameras::pairs(lay, &scene.views);
    let text: String = pairs.iter().map(|(a, b)| format!("{} {}\n", scene.views[*a].name, scene.views[*b].name)).collect();
    io::write_atomic(&out.join("pairs.txt"), text.as_bytes())?;
    let mesh = crate::scene::Mesh::from_triangles(lay.tris.iter().map(|t| t.v));
    ply::write(&out.join("mesh_gt.ply"), &mesh)?;

    let n_train = gt.images.len();
    let area = spec.floor_area();
    let rooms: Vec<RoomInfo> = lay
        .rooms
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let views = |test: bool| scene.views.iter().filter(|v| v.room == i && v.test == test).map(|v| v.name.clone()).collect();
            RoomInfo {
                name: r.name.clone(),
                min: [r.min.x, r.min.y],
                max: [r.max.x, r.max.y],
                area_m2: r.area(),
                images: views(false),
                test: views(true),
            }
        })
        .collect();
    let doors: Vec<DoorInfo> = lay
        .doors
        .iter()
        .map(|d| DoorInfo {
            a: lay.rooms[d.a].name.clone(),
            b: lay.rooms[d.b].name.clone(),
            center: d.center.to_array(),
            width: d.width,
            height: d.height,
        })
        .collect();
    let seconds = start.elapsed().as_secs_f64();
    let summary =
        Summary { images: n_train, test: gt.test.len(), seconds, seconds_per_image: render_seconds / scene.views.len().max(1) as f64 };
    let info = SceneInfo {
        name: &spec.name,
        seed: spec.seed,
        width: w,
        height: h,
        supersample: spec.supersample,
        world: "x and z span the floor plan, y points down; floor y = 0, ceiling y = -ceiling_height (metres)",
        ceiling_height: spec.ceiling_height,
        floor_area_m2: area,
        views_per_m2: n_train as f32 / area,
        views_per_m2_requested: spec.views_per_m2,
        images: n_train,
        test_images: gt.test.len(),
        pairs: pairs.len(),
        triangles: lay.tris.len(),
        lights: lay.lights.len(),
        rooms,
        doors,
        renderer: if ctx.is_some() { "gpu" } else { "cpu" },
        render_seconds_per_image: summary.seconds_per_image,
        seconds_total: seconds,
        spec,
    };
    io::write_atomic(&out.join("scene.json"), serde_json::to_string_pretty(&info)?.as_bytes())?;
    Ok(summary)
}
