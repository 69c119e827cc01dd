//! Camera placement and matching pairs.
//!
//! Panoramas stand upright at 1.4 to 1.6 m with a random yaw, in free space
//! at least 0.5 m from every surface (checked against the BVH), at the
//! spec's density with a minimum per room; test views are placed the same
//! way. Pairs follow the paper: all pairs within a room, plus one per
//! doorway between the two training views nearest to it.

use super::layout::Layout;
use super::spec::SceneSpec;
use crate::scene::bvh::Bvh;
use crate::scene::camera::Pose;
use anyhow::{bail, Result};
use glam::{DMat3, DVec3, Vec2, Vec3};
use rand::{Rng, SeedableRng};

pub const CLEARANCE: f32 = 0.5;
/// Panoramas of one room stand at least this far apart.
pub const MIN_SPACING: f32 = 0.9;

#[derive(Clone, Debug)]
pub struct View {
    pub name: String,
    pub room: usize,
    pub center: DVec3,
    pub yaw: f64,
    pub test: bool,
}

impl View {
    /// `cam_from_world` of an upright camera turned by `yaw` about the (down) y axis.
    pub fn pose(&self) -> Pose {
        let world_from_cam = DMat3::from_rotation_y(self.yaw);
        Pose::from_center(world_from_cam.transpose(), self.center)
    }
}

/// Views per room: density times area (at least the minimum), then test views
/// spread over rooms by area.
fn counts(spec: &SceneSpec, lay: &Layout) -> (Vec<u32>, Vec<u32>) {
    let train: Vec<u32> = lay.rooms.iter().map(|r| ((r.area() * spec.views_per_m2).round() as u32).max(spec.min_views_per_room)).collect();
    let total: u32 = train.iter().sum();
    let n_test = (total as f32 * spec.test_fraction).ceil() as u32;
    let area: f32 = lay.rooms.iter().map(|r| r.area()).sum();
    let mut test: Vec<u32> = lay.rooms.iter().map(|r| (n_test as f32 * r.area() / area).floor() as u32).collect();
    // Largest remainders first, for a deterministic split that sums to n_test.
    let mut order: Vec<usize> = (0..lay.rooms.len()).collect();
    order.sort_by(|&a, &b| {
        let fa = n_test as f32 * lay.rooms[a].area() / area - test[a] as f32;
        let fb = n_test as f32 * lay.rooms[b].area() / area - test[b] as f32;
        fb.total_cmp(&fa).then(a.cmp(&b))
    });
    let mut left = n_test - test.iter().sum::<u32>();
    for &i in order.iter().cycle() {
        if left == 0 {
            break;
        }
        test[i] += 1;
        left -= 1;
    }
    (train, test)
}

fn free(p: Vec2, lay: &Layout, room: usize, others: &[View], bvh: &Bvh, y: f32) -> bool {
    let r = &lay.rooms[room];
    let m = CLEARANCE + 0.05;
    if p.x < r.min.x + m || p.x > r.max.x - m || p.y < r.min.y + m || p.y > r.max.y - m {
        return false;
    }
    // The tripod stands on free floor (0.25 m from furniture footprints); the
    // camera head keeps CLEARANCE from every surface, which the BVH checks.
    let f = 0.25;
    if r.obstacles.iter().any(|(lo, hi)| p.x > lo.x - f && p.x < hi.x + f && p.y > lo.y - f && p.y < hi.y + f) {
        return false;
    }
    if others.iter().any(|v| v.room == room && Vec2::new(v.center.x as f32, v.center.z as f32).distance(p) < MIN_SPACING) {
        return false;
    }
    bvh.nearest(Vec3::new(p.x, y, p.y)) >= CLEARANCE
}

