//! The texture optimisation (IM360 section 3.3): from the TexRecon-style
//! initial texture, the diffuse texture K_d, the specular feature texture
//! K_s and the specular network are fitted to the training views through
//! the differentiable rasteriser, with `0.8 L1 + 0.2 (1 - SSIM)` and Adam,
//! every step on the GPU.
//!
//! The training views are the panoramas' cube faces at `size x size`
//! (IM360 renders at 512x512), each rasterised once: the mesh and the poses
//! do not move, so a view's fragments are fixed and only the lookups,
//! the network and the loss run per iteration. One view per iteration, in
//! an order shuffled each epoch from the seed.
//!
//! The views' fragments and targets stay on the GPU up to a memory budget
//! (`OptimiseOptions::view_budget`). Past it, a view that was dropped is
//! rasterised again when the schedule comes to it: the same bits as
//! before, so the result does not depend on the budget, only the time does.

use super::bake::BakeView;
use super::lod;
use super::mesh_refine::{MeshMotion, MeshRefine, MeshState};
use super::mip::{self, MipChain};
use super::photo::{self, GpuPhotoLoss, LossWeights};
use super::pose_grad::{self, GpuViewInputs, PoseCorrections, StepLimits, SumOptions};
use super::raster::{Fragment, GpuMesh, Lens};
use super::sample::{self, Mip, Texture};
use super::specular::{self, FEATURES, INPUTS};
use crate::gpu::{self, GpuBuffer, GpuContext, Profiler, Scatter, ScatterTarget};
use crate::nn::adam::{self, AdamOptions, GpuAdam};
use crate::nn::mlp::{self, GpuBatch, MlpConfig};
use crate::raster::{pack_rgba8, unpack_rgba8, PixelFormat, Raster};
use crate::scene::camera::cube::{CubeFace, CUBE_FACES};
use crate::scene::camera::Pose;
use crate::scene::Mesh;
use anyhow::{bail, Result};
use glam::DMat3;
use rand::seq::SliceRandom;
use rand::SeedableRng;

/// Mip levels of the fitted textures unless told otherwise.
pub const DEFAULT_MIP_LEVELS: u32 = 4;

#[derive(Clone, Debug, PartialEq)]
pub struct OptimiseOptions {
    /// Adam steps; each takes the gradients of `batch` views.
    pub iterations: usize,
    /// Training views per iteration, their gradients summed before one
    /// Adam step: the steps over the whole atlas (Adam and the mip chain)
    /// cost as much as a 256 x 256 view's passes on lavapipe, so a batch
    /// shares them out.
    pub batch: usize,
    /// Side of the square training views (cube faces), pixels; with
    /// `erp_views`, the bands hold about as many pixels as such a face.
    pub size: u32,
    /// Train on the panoramas themselves, in bands of rows (`Lens::ErpRows`),
    /// rather than on cube faces resampled from them: the targets are the
    /// captured pixels, with no bilinear resampling to blur them.
    pub erp_views: bool,
    /// Adam's step for the textures at the start; it decays exponentially
    /// to `lr * lr_final` at the last iteration.
    pub lr: f32,
    pub lr_final: f32,
    /// Adam's step for the specular network, on the same schedule.
    pub mlp_lr: f32,
    /// K_s and the network; `false` fits K_d alone (IM360's diffuse-only
    /// ablation).
    pub specular: bool,
    pub weights: LossWeights,
    pub hidden: usize,
    pub hidden_layers: usize,
    pub seed: u64,
    /// Iterations between loss readbacks (each one waits for the GPU).
    pub log_every: usize,
    /// The network's weight gradient sums every `network_stride`-th pixel
    /// of a view (times the stride): a 512 x 512 view's 262k pixels fix 1.4k
    /// weights many times over, and the sum was two thirds of an iteration.
    /// 7 is coprime with the power-of-two widths, so the samples run
    /// diagonally rather than down columns.
    pub network_stride: u32,
    /// Mip levels of K_d and K_s: 1 looks them up bilinearly, more
    /// trilinearly at each pixel's level of detail (`lod.rs`), the
    /// gradients folded back to level 0 by the mip adjoint.
    pub mip_levels: u32,
    /// Bytes of GPU memory the training views' fragments, targets and
    /// levels of detail may take together (`u64::MAX`: no limit).
    pub view_budget: u64,
}

/// The training views' memory unless told otherwise: 2 GiB, 341 cube
/// faces of 512 x 512 with their levels of detail (56 panoramas), or 1,365
/// of 256 x 256 (227).
pub const DEFAULT_VIEW_BUDGET: u64 = 2 << 30;

impl Default for OptimiseOptions {
    fn default() -> Self {
        Self {
            iterations: 7000,
            batch: 1,
            size: 512,
            erp_views: false,
            lr: 5e-3,
            lr_final: 0.1,
            mlp_lr: 5e-3,
            specular: true,
            weights: LossWeights::default(),
            hidden: 32,
            hidden_layers: 2,
            seed: 0,
            log_every: 50,
            network_stride: 7,
            mip_levels: DEFAULT_MIP_LEVELS,
            view_budget: DEFAULT_VIEW_BUDGET,
        }
    }
}

impl OptimiseOptions {
    pub fn check(&self) -> Result<()> {
        if self.size == 0 {
            bail!("texture optimisation: training views of 0x0 pixels");
        }
        if self.batch == 0 {
            bail!("texture optimisation: a batch of 0 views (--batch must be at least 1)");
        }
        for (name, v) in [("lr", self.lr), ("lr-final", self.lr_final), ("mlp-lr", self.mlp_lr)] {
            if !(v.is_finite() && v > 0.0) {
                bail!("texture optimisation: --{name} must be positive, got {v}");
            }
        }
        let w = self.weights;
        if !(w.l1.is_finite() && w.ssim.is_finite() && w.l1 >= 0.0 && w.ssim >= 0.0 && w.l1 + w.ssim > 0.0) {
            bail!("texture optimisation: loss weights L1 {} and SSIM {} must be zero or positive, not both zero", w.l1, w.ssim);
        }
        if self.mip_levels == 0 {
            bail!("texture optimisation: --mip-levels must be at least 1 (1: bilinear lookups)");
        }
        if self.network_stride == 0 {
            bail!("texture optimisation: a network stride of 0 samples no pixel");
        }
        if self.hidden == 0 || self.hidden_layers == 0 {
            bail!("texture optimisation: the specular network needs at least one hidden layer of one unit");
        }
        specular::network(self.hidden, self.hidden_layers).check()
    }

    /// The step's multiplier at iteration `t` of `iterations`.
    fn decay(&self, t: usize) -> f32 {
        let f = t as f64 / self.iterations.max(1) as f64;
        (self.lr_final as f64).powf(f) as f32
    }
}

