//! Float maps as OpenEXR (lossless ZIP), written atomically.

use anyhow::{Context, Result};
use exr::prelude::*;
use std::path::Path;

fn write_channels(path: &Path, width: u32, height: u32, channels: Vec<(&str, Vec<f32>)>) -> Result<()> {
    let list: SmallVec<[AnyChannel<FlatSamples>; 4]> =
        channels.into_iter().map(|(name, data)| AnyChannel::new(name, FlatSamples::F32(data))).collect();
    let layer =
        Layer::new((width as usize, height as usize), LayerAttributes::default(), Encoding::SMALL_LOSSLESS, AnyChannels::sort(list));
    let mut buf = std::io::Cursor::new(Vec::new());
    Image::from_layer(layer).write().to_buffered(&mut buf).with_context(|| format!("{}: cannot encode EXR", path.display()))?;
    crate::io::write_atomic(path, &buf.into_inner())
}

/// One channel `Z`: e.g. distance along each ray.
pub fn write_depth(path: &Path, width: u32, height: u32, depth: &[f32]) -> Result<()> {
    write_channels(path, width, height, vec![("Z", depth.to_vec())])
}

/// Channels R, G, B holding a vector per pixel (normals).
pub fn write_vectors(path: &Path, width: u32, height: u32, v: &[[f32; 3]]) -> Result<()> {
    let ch = |k: usize| v.iter().map(|p| p[k]).collect::<Vec<f32>>();
    write_channels(path, width, height, vec![("R", ch(0)), ("G", ch(1)), ("B", ch(2))])
}

/// Read the first float channel named `name` (or the only one), with its size.
pub fn read_channel(path: &Path, name: &str) -> Result<(u32, u32, Vec<f32>)> {
    crate::scene::capture::check_input_file(path)?;
    let img = read_all_flat_layers_from_file(path).map_err(|e| anyhow::anyhow!("{}: cannot read EXR: {e}", path.display()))?;
    let layer = img.layer_data.first().with_context(|| format!("{}: EXR has no layers", path.display()))?;
    let size = layer.size;
    let ch = layer
        .channel_data
        .list
        .iter()
        .find(|c| c.name.to_string() == name)
        .or_else(|| (layer.channel_data.list.len() == 1).then(|| &layer.channel_data.list[0]))
        .with_context(|| format!("{}: no channel {name:?}", path.display()))?;
    let data = ch.sample_data.values_as_f32().collect();
    Ok((size.0 as u32, size.1 as u32, data))
}

/// Channels R, G, B as a vector per pixel (what `write_vectors` writes), with their size.
pub fn read_vectors(path: &Path) -> Result<(u32, u32, Vec<[f32; 3]>)> {
    let (w, h, r) = read_channel(path, "R")?;
    let (g, b) = (read_channel(path, "G")?.2, read_channel(path, "B")?.2);
    Ok((w, h, (0..r.len()).map(|i| [r[i], g[i], b[i]]).collect()))
}