pub fn place(spec: &SceneSpec, lay: &Layout, bvh: &Bvh) -> Result<Vec<View>> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(spec.seed ^ 0x00ca_3e7a);
    let (train, test) = counts(spec, lay);
    let mut views: Vec<View> = Vec::new();
    for pass in [false, true] {
        for (ri, room) in lay.rooms.iter().enumerate() {
            let n = if pass { test[ri] } else { train[ri] };
            for _ in 0..n {
                let mut placed = false;
                for _try in 0..2000 {
                    let p = Vec2::new(rng.random_range(room.min.x..room.max.x), rng.random_range(room.min.y..room.max.y));
                    let height = rng.random_range(1.4f32..1.6);
                    if !free(p, lay, ri, &views, bvh, -height) {
                        continue;
                    }
                    let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
                    views.push(View {
                        name: String::new(),
                        room: ri,
                        center: DVec3::new(p.x as f64, -height as f64, p.y as f64),
                        yaw,
                        test: pass,
                    });
                    placed = true;
                    break;
                }
                if !placed {
                    bail!(
                        "room {:?} ({:.1} m²) has no free spot for another panorama at least {CLEARANCE} m from every surface \
                         and {MIN_SPACING} m from the others; enlarge it, or lower furniture_density or views_per_m2",
                        room.name,
                        room.area()
                    );
                }
            }
        }
    }
    let (mut ti, mut si) = (0, 0);
    for v in views.iter_mut() {
        if v.test {
            v.name = format!("test_{si:03}.png");
            si += 1;
        } else {
            v.name = format!("pano_{ti:03}.png");
            ti += 1;
        }
    }
    Ok(views)
}

/// The paper's matching pairs over training views, each sorted and unique.
pub fn pairs(lay: &Layout, views: &[View]) -> Vec<(usize, usize)> {
    let train: Vec<usize> = (0..views.len()).filter(|&i| !views[i].test).collect();
    let mut out = Vec::new();
    for (k, &i) in train.iter().enumerate() {
        for &j in &train[k + 1..] {
            if views[i].room == views[j].room {
                out.push((i, j));
            }
        }
    }
    for d in &lay.doors {
        let c = DVec3::new(d.center.x as f64, -1.5, d.center.z as f64);
        let nearest = |room: usize| {
            train
                .iter()
                .copied()
                .filter(|&i| views[i].room == room)
                .min_by(|&a, &b| views[a].center.distance(c).total_cmp(&views[b].center.distance(c)))
        };
        if let (Some(a), Some(b)) = (nearest(d.a), nearest(d.b)) {
            let p = (a.min(b), a.max(b));
            if !out.contains(&p) {
                out.push(p);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::layout;

    #[test]
    fn the_corridor_presets_hold_the_panoramas_their_names_say() {
        for n in [8u32, 16, 32, 64] {
            let spec = SceneSpec::preset(&format!("corridor{n}")).unwrap();
            let (train, _) = counts(&spec, &layout::build(&spec).unwrap());
            assert_eq!((train.iter().sum::<u32>(), spec.width), (n, 1024), "corridor{n}");
        }
    }

    #[test]
    fn tiny_cameras_are_free_upright_and_paired() {
        let spec = SceneSpec::preset("tiny").unwrap();
        let lay = layout::build(&spec).unwrap();
        let bvh = Bvh::build(&lay.tris);
        let views = place(&spec, &lay, &bvh).unwrap();
        let train = views.iter().filter(|v| !v.test).count();
        let test = views.len() - train;
        assert!((5..=8).contains(&train), "{train} training views");
        assert!(test >= 1 && test * 5 >= train, "{test} test views for {train}");
        for r in 0..lay.rooms.len() {
            assert!(views.iter().filter(|v| v.room == r && !v.test).count() >= 2);
        }
        for v in &views {
            assert!((-1.6..=-1.4).contains(&v.center.y));
            assert!(bvh.nearest(v.center.as_vec3()) >= CLEARANCE);
            // Upright: the camera's y axis is the world's down.
            let p = v.pose();
            assert!((p.rotation * DVec3::Y - DVec3::Y).length() < 1e-12);
            assert!((p.center() - v.center).length() < 1e-9);
        }
        let pairs = pairs(&lay, &views);
        let cross = pairs.iter().filter(|(a, b)| views[*a].room != views[*b].room).count();
        assert_eq!(cross, 1, "one link per doorway");
        let within: usize = (0..2)
            .map(|r| {
                let n = views.iter().filter(|v| v.room == r && !v.test).count();
                n * (n - 1) / 2
            })
            .sum();
        assert_eq!(pairs.len(), within + 1);
    }
}