/// The fitted appearance: diffuse + f_s(K_s, v).
#[derive(Clone, Debug)]
pub struct Appearance {
    pub diffuse: Texture,
    /// `None` for a diffuse-only model.
    pub specular: Option<(Texture, MlpConfig, Vec<f32>)>,
    /// Mip levels the textures are looked up across (1: bilinear), as they
    /// were fitted.
    pub mip_levels: u32,
}

/// One training view: a cube face of a panorama, or a band of its rows,
/// rasterised once.
struct TrainView {
    pose: Pose,
    lens: Lens,
    frags: GpuBuffer,
    target: GpuBuffer,
    /// Level of detail per pixel, with more than one mip level.
    lod: Option<GpuBuffer>,
    count: usize,
    /// The median distance to what the view sees.
    depth: f32,
}

/// The loss along the way: (iteration, that iteration's view loss).
pub type LossHistory = Vec<(usize, f64)>;

fn rgba8_words(r: Raster) -> Vec<u32> {
    match r.format {
        PixelFormat::Rgba8 => r.words,
        _ => Raster::from_rgba8(&r.to_rgba8()).words,
    }
}

/// Training pixels whose level of detail falls in [k, k + 1), per k (the
/// last bin holds the rest): how much of the chain the training views use.
pub type LodHistogram = Vec<usize>;

/// Rows per band of a `width x height` panorama for bands of about
/// `size * size` pixels: the largest divisor of the height that fits, so
/// that every band has one size.
pub fn band_rows(width: u32, height: u32, size: u32) -> u32 {
    let want = ((size as u64 * size as u64) / width.max(1) as u64).clamp(1, height.max(1) as u64) as u32;
    (1..=want).rev().find(|r| height.is_multiple_of(*r)).unwrap_or(1)
}

/// The training views' lenses, all of one size: each panorama's six cube
/// faces (as rotations of its pose), or its bands of rows.
fn view_lenses(views: &[BakeView], o: &OptimiseOptions) -> Result<Vec<(Pose, Lens, Option<DMat3>)>> {
    let mut out = Vec::new();
    if !o.erp_views {
        let lens = Lens::Pinhole(CubeFace::pinhole(o.size));
        for v in views {
            for face in CUBE_FACES {
                let rf = face.rotation();
                out.push((Pose::new(rf * v.pose.rotation, rf * v.pose.translation), lens, Some(rf.transpose())));
            }
        }
        return Ok(out);
    }
    let Some(first) = views.first() else { return Ok(out) };
    let (w, h) = (first.image.width, first.image.height);
    if let Some(v) = views.iter().find(|v| (v.image.width, v.image.height) != (w, h)) {
        bail!("texture optimisation on the panoramas: they must share one size, not {w}x{h} and {}x{}", v.image.width, v.image.height);
    }
    let rows = band_rows(w, h, o.size);
    for v in views {
        for first in (0..h).step_by(rows as usize) {
            out.push((v.pose, Lens::ErpRows { width: w, first, rows }, None));
        }
    }
    Ok(out)
}

/// Where a training view comes from: enough to make it again, exactly.
#[derive(Clone, Copy)]
struct ViewSource {
    pose: Pose,
    lens: Lens,
    /// The cube face's rotation into its panorama (`None` for a band).
    pano_from_cam: Option<DMat3>,
    image: usize,
    /// The median distance to what it saw when first made.
    depth: f32,
}

/// How the training views fitted their memory budget.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ViewMemory {
    /// Training views that see the mesh.
    pub views: usize,
    /// Bytes of one view on the GPU.
    pub bytes_per_view: u64,
    /// Views the budget holds at once (at most `views`).
    pub capacity: usize,
    /// Views rasterised again after the budget had dropped them.
    pub remade: usize,
}

/// The training views on the GPU, at most `capacity` at a time, in the
/// order of the schedule: each epoch's views shuffled from the seed.
struct TrainViews<'a> {
    ctx: &'a GpuContext,
    mesh: &'a GpuMesh,
    /// The mesh as refined, once it has moved (`mesh` until then).
    moved: Option<GpuMesh>,
    /// Resident views made on the mesh before it last moved: each is made
    /// again when the schedule comes to it.
    stale: Vec<bool>,
    images: &'a [BakeView<'a>],
    footprints: Option<&'a [[f32; 4]]>,
    sources: Vec<ViewSource>,
    resident: Vec<Option<TrainView>>,
    capacity: usize,
    remade: usize,
    bytes_per_view: u64,
    rng: rand_pcg::Pcg64,
    /// The views to come, in order, at least to the end of this epoch.
    upcoming: std::collections::VecDeque<usize>,
}

/// A view rasterised, its target resampled and its level of detail found
/// (`None` when no pixel of it counts); its pixels' levels go into `hist`.
fn make_view(
    ctx: &GpuContext,
    mesh: &GpuMesh,
    v: &BakeView,
    src: &ViewSource,
    footprints: Option<&[[f32; 4]]>,
    hist: Option<&mut LodHistogram>,
) -> Result<Option<TrainView>> {
    let target = match (src.pano_from_cam, src.lens) {
        (Some(r), Lens::Pinhole(pin)) => rgba8_words(crate::resample::erp_to_perspective::gpu(ctx, v.image, &pin, r, v.masked)?),
        (_, Lens::ErpRows { width, first, rows }) => {
            let band = (first * width) as usize..((first + rows) * width) as usize;
            match v.image.format {
                PixelFormat::Rgba8 => v.image.words[band].to_vec(),
                _ => rgba8_words(v.image.clone())[band].to_vec(),
            }
        }
        _ => unreachable!("view_lenses makes cube faces and bands only"),
    };
    let frags = mesh.rasterize(ctx, &src.pose, &src.lens)?.frags;
    let count = photo::count(&frags, &target);
    if count == 0 {
        return Ok(None);
    }
    let mut t: Vec<f32> = frags.iter().filter(|f| f.hit()).map(|f| f.t).collect();
    let half = t.len() / 2;
    let depth = *t.select_nth_unstable_by(half, f32::total_cmp).1;
    let lod = match footprints {
        Some(fp) => {
            let l = lod::gpu(ctx, &frags, fp, &src.pose, &src.lens)?;
            if let Some(hist) = hist {
                let top = hist.len() - 1;
                for (_, &v) in frags.iter().zip(&l).filter(|(f, _)| f.hit()) {
                    hist[(v.max(0.0) as usize).min(top)] += 1;
                }
            }
            Some(gpu::buffer::upload_array(ctx, "train lod", &l)?)
        }
        None => None,
    };
    Ok(Some(TrainView {
        pose: src.pose,
        lens: src.lens,
        frags: gpu::buffer::upload_array(ctx, "train fragments", &frags)?,
        target: gpu::buffer::upload_array(ctx, "train target", &target)?,
        lod,
        count,
        depth,
    }))
}

