//! The trained field as a mesh: marching cubes over the bounds, then the
//! faces no camera sees and the smallest components removed, and the holes
//! no camera sees through closed.

use super::Options;
use crate::geometry::field::Field;
use crate::geometry::hash_grid::Bounds;
use crate::geometry::holes::{self, HoleFill};
use crate::geometry::marching_cubes::{self, Grid, McOptions};
use crate::geometry::mesh;
use crate::gpu::GpuContext;
use crate::pipeline::posed::Posed;
use crate::scene::Mesh;
use anyhow::{bail, Result};
use glam::Vec3;

/// The cleaned mesh, how many unseen faces it lost and which holes were
/// closed. `centres`: the cameras as the field saw them (refined, where it
/// refined them).
pub(super) fn extract(g: &GpuContext, field: &Field, posed: &Posed, centres: &[Vec3], o: &Options) -> Result<(Mesh, usize, HoleFill)> {
    let mut m = sample(g, field, posed.bounds, o.voxel)?;
    let mut unseen = 0;
    if !o.keep_unseen {
        let seen = mesh::seen_faces(&m, centres);
        unseen = seen.iter().filter(|&&s| !s).count();
        m = mesh::keep_faces(&m, &seen);
    }
    let m = mesh::remove_small_components(&m, o.min_component);
    if o.keep_holes {
        return Ok((m, unseen, HoleFill::default()));
    }
    let started = std::time::Instant::now();
    let (m, holes) = holes::fill_unseen(&m, centres, holes::MAX_SEEN);
    log::info!(
        "closed {} of {} holes that no camera sees through ({} faces, {:.2} square units) in {:.2} s",
        holes.filled,
        holes.holes,
        holes.faces_added,
        holes.area_added,
        started.elapsed().as_secs_f64()
    );
    Ok((m, unseen, holes))
}

/// The marching-cubes grid of `voxel` over the bounds, or why it is too
/// large (checked before training, so a small voxel costs a second).
pub(super) fn grid_dims(b: Bounds, voxel: f32) -> Result<glam::UVec3> {
    let cells = (b.size.as_dvec3() / voxel as f64).ceil() + 1.0;
    let n = cells.x * cells.y * cells.z;
    if !(n.is_finite() && n <= (1u64 << 28) as f64) {
        bail!("--voxel {voxel}: over bounds of {:?} m that is {n:.3e} samples, more than 2^28; pass a larger --voxel", b.size);
    }
    Ok(cells.as_uvec3())
}

/// The SDF on a grid of `voxel` over the bounds, then marching cubes.
fn sample(ctx: &GpuContext, field: &Field, b: Bounds, voxel: f32) -> Result<Mesh> {
    let dims = grid_dims(b, voxel)?;
    let mut values = Vec::with_capacity(dims.x as usize * dims.y as usize * dims.z as usize);
    // One z layer at a time keeps the point list small.
    for z in 0..dims.z {
        let pts: Vec<Vec3> =
            (0..dims.x * dims.y).map(|i| b.min + voxel * Vec3::new((i % dims.x) as f32, (i / dims.x) as f32, z as f32)).collect();
        values.extend(field.sdf(ctx, &pts)?);
    }
    let grid = Grid { dims: dims.to_array(), origin: b.min, spacing: voxel, values };
    marching_cubes::gpu(ctx, &grid, &McOptions::default())
}
