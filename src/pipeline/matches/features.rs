//! Every image's features (written to `features/`; taken from
//! `feature_cache/` where an entry of the same image and options is
//! there), and the dense matcher's working panoramas.

use super::{image_identity, stem, Options};
use crate::gpu::GpuContext;
use crate::pipeline::Context;
use crate::raster::Raster;
use crate::scene::capture::Capture;
use crate::sfm::features::{self, describe::Orientation, FeatureOptions, Features};
use crate::sfm::pair_cache::{FeatureCache, Mode};
use anyhow::{bail, Result};

/// The device, in cache keys: kernels' float results differ between devices.
pub(super) fn device_key(g: &GpuContext) -> String {
    format!("device {} ({:?}, driver {} {})", g.info.name, g.info.backend, g.info.driver, g.info.driver_info)
}

/// How this run opens its caches: shards share them with each other, and
/// kernels from `--wgsl-dir` are never cached (a swapped kernel can change
/// without its path changing, and its results are what is being tried).
pub(super) fn cache_mode(ctx: &Context, o: &Options) -> Mode {
    if o.shard.is_some() {
        Mode::Shared
    } else {
        Mode::fresh(o.fresh || ctx.gpu_options().wgsl_dir.is_some())
    }
}

/// Features and working panoramas of the images marked `needed` (the
/// others get empty ones).
pub(super) fn extract_all(
    ctx: &Context,
    cap: &Capture,
    o: &Options,
    size: (u32, u32),
    needed: &[bool],
) -> Result<(Vec<Features>, Vec<Option<Raster>>, usize)> {
    let g = ctx.gpu()?;
    let fo = feature_options(o, if o.upright_descriptors { Orientation::Upright } else { Orientation::Dominant });
    let dir = ctx.out().join("feature_cache");
    let (cache, _) = FeatureCache::open(&dir, &format!("{fo:?}\n{}", device_key(g)), cache_mode(ctx, o))?;
    let bar = ctx.bar(needed.iter().filter(|n| **n).count(), "features [{bar:30}] {pos}/{len} {msg}");
    let (mut feats, mut working, mut reused) = (vec![], vec![], 0);
    for (i, &need) in needed.iter().enumerate() {
        if !need {
            feats.push(Features::default());
            working.push(None);
            continue;
        }
        bar.set_message(cap.names[i].clone());
        let (img, masked) = cap.load(i)?;
        if (img.width, img.height) != size {
            bail!(
                "{}: is {}x{}, but {} is {}x{}; all panoramas of a capture must have one size",
                cap.images[i].display(),
                img.width,
                img.height,
                cap.names[0],
                size.0,
                size.1
            );
        }
        let (name, identity) = (stem(cap, i), image_identity(cap, i));
        let f = match cache.get(&name, &identity) {
            Some(f) => {
                reused += 1;
                f
            }
            None => {
                let f = crate::timing::time("features", || features::extract_gpu(g, &img, masked, &fo))?;
                cache.put(&name, &identity, &f)?;
                f
            }
        };
        if f.features.is_empty() {
            log::warn!("{}: no features found; it is left out of matching", cap.names[i]);
        }
        write_keypoints(ctx, &name, &f)?;
        feats.push(f);
        let _w = crate::timing::span("working_images");
        working.push(if o.no_dense { None } else { Some(crate::resample::erp_downsample::to_width(g, &img, masked, o.dense_width)?) });
        bar.inc(1);
    }
    bar.finish_and_clear();
    if reused > 0 {
        log::info!("features of {reused} of {} images from {}", cap.names.len(), dir.display());
    }
    Ok((feats, working, reused))
}

/// Upright features of each image marked `needed` at every yaw of
/// `turned::TURNS`, in the panorama's frame (the others get none); taken
/// from `feature_cache_turned/` where an entry is there.
pub(super) fn turned_all(ctx: &Context, cap: &Capture, o: &Options, needed: &[bool]) -> Result<Vec<Vec<Features>>> {
    use crate::sfm::features::turned::{self, TURNS};
    let g = ctx.gpu()?;
    let fo = feature_options(o, Orientation::Upright);
    let dir = ctx.out().join("feature_cache_turned");
    let (cache, _) = FeatureCache::open(&dir, &format!("{fo:?}\nturns {TURNS}\n{}", device_key(g)), cache_mode(ctx, o))?;
    let bar = ctx.bar(needed.iter().filter(|n| **n).count(), "turned features [{bar:30}] {pos}/{len} {msg}");
    let mut all = vec![];
    for (i, &need) in needed.iter().enumerate() {
        if !need {
            all.push(vec![]);
            continue;
        }
        bar.set_message(cap.names[i].clone());
        let (name, identity) = (stem(cap, i), image_identity(cap, i));
        let mut img = None;
        let mut sets = vec![];
        for k in 0..TURNS {
            let entry = format!("{name}--turn-{k}");
            let f = match cache.get(&entry, &identity) {
                Some(f) => f,
                None => {
                    let (erp, masked) = match &img {
                        Some(x) => x,
                        None => img.insert(cap.load(i)?),
                    };
                    let shift = turned::shift_of(erp.width, k);
                    let f = crate::timing::time("features.turned", || turned::extract_turned_gpu(g, erp, *masked, &fo, shift))?;
                    cache.put(&entry, &identity, &f)?;
                    f
                }
            };
            sets.push(f);
        }
        all.push(sets);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(all)
}

fn feature_options(o: &Options, orientation: Orientation) -> FeatureOptions {
    let mut fo = FeatureOptions::default();
    fo.detect.contrast = o.contrast;
    fo.upsample = !o.no_upsample;
    fo.orientation = orientation;
    fo
}

fn write_keypoints(ctx: &Context, name: &str, f: &Features) -> Result<()> {
    let mut txt = String::from("# x y scale angle face octave (ERP pixels, radians)\n");
    for k in &f.features {
        txt.push_str(&format!("{} {} {} {} {} {}\n", k.x, k.y, k.scale, k.angle, k.face, k.octave));
    }
    crate::io::write_atomic(&ctx.out().join("features").join(format!("{name}.txt")), txt.as_bytes())
}