impl<'a> TrainViews<'a> {
    /// Every view made once (for the level-of-detail histogram and to drop
    /// those that see nothing); the first ones that fit the budget stay.
    fn new(
        ctx: &'a GpuContext,
        mesh: &'a GpuMesh,
        footprints: Option<&'a [[f32; 4]]>,
        levels: u32,
        images: &'a [BakeView<'a>],
        o: &OptimiseOptions,
    ) -> Result<(Self, LodHistogram)> {
        let mut hist = vec![0usize; levels as usize];
        let lenses = view_lenses(images, o)?;
        let per_image = lenses.len() / images.len().max(1);
        let (w, h) = lenses.first().map_or((0, 0), |(_, l, _)| l.size());
        let per_pixel = (std::mem::size_of::<Fragment>() + 4 + if footprints.is_some() { 4 } else { 0 }) as u64;
        let bytes_per_view = (w as u64 * h as u64 * per_pixel).max(1);
        let capacity = usize::try_from(o.view_budget / bytes_per_view).unwrap_or(usize::MAX);
        let mut set = Self {
            ctx,
            mesh,
            moved: None,
            stale: Vec::new(),
            images,
            footprints,
            sources: Vec::new(),
            resident: Vec::new(),
            capacity,
            remade: 0,
            bytes_per_view,
            rng: rand_pcg::Pcg64::seed_from_u64(o.seed),
            upcoming: Default::default(),
        };
        for (k, (pose, lens, pano_from_cam)) in lenses.into_iter().enumerate() {
            let mut src = ViewSource { pose, lens, pano_from_cam, image: k / per_image, depth: 0.0 };
            let Some(view) = make_view(ctx, mesh, &images[src.image], &src, footprints, Some(&mut hist))? else { continue };
            src.depth = view.depth;
            let keep = set.sources.len() < capacity;
            set.sources.push(src);
            set.resident.push(keep.then_some(view));
        }
        if capacity < o.batch.min(set.len()) {
            let mb = |b: u64| b as f64 / (1u64 << 20) as f64;
            bail!(
                "texture optimisation: a view budget of {:.1} MB holds {capacity} training views of {w}x{h} ({:.2} MB each), fewer than a batch of {} (raise --view-budget-mb)",
                mb(o.view_budget),
                mb(bytes_per_view),
                o.batch
            );
        }
        Ok((set, if footprints.is_some() { hist } else { Vec::new() }))
    }

    fn len(&self) -> usize {
        self.sources.len()
    }

    fn memory(&self) -> ViewMemory {
        ViewMemory { views: self.len(), bytes_per_view: self.bytes_per_view, capacity: self.capacity.min(self.len()), remade: self.remade }
    }

    /// Queue the next epoch: the views shuffled, taken from the back.
    fn queue_epoch(&mut self) {
        let mut order: Vec<usize> = (0..self.len()).collect();
        order.shuffle(&mut self.rng);
        self.upcoming.extend(order.into_iter().rev());
    }

    /// The next `n` views of the schedule, made resident.
    fn next(&mut self, n: usize) -> Result<Vec<usize>> {
        while self.upcoming.len() < n {
            self.queue_epoch();
        }
        let picked: Vec<usize> = self.upcoming.drain(..n).collect();
        if picked.iter().any(|&i| self.resident[i].is_none()) {
            self.refill(&picked)?;
        }
        for &i in &picked {
            if self.stale.get(i) == Some(&true) {
                self.remake(i)?;
            }
        }
        Ok(picked)
    }

    /// Keep the views that the schedule comes to first, from `picked` on,
    /// as many as the budget holds; drop the rest. A view is made again at
    /// most once each time the schedule comes to it (an epoch shows each
    /// view once). The first refill also drops the views made first that
    /// the schedule does not come to soon: the views that see the mesh, and
    /// so the epochs, are known only once every view has been made.
    fn refill(&mut self, picked: &[usize]) -> Result<()> {
        let capacity = self.capacity.min(self.len());
        let mut wanted = vec![false; self.len()];
        let mut count = 0;
        let mut at = 0;
        for k in 0.. {
            if count == capacity {
                break;
            }
            let i = match picked.get(k) {
                Some(&i) => i,
                None => {
                    if at == self.upcoming.len() {
                        self.queue_epoch();
                    }
                    at += 1;
                    self.upcoming[at - 1]
                }
            };
            if !wanted[i] {
                wanted[i] = true;
                count += 1;
            }
        }
        for (slot, _) in self.resident.iter_mut().zip(&wanted).filter(|(_, &w)| !w) {
            *slot = None;
        }
        let _remake = crate::timing::span("texture.view_remake");
        for (i, &w) in wanted.iter().enumerate() {
            if w && self.resident[i].is_none() {
                let src = self.sources[i];
                let mesh = self.moved.as_ref().unwrap_or(self.mesh);
                let Some(view) = make_view(self.ctx, mesh, &self.images[src.image], &src, self.footprints, None)? else {
                    bail!("texture optimisation: panorama {}'s view {i} sees the mesh no more since its pose moved", src.image)
                };
                self.resident[i] = Some(view);
                if let Some(st) = self.stale.get_mut(i) {
                    *st = false;
                }
                self.remade += 1;
            }
        }
        Ok(())
    }

    fn get(&self, i: usize) -> &TrainView {
        self.resident[i].as_ref().expect("made resident by next")
    }

    /// Every view made again on `mesh` when the schedule comes to it.
    fn remesh(&mut self, mesh: GpuMesh) {
        self.moved = Some(mesh);
        self.stale = vec![true; self.len()];
    }

    /// View `i` made again on the mesh as it is now.
    fn remake(&mut self, i: usize) -> Result<()> {
        let _remake = crate::timing::span("texture.view_remake");
        let src = self.sources[i];
        let mesh = self.moved.as_ref().unwrap_or(self.mesh);
        let Some(view) = make_view(self.ctx, mesh, &self.images[src.image], &src, self.footprints, None)? else {
            bail!("texture optimisation: panorama {}'s view {i} sees the mesh no more since it moved", src.image)
        };
        self.resident[i] = Some(view);
        self.stale[i] = false;
        self.remade += 1;
        Ok(())
    }

    /// The views from the panoramas at `panos` (in the images' order),
    /// each made again when the schedule comes to it.
    fn repose(&mut self, panos: &[Pose]) {
        for (s, slot) in self.sources.iter_mut().zip(&mut self.resident) {
            let p = panos[s.image];
            s.pose = match s.pano_from_cam {
                Some(r) => Pose::new(r.transpose() * p.rotation, r.transpose() * p.translation),
                None => p,
            };
            *slot = None;
        }
    }
}

/// Pose refinement by the texture's loss (`pose_grad`): every `every`
/// iterations (0: an epoch's worth of views), each panorama takes a damped
/// Gauss-Newton step on what its views gathered since its last one, up to
/// `until` of the iterations; the texture then keeps fitting the poses as
/// they ended.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PoseRefine {
    pub until: f32,
    pub every: usize,
    /// Added to each pixel's level of detail in the first step's gradient,
    /// falling to zero by the last: a blurred texture's gradient reaches
    /// farther (coarse to fine).
    pub coarse: f32,
    /// Residuals under this count as this in the L1 term's weights.
    pub floor: f32,
    /// Largest turn of one step, radians; the largest shift moves the
    /// panorama's median surface point as far.
    pub max_turn: f64,
}

impl Default for PoseRefine {
    fn default() -> Self {
        Self { until: 0.6, every: 0, coarse: 2.0, floor: 0.02, max_turn: 0.2f64.to_radians() }
    }
}

/// The refinement's state: the panoramas' poses as given, their
/// corrections, and the sums gathered on the GPU (`pose_grad::SUMS` a
/// panorama).
struct PoseState {
    o: PoseRefine,
    base: Vec<Pose>,
    corrections: PoseCorrections,
    face_verts: GpuBuffer,
    partials: GpuBuffer,
    accum: GpuBuffer,
    /// Iterations between steps, and the last iteration that gathers.
    every: usize,
    last: usize,
    /// Each panorama's median distance to what it sees.
    depth: Vec<f64>,
    steps: usize,
}

impl PoseState {
    fn gathers(&self, t: usize) -> bool {
        t <= self.last
    }

    fn steps_at(&self, t: usize) -> bool {
        t <= self.last && ((t + 1).is_multiple_of(self.every) || t == self.last)
    }

    /// The level-of-detail bias at iteration `t`.
    fn bias(&self, t: usize) -> f32 {
        self.o.coarse * (1.0 - t as f32 / self.last.max(1) as f32).max(0.0)
    }

    fn poses(&self) -> Vec<Pose> {
        self.base.iter().enumerate().map(|(k, p)| self.corrections.refine(k, p)).collect()
    }
}

fn dims(width: u32, height: u32) -> Texture {
    // The encoders read only a texture's dimensions.
    Texture { width, height, channels: 3, data: Vec::new() }
}

/// The optimisation's state on the GPU: the textures, the network, their
/// gradients and Adam moments, the training views and the loss buffers.
pub struct Optimiser<'a> {
    ctx: &'a GpuContext,
    o: OptimiseOptions,
    train: TrainViews<'a>,
    td: Texture,
    chain: MipChain,
    lod_histogram: LodHistogram,
    texels: usize,
    uv: GpuBuffer,
    kd: GpuBuffer,
    ks: GpuBuffer,
    d_kd: ScatterTarget,
    d_ks: ScatterTarget,
    cfg: MlpConfig,
    weights: GpuBuffer,
    batch: GpuBatch,
    kd_px: GpuBuffer,
    loss: GpuPhotoLoss,
    adam_kd: GpuAdam,
    adam_ks: GpuAdam,
    adam_w: GpuAdam,
    poses: Option<PoseState>,
    mesh: Option<MeshState>,
}

impl<'a> Optimiser<'a> {
    /// Everything set up from `init` (RGB, the initial texture) on `mesh`
    /// with `face_uv` and its `footprints` (`lod::face_footprints`, read
    /// with more than one mip level), the training views rasterised.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        ctx: &'a GpuContext,
        mesh: &'a GpuMesh,
        face_uv: &[f32],
        footprints: &'a [[f32; 4]],
        init: &Texture,
        views: &'a [BakeView<'a>],
        o: &OptimiseOptions,
    ) -> Result<Self> {
        o.check()?;
        if init.channels != 3 || init.data.len() != init.width as usize * init.height as usize * 3 {
            bail!("texture optimisation: the initial texture must be RGB, {}x{}", init.width, init.height);
        }
        let chain = MipChain::new(init.width, init.height, 3, o.mip_levels);
        if chain.levels > 1 && footprints.len() * 6 != face_uv.len() {
            bail!("texture optimisation: {} face footprints for {} faces", footprints.len(), face_uv.len() / 6);
        }
        let (train, lod_histogram) = TrainViews::new(ctx, mesh, (chain.levels > 1).then_some(footprints), chain.levels, views, o)?;
        if train.len() == 0 {
            bail!("texture optimisation: no training view sees the mesh (check the poses against the mesh)");
        }
        // Every view has one size (view_lenses).
        let (vw, vh) = train.sources[0].lens.size();
        let n = vw * vh;
        let texels = init.data.len();
        // Level 0 first, the coarser levels after it; Adam steps level 0.
        let values = adam::padded(chain.values().max(texels));
        let zeros = |label: &str| gpu::buffer::storage_zeroed(ctx, label, values as u64 * 4);
        // Fixed point: the same seed gives the same texture, bit for bit.
        let scatter = Scatter::deterministic(ctx);
        let grad = |label: &str| ScatterTarget::new(ctx, label, values as u32, values as u64 * 4, scatter);
        let mut kd = init.data.clone();
        kd.resize(values, 0.0);
        let kd = gpu::buffer::upload_array(ctx, "K_d", &kd)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        mip::encode_build(ctx, &mut enc, &chain, &kd, None)?;
        ctx.submit_checked("K_d mip chain", enc)?;
        let cfg = specular::network(o.hidden, o.hidden_layers);
        let opts = |lr: f32| AdamOptions { lr, beta1: 0.9, beta2: 0.99, eps: 1e-8 };
        Ok(Self {
            ctx,
            train,
            td: dims(init.width, init.height),
            chain,
            lod_histogram,
            texels,
            uv: gpu::buffer::upload_array(ctx, "face uvs", face_uv)?,
            kd,
            ks: zeros("K_s")?,
            d_kd: grad("d K_d")?,
            d_ks: grad("d K_s")?,
            weights: gpu::buffer::upload_array(ctx, "specular network", &adam::pad(&specular::init_weights(&cfg, o.seed)))?,
            batch: GpuBatch::new(ctx, &cfg, n as usize)?,
            kd_px: gpu::buffer::storage_zeroed(ctx, "K_d per pixel", 3 * n as u64 * 4)?,
            loss: GpuPhotoLoss::new(ctx, vw, vh)?,
            adam_kd: GpuAdam::new(ctx, opts(o.lr), texels)?,
            adam_ks: GpuAdam::new(ctx, opts(o.lr), texels)?,
            adam_w: GpuAdam::new(ctx, opts(o.mlp_lr), cfg.param_count())?,
            poses: None,
            mesh: None,
            cfg,
            o: o.clone(),
        })
    }

    pub fn views(&self) -> usize {
        self.train.len()
    }

    /// Refine the panoramas' poses as the texture fits (`PoseRefine`):
    /// `face_verts` is the mesh as `pose_grad::face_vertices` lays it out.
    pub fn refine_poses(&mut self, face_verts: &[f32], p: PoseRefine) -> Result<()> {
        if !(p.until > 0.0 && p.until <= 1.0 && p.coarse >= 0.0 && p.floor > 0.0 && p.max_turn > 0.0) {
            bail!("texture pose refinement: {p:?} is out of range");
        }
        if face_verts.len() != 9 * (self.uv.size() as usize / 24) {
            bail!("texture pose refinement: {} face values for {} faces", face_verts.len(), self.uv.size() / 24);
        }
        let ctx = self.ctx;
        let panos = self.train.images.len();
        let mut depths: Vec<Vec<f32>> = vec![Vec::new(); panos];
        for s in &self.train.sources {
            depths[s.image].push(s.depth);
        }
        let median = |mut d: Vec<f32>| -> f64 {
            let half = d.len() / 2;
            if d.is_empty() {
                0.0
            } else {
                *d.select_nth_unstable_by(half, f32::total_cmp).1 as f64
            }
        };
        let depth = depths.into_iter().map(median).collect();
        let epoch = self.train.len().div_ceil(self.o.batch.max(1));
        let iterations = self.o.iterations;
        let (w, h) = self.train.sources[0].lens.size();
        self.poses = Some(PoseState {
            o: p,
            base: self.train.images.iter().map(|v| v.pose).collect(),
            corrections: PoseCorrections::new(panos),
            face_verts: gpu::buffer::upload_array(ctx, "pose face corners", face_verts)?,
            partials: gpu::buffer::storage_zeroed(ctx, "pose partials", pose_grad::partials_bytes(w * h))?,
            accum: gpu::buffer::storage_zeroed(ctx, "pose sums", (panos * pose_grad::SUMS) as u64 * 4)?,
            every: if p.every == 0 { epoch } else { p.every }.max(1),
            last: ((p.until as f64 * iterations as f64).ceil() as usize).clamp(1, iterations.max(1)) - 1,
            depth,
            steps: 0,
        });
        Ok(())
    }

    /// Refine `mesh` (the one the views were rasterised from) through the
    /// rasteriser as the texture fits (`mesh_refine`).
    pub fn refine_mesh(&mut self, mesh: &Mesh, p: MeshRefine) -> Result<()> {
        if mesh.faces.len() * 24 != self.uv.size() as usize {
            bail!("texture mesh refinement: {} faces for {} face uvs", mesh.faces.len(), self.uv.size() / 24);
        }
        let (w, h) = self.train.sources[0].lens.size();
        self.mesh = Some(MeshState::new(self.ctx, mesh, p, self.o.iterations, w * h)?);
        Ok(())
    }

    /// The mesh as refined so far and how it moved (`None` without refinement).
    pub fn refined_mesh(&self) -> Option<(Mesh, MeshMotion)> {
        self.mesh.as_ref().map(|m| (m.mesh(), m.motion()))
    }

    /// After iteration `t` was submitted: where a mesh step is due, read
    /// the sums back, move the vertices and rasterise the views again.
    fn mesh_step(&mut self, t: usize) -> Result<()> {
        let Some(ms) = self.mesh.as_mut().filter(|m| m.steps_at(t)) else { return Ok(()) };
        let _step = crate::timing::span("texture.mesh_step");
        let started = std::time::Instant::now();
        let ctx = self.ctx;
        let words = gpu::buffer::readback_array::<u32>(ctx, &ms.sums)?;
        if ms.step(&words) {
            let mesh = ms.mesh();
            let corners = pose_grad::face_vertices(&mesh)?;
            ctx.queue.write_buffer(&ms.face_verts, 0, bytemuck::cast_slice(&corners));
            if let Some(ps) = &self.poses {
                ctx.queue.write_buffer(&ps.face_verts, 0, bytemuck::cast_slice(&corners));
            }
            self.train.remesh(GpuMesh::upload(ctx, &super::raster::mesh_bvh(&mesh)?)?);
        }
        ctx.queue.write_buffer(&ms.sums, 0, &vec![0u8; words.len() * 4]);
        ms.seconds += started.elapsed().as_secs_f64();
        Ok(())
    }

    /// The panoramas' poses as refined so far (`None` without refinement).
    pub fn refined_poses(&self) -> Option<Vec<Pose>> {
        self.poses.as_ref().map(PoseState::poses)
    }

    /// After iteration `t` was submitted: where a step is due, read the
    /// sums back, step each panorama and make its views again.
    fn pose_step(&mut self, t: usize) -> Result<()> {
        let Some(ps) = self.poses.as_mut().filter(|p| p.steps_at(t)) else { return Ok(()) };
        let _step = crate::timing::span("texture.pose_step");
        let sums = gpu::buffer::readback_array::<f32>(self.ctx, &ps.accum)?;
        for (k, s) in sums.chunks_exact(pose_grad::SUMS).enumerate() {
            let s: Vec<f64> = s.iter().map(|&v| v as f64).collect();
            let limits = StepLimits { turn: ps.o.max_turn, shift: ps.o.max_turn.tan() * ps.depth[k] };
            ps.corrections.step(k, &s, limits);
        }
        ps.steps += 1;
        self.ctx.queue.write_buffer(&ps.accum, 0, &vec![0u8; sums.len() * 4]);
        let poses = ps.poses();
        self.train.repose(&poses);
        Ok(())
    }

    /// How the training views fit their budget so far.
    pub fn view_memory(&self) -> ViewMemory {
        self.train.memory()
    }

    /// The training pixels per level of detail (empty with one level).
    pub fn lod_histogram(&self) -> &LodHistogram {
        &self.lod_histogram
    }

    /// Record iteration `t`: the next `batch` views' forward passes, losses
    /// and backward passes, their gradients summed, then the Adam steps.
    pub fn encode_step(&mut self, enc: &mut wgpu::CommandEncoder, t: usize, mut prof: Option<&mut Profiler>) -> Result<()> {
        let picked = self.train.next(self.o.batch)?;
        let (ctx, o) = (self.ctx, &self.o);
        let decay = o.decay(t);
        self.adam_kd.options.lr = o.lr * decay;
        self.adam_ks.options.lr = o.lr * decay;
        self.adam_w.options.lr = o.mlp_lr * decay;
        let (n, td, uv, batch, chain) = (self.batch.n, &self.td, &self.uv, &self.batch, &self.chain);
        self.d_kd.encode_clear(enc);
        if o.specular {
            self.d_ks.encode_clear(enc);
        }
        for (b, &vi) in picked.iter().enumerate() {
            let v = self.train.get(vi);
            let mip = v.lod.as_ref().map(|l| Mip { levels: chain.levels, lod: l });
            sample::encode_forward(ctx, enc, n, td, &v.frags, uv, &self.kd, &self.kd_px, 3, mip, prof.as_deref_mut())?;
            if o.specular {
                let inputs = &batch.inputs;
                sample::encode_forward(ctx, enc, n, td, &v.frags, uv, &self.ks, inputs, INPUTS as u32, mip, prof.as_deref_mut())?;
                specular::encode_view_dirs(ctx, enc, &v.pose, &v.lens, inputs, INPUTS as u32, FEATURES as u32, prof.as_deref_mut())?;
                mlp::encode_forward_sampled(ctx, enc, &self.cfg, &self.weights, batch, o.network_stride, prof.as_deref_mut())?;
            }
            let spec = o.specular.then_some(&*batch.outputs);
            let d_rgb = &batch.d_outputs;
            self.loss.encode(ctx, enc, &v.frags, &v.target, &self.kd_px, spec, v.count, &o.weights, d_rgb, prof.as_deref_mut())?;
            // The pose and vertex gradients read the view as the loss left it.
            let gradient_inputs = |face_verts| GpuViewInputs {
                frags: &v.frags,
                face_uv: uv,
                face_verts,
                texels: &self.kd,
                lod: v.lod.as_deref(),
                d_rgb,
                planes: self.loss.planes(),
            };
            if let Some(ps) = self.poses.as_ref().filter(|p| p.gathers(t)) {
                let so = SumOptions {
                    center: v.pose.center().as_vec3(),
                    lod_bias: ps.bias(t),
                    l1_scale: photo::scales(&o.weights, v.count).0,
                    floor: ps.o.floor,
                };
                let inputs = gradient_inputs(&ps.face_verts);
                let slot = self.train.sources[vi].image as u32;
                pose_grad::encode(ctx, enc, n, chain, &inputs, &so, &ps.partials, &ps.accum, slot, prof.as_deref_mut())?;
            }
            if let Some(ms) = self.mesh.as_ref().filter(|m| m.gathers(t)) {
                use super::vertex_grad::{self, GpuInputs, GradOptions, Params};
                let go = GradOptions { center: v.pose.center().as_vec3(), lod_bias: ms.bias(t), scale: ms.pixels as f32 };
                let view = gradient_inputs(&ms.face_verts);
                let gi = GpuInputs { view, face_ids: &ms.face_ids, normals: &ms.normals };
                vertex_grad::encode(ctx, enc, &Params::new(n, chain, &go), &gi, &ms.sums, prof.as_deref_mut())?;
            }
            // The scatters add into the gradients, so the batch's views sum.
            sample::encode_backward(ctx, enc, n, td, &v.frags, uv, d_rgb, &self.d_kd, 3, mip, prof.as_deref_mut())?;
            if o.specular {
                let (cfg, w, stride) = (&self.cfg, &self.weights, o.network_stride);
                mlp::encode_backward_sampled(ctx, enc, cfg, w, batch, stride, b > 0, prof.as_deref_mut())?;
                let (d_in, ks_grad) = (&batch.d_inputs, &self.d_ks);
                sample::encode_backward(ctx, enc, n, td, &v.frags, uv, d_in, ks_grad, INPUTS as u32, mip, prof.as_deref_mut())?;
            }
        }
        // The mean over the batch: each view's loss is its own pixels' mean.
        let per_view = 1.0 / picked.len() as f32;
        self.d_kd.encode_resolve(ctx, enc, prof.as_deref_mut())?;
        mip::encode_adjoint(ctx, enc, chain, self.d_kd.values()?, prof.as_deref_mut())?;
        self.adam_kd.encode_step(ctx, enc, &self.kd, self.d_kd.values()?, per_view, prof.as_deref_mut())?;
        mip::encode_build(ctx, enc, chain, &self.kd, prof.as_deref_mut())?;
        if o.specular {
            self.d_ks.encode_resolve(ctx, enc, prof.as_deref_mut())?;
            mip::encode_adjoint(ctx, enc, chain, self.d_ks.values()?, prof.as_deref_mut())?;
            self.adam_ks.encode_step(ctx, enc, &self.ks, self.d_ks.values()?, per_view, prof.as_deref_mut())?;
            mip::encode_build(ctx, enc, chain, &self.ks, prof.as_deref_mut())?;
            self.adam_w.encode_step(ctx, enc, &self.weights, &batch.d_weights, o.network_stride as f32 * per_view, prof)?;
        }
        Ok(())
    }

    /// The loss of the view of the last submitted iteration.
    pub fn read_loss(&self) -> Result<f64> {
        self.loss.read_loss(self.ctx)
    }

    /// Run every iteration; `progress` hears (iteration, loss) at each
    /// readback.
    pub fn run(&mut self, mut progress: impl FnMut(usize, f64)) -> Result<LossHistory> {
        let mut history = Vec::new();
        let iterations = self.o.iterations;
        for t in 0..iterations {
            crate::faults::point("texture.iteration");
            let mut enc = self.ctx.device.create_command_encoder(&Default::default());
            // With debug logging, the second iteration (the first pays for
            // pipeline compilation) is timed kernel by kernel.
            if t == 1 && log::log_enabled!(log::Level::Debug) {
                let mut prof = Profiler::new(self.ctx, 256);
                self.encode_step(&mut enc, t, Some(&mut prof))?;
                log::debug!("texture optimisation step: {}", gpu::profiler::summary(&prof.submit_and_read(self.ctx, enc)?));
            } else {
                let _step = crate::timing::span("texture.iteration");
                self.encode_step(&mut enc, t, None)?;
                self.ctx.submit_checked("texture optimisation step", enc)?;
            }
            if (t + 1) % self.o.log_every.max(1) == 0 || t + 1 == iterations {
                let _read = crate::timing::span("texture.loss_readback");
                let l = self.read_loss()?;
                if !l.is_finite() {
                    bail!("texture optimisation: the loss became {l} at iteration {} (lower --lr or --mlp-lr)", t + 1);
                }
                history.push((t + 1, l));
                progress(t + 1, l);
            }
            self.pose_step(t)?;
            self.mesh_step(t)?;
        }
        Ok(history)
    }

    /// The fitted model.
    pub fn appearance(&self) -> Result<Appearance> {
        let read = |b: &GpuBuffer| -> Result<Vec<f32>> {
            let mut v = gpu::buffer::readback_array::<f32>(self.ctx, b)?;
            v.truncate(self.texels);
            Ok(v)
        };
        let tex = |data| Texture { width: self.td.width, height: self.td.height, channels: 3, data };
        let specular = if self.o.specular {
            let mut w = gpu::buffer::readback_array::<f32>(self.ctx, &self.weights)?;
            w.truncate(self.cfg.param_count());
            Some((tex(read(&self.ks)?), self.cfg.clone(), w))
        } else {
            None
        };
        Ok(Appearance { diffuse: tex(read(&self.kd)?), specular, mip_levels: self.chain.levels })
    }
}

/// What `optimise` makes.
#[derive(Clone, Debug)]
pub struct Fitted {
    pub appearance: Appearance,
    /// The loss along the way.
    pub history: LossHistory,
    /// The training pixels per level of detail.
    pub lod_histogram: LodHistogram,
    pub view_memory: ViewMemory,
    /// The panoramas' poses as the texture refined them, in the views'
    /// order (`None` unless asked for).
    pub poses: Option<Vec<Pose>>,
    /// The mesh as the texture refined it, and how it moved (`None`
    /// unless asked for).
    pub mesh: Option<(Mesh, MeshMotion)>,
}

/// Fit the appearance to `views` from `init` (see `Optimiser`); no
/// iterations give the initial texture back as a diffuse-only model.
#[allow(clippy::too_many_arguments)]
pub fn optimise(
    ctx: &GpuContext,
    mesh: &GpuMesh,
    face_uv: &[f32],
    footprints: &[[f32; 4]],
    init: &Texture,
    views: &[BakeView],
    o: &OptimiseOptions,
    progress: impl FnMut(usize, f64),
) -> Result<Fitted> {
    optimise_posed(ctx, mesh, face_uv, footprints, init, views, o, Refine::default(), progress)
}

/// What the optimisation refines beside the appearance.
#[derive(Clone, Copy, Default)]
pub struct Refine<'a> {
    /// The panoramas' poses, with the mesh's faces as
    /// `pose_grad::face_vertices` lays them out.
    pub poses: Option<(&'a [f32], PoseRefine)>,
    /// The mesh the views are rasterised from.
    pub mesh: Option<(&'a Mesh, MeshRefine)>,
}

/// `optimise`, with the panoramas' poses or the mesh refined as the
/// texture fits where `refine` says so.
#[allow(clippy::too_many_arguments)]
pub fn optimise_posed(
    ctx: &GpuContext,
    mesh: &GpuMesh,
    face_uv: &[f32],
    footprints: &[[f32; 4]],
    init: &Texture,
    views: &[BakeView],
    o: &OptimiseOptions,
    refine: Refine,
    progress: impl FnMut(usize, f64),
) -> Result<Fitted> {
    if o.iterations == 0 {
        o.check()?;
        let appearance = Appearance { diffuse: init.clone(), specular: None, mip_levels: 1 };
        let poses = refine.poses.map(|_| views.iter().map(|v| v.pose).collect());
        let mesh = refine.mesh.map(|(m, _)| (m.clone(), MeshMotion::default()));
        return Ok(Fitted { appearance, history: Vec::new(), lod_histogram: Vec::new(), view_memory: ViewMemory::default(), poses, mesh });
    }
    let mut opt = Optimiser::new(ctx, mesh, face_uv, footprints, init, views, o)?;
    if let Some((geo, p)) = refine.poses {
        opt.refine_poses(geo, p)?;
    }
    if let Some((m, p)) = refine.mesh {
        opt.refine_mesh(m, p)?;
    }
    let history = opt.run(progress)?;
    let (appearance, view_memory) = (opt.appearance()?, opt.view_memory());
    let (poses, mesh) = (opt.refined_poses(), opt.refined_mesh());
    Ok(Fitted { appearance, history, lod_histogram: opt.lod_histogram.clone(), view_memory, poses, mesh })
}

impl Appearance {
    /// The mip chain the textures are looked up in.
    pub fn chain(&self) -> MipChain {
        MipChain::new(self.diffuse.width, self.diffuse.height, 3, self.mip_levels)
    }

    /// The model seen from `pose`: RGBA8, alpha 0 where no face is seen.
    /// `footprints` (`lod::face_footprints`) is read with more than one mip
    /// level.
    pub fn render(
        &self,
        ctx: &GpuContext,
        mesh: &GpuMesh,
        face_uv: &[f32],
        footprints: &[[f32; 4]],
        pose: &Pose,
        lens: &Lens,
    ) -> Result<Raster> {
        self.render_within(ctx, mesh, face_uv, footprints, pose, lens, ctx.max_binding_size())
    }

    /// `render` with `k x k` rays per pixel, box-filtered (the synthetic
    /// captures are rendered so, with `supersample`): a ray per pixel
    /// aliases the mesh's edges and fine texture, and a held-out score
    /// would measure that rather than the texture. Alpha is the coverage,
    /// and a missed ray adds black, as a missed pixel is at `k = 1`.
    #[allow(clippy::too_many_arguments)]
    pub fn render_supersampled(
        &self,
        ctx: &GpuContext,
        mesh: &GpuMesh,
        face_uv: &[f32],
        footprints: &[[f32; 4]],
        pose: &Pose,
        lens: &Lens,
        k: u32,
    ) -> Result<Raster> {
        if k <= 1 {
            return self.render(ctx, mesh, face_uv, footprints, pose, lens);
        }
        let fine = self.render(ctx, mesh, face_uv, footprints, pose, &lens.scaled(k)?)?;
        Ok(box_filter(&fine, k))
    }

    /// `render` with per-pixel buffers of at most `limit` bytes: a panorama
    /// past it is rendered a band of rows at a time (pixels are
    /// independent, so the bands make the whole image exactly).
    #[allow(clippy::too_many_arguments)]
    pub fn render_within(
        &self,
        ctx: &GpuContext,
        mesh: &GpuMesh,
        face_uv: &[f32],
        footprints: &[[f32; 4]],
        pose: &Pose,
        lens: &Lens,
        limit: u64,
    ) -> Result<Raster> {
        lens.check()?;
        let chain = self.chain();
        let kd = mip::gpu_build(ctx, &chain, &self.diffuse.data)?;
        let ks = match &self.specular {
            Some((ks, cfg, w)) => Some((mip::gpu_build(ctx, &chain, &ks.data)?, cfg, w)),
            None => None,
        };
        // The widest per-pixel buffer: a fragment, or the specular
        // network's pre-activation gradients (allocated with its batch).
        let per_pixel = ks.as_ref().map_or(0, |(_, cfg, _)| 4 * (cfg.hidden_total() + cfg.output_dim()) as u64).max(16);
        let (width, height) = lens.size();
        let mut out = Raster::new(width, height, PixelFormat::Rgba8);
        for (first, band) in lens.row_bands(per_pixel, limit)? {
            let view = mesh.rasterize(ctx, pose, &band)?;
            let lod = if chain.levels > 1 { lod::gpu(ctx, &view.frags, footprints, pose, &band)? } else { Vec::new() };
            let mut rgb = sample::gpu_forward_mip(ctx, &view.frags, face_uv, &chain, &kd, &lod, 3)?;
            if let Some((ks, cfg, w)) = &ks {
                let s = specular_rgb(ctx, &view.frags, face_uv, &chain, ks, &lod, cfg, w, pose, &band)?;
                rgb.iter_mut().zip(&s).for_each(|(a, b)| *a += b);
            }
            let start = (first * width) as usize;
            for (i, px) in out.words[start..start + view.frags.len()].iter_mut().enumerate() {
                let a = if view.frags[i].hit() { 1.0 } else { 0.0 };
                *px = pack_rgba8([rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2], a]);
            }
        }
        Ok(out)
    }
}

/// The mean of each `k x k` block of an RGBA8 image whose sides are
/// multiples of `k`.
pub fn box_filter(fine: &Raster, k: u32) -> Raster {
    let (w, h) = (fine.width / k, fine.height / k);
    let mut out = Raster::new(w, h, PixelFormat::Rgba8);
    let norm = 1.0 / (k * k) as f32;
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0f32; 4];
            for sy in 0..k {
                for sx in 0..k {
                    let v = unpack_rgba8(fine.words[((y * k + sy) * fine.width + x * k + sx) as usize]);
                    acc.iter_mut().zip(v).for_each(|(a, b)| *a += b);
                }
            }
            out.words[(y * w + x) as usize] = pack_rgba8(acc.map(|a| a * norm));
        }
    }
    out
}

/// The specular colour per fragment (three each; zero where no face), K_s
/// in `chain` (its whole chain in `ks`), at `lod` with more than one level.
#[allow(clippy::too_many_arguments)]
pub fn specular_rgb(
    ctx: &GpuContext,
    frags: &[Fragment],
    face_uv: &[f32],
    chain: &MipChain,
    ks: &[f32],
    lod: &[f32],
    cfg: &MlpConfig,
    weights: &[f32],
    pose: &Pose,
    lens: &Lens,
) -> Result<Vec<f32>> {
    let n = frags.len();
    if n == 0 {
        return Ok(Vec::new());
    }
    if ks.len() != chain.values() || (chain.levels > 1 && lod.len() != n) {
        bail!("specular: {} K_s values and {} levels of detail for a {chain} and {n} fragments", ks.len(), lod.len());
    }
    let fb = gpu::buffer::upload_array(ctx, "fragments", frags)?;
    let uvb = gpu::buffer::upload_array(ctx, "face uvs", face_uv)?;
    let kb = gpu::buffer::upload_array(ctx, "K_s", ks)?;
    let lb = gpu::buffer::upload_array(ctx, "lod", lod)?;
    let mip = (chain.levels > 1).then_some(Mip { levels: chain.levels, lod: &lb });
    let wb = gpu::buffer::upload_array(ctx, "specular network", weights)?;
    let batch = GpuBatch::new(ctx, cfg, n)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    sample::encode_forward(ctx, &mut enc, n as u32, &chain.dims(), &fb, &uvb, &kb, &batch.inputs, INPUTS as u32, mip, None)?;
    specular::encode_view_dirs(ctx, &mut enc, pose, lens, &batch.inputs, INPUTS as u32, FEATURES as u32, None)?;
    mlp::encode_forward(ctx, &mut enc, cfg, &wb, &batch, None)?;
    ctx.submit_checked("specular", enc)?;
    let mut s: Vec<f32> = gpu::buffer::readback_array(ctx, &batch.outputs)?;
    for (i, f) in frags.iter().enumerate() {
        if !f.hit() {
            s[3 * i..3 * i + 3].fill(0.0);
        }
    }
    Ok(s)
}

/// One iteration's loss and gradients.
pub struct StepGrads {
    pub loss: f64,
    pub d_kd: Vec<f32>,
    /// Empty without the specular part.
    pub d_ks: Vec<f32>,
    pub d_weights: Vec<f32>,
}

/// CPU reference of one iteration's forward and backward passes, the
/// shaders' references chained as `Optimiser::encode_step` chains the
/// kernels (Adam's step is `geometry::adam::step_cpu`); `mip` is (levels,
/// level of detail per fragment) for trilinear lookups. The texture
/// gradients are level 0's, after the mip adjoint.
#[allow(clippy::too_many_arguments)]
pub fn cpu_step(
    frags: &[Fragment],
    target: &[u32],
    face_uv: &[f32],
    kd: &Texture,
    spec: Option<(&Texture, &MlpConfig, &[f32])>,
    mip: Option<(u32, &[f32])>,
    pose: &Pose,
    lens: &Lens,
    w: &LossWeights,
) -> Result<StepGrads> {
    let (width, height) = lens.size();
    let (levels, lod) = mip.unwrap_or((1, &[]));
    let chain = MipChain::new(kd.width, kd.height, 3, levels);
    let built = |t: &Texture| -> Result<Vec<f32>> {
        let mut data = t.data.clone();
        data.resize(chain.values(), 0.0);
        mip::cpu_build(&chain, &mut data)?;
        Ok(data)
    };
    let level0 = |mut d: Vec<f32>| -> Result<Vec<f32>> {
        mip::cpu_adjoint(&chain, &mut d)?;
        d.truncate(kd.data.len());
        Ok(d)
    };
    let kd_px = sample::cpu_forward_mip(frags, face_uv, &chain, &built(kd)?, lod, 3)?;
    let mut trace = None;
    let mut spec_px = None;
    if let Some((ks, cfg, weights)) = spec {
        let mut inputs = sample::cpu_forward_mip(frags, face_uv, &chain, &built(ks)?, lod, INPUTS as u32)?;
        let dirs = specular::cpu_view_dirs(pose, lens, INPUTS as u32, FEATURES as u32)?;
        inputs.iter_mut().zip(&dirs).for_each(|(a, d)| *a += d);
        let (out, tr) = mlp::forward_cpu(cfg, weights, &inputs)?;
        spec_px = Some(out.iter().map(|&v| v as f32).collect::<Vec<f32>>());
        trace = Some(tr);
    }
    let r = photo::cpu(width, height, frags, target, &kd_px, spec_px.as_deref(), w)?;
    let d_kd = level0(sample::cpu_backward_mip(frags, face_uv, &chain, lod, &r.d_rgb, 3)?)?;
    let (mut d_ks, mut d_weights) = (Vec::new(), Vec::new());
    if let (Some((_, cfg, weights)), Some(tr)) = (spec, trace) {
        let (dw, dx) = mlp::backward_cpu(cfg, weights, &tr, &r.d_rgb)?;
        let dx: Vec<f32> = dx.iter().map(|&v| v as f32).collect();
        d_ks = level0(sample::cpu_backward_mip(frags, face_uv, &chain, lod, &dx, INPUTS as u32)?)?;
        d_weights = dw.iter().map(|&v| v as f32).collect();
    }
    Ok(StepGrads { loss: r.loss, d_kd, d_ks, d_weights })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_filter_averages_each_block_with_misses_as_black() {
        // 4 x 2 of RGBA8 into 2 x 1: a block of four colours, and a block
        // half missed (alpha 0, black) whose alpha becomes its coverage.
        let mut fine = Raster::new(4, 2, PixelFormat::Rgba8);
        let px = |r: f32, g: f32, b: f32, a: f32| pack_rgba8([r, g, b, a]);
        fine.words = vec![
            px(1.0, 0.0, 0.0, 1.0),
            px(0.0, 1.0, 0.0, 1.0),
            px(0.2, 0.2, 0.2, 1.0),
            0,
            px(0.0, 0.0, 1.0, 1.0),
            px(1.0, 1.0, 1.0, 1.0),
            px(0.6, 0.6, 0.6, 1.0),
            0,
        ];
        let out = box_filter(&fine, 2);
        assert_eq!((out.width, out.height), (2, 1));
        assert_eq!(out.words[0], pack_rgba8([0.5, 0.5, 0.5, 1.0]));
        let b = unpack_rgba8(out.words[1]);
        let want = [0.2, 0.2, 0.2, 0.5];
        assert!(b.iter().zip(want).all(|(x, y)| (x - y).abs() <= 1.0 / 255.0), "{b:?} vs {want:?}");
        assert_eq!(box_filter(&fine, 1).words, fine.words);
    }
}
