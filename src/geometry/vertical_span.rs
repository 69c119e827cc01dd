//! The heights between which a building's surfaces lie: its lowest floor
//! and its highest ceiling. Stereo on a photoreal home's plain or striped
//! floor matches wrongly and too far, and puts points metres below the
//! floor; a wall's plane, stretched down to them, then stood in for the
//! floor too. Below the lowest floor and above the highest ceiling there is
//! nothing a panorama of the building can see, so no prior may lie there.

use super::planar::PlanePatch;
use crate::scene::camera::{Erp, Pose};
use glam::DVec3;

/// A plane within this angle of the horizontal counts as a floor or a
/// ceiling.
const HORIZONTAL_DEG: f64 = 5.0;
/// How near a plane must lie to a ceiling's mirror image in a floor (or a
/// floor's in a ceiling) to be taken for that reflection, metres: on a
/// photoreal home's glossy floor, stereo found the ceiling's reflection
/// 9 cm from its mirror height, 2.5 m below the floor, with more inliers
/// than the floor itself.
const MIRROR_TOL: f64 = 0.3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VerticalSpan {
    /// The world's vertical (unit).
    pub up: DVec3,
    /// Heights along `up`; `None` where no such plane was found.
    pub floor: Option<f64>,
    pub ceiling: Option<f64>,
}

impl VerticalSpan {
    /// The lowest upward-facing plane of `patches` below every camera
    /// (`centres`) and the highest downward-facing one above every camera,
    /// leaving out reflections: a plane where another floor mirrors a
    /// ceiling (or another ceiling a floor) is that image. A table top lies
    /// above the floor, so the lowest floor is the floor. `None` when
    /// neither is found.
    pub fn of(patches: &[PlanePatch], up: DVec3, centres: &[DVec3]) -> Option<Self> {
        let cos = HORIZONTAL_DEG.to_radians().cos();
        let heights = centres.iter().map(|c| c.dot(up));
        let (lowest_eye, highest_eye) = heights.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), h| (lo.min(h), hi.max(h)));
        let (mut floors, mut ceilings) = (vec![], vec![]);
        for p in patches {
            let (n, dist) = p.plane();
            let along = n.dot(up);
            if along.abs() < cos {
                continue;
            }
            // The plane's height where it crosses the vertical through the origin.
            let h = dist / along;
            if along > 0.0 && h < lowest_eye {
                floors.push(h);
            } else if along < 0.0 && h > highest_eye {
                ceilings.push(h);
            }
        }
        let mirrored = |h: f64, mirrors: &[f64], imaged: &[f64]| {
            mirrors.iter().any(|&m| m != h && imaged.iter().any(|&i| (2.0 * m - i - h).abs() < MIRROR_TOL))
        };
        let floor = floors.iter().copied().filter(|&h| !mirrored(h, &floors, &ceilings)).min_by(f64::total_cmp);
        let ceiling = ceilings.iter().copied().filter(|&h| !mirrored(h, &ceilings, &floors)).max_by(f64::total_cmp);
        (floor.is_some() || ceiling.is_some()).then_some(Self { up, floor, ceiling })
    }

    /// Whether `x` (world) lies below the floor or above the ceiling by
    /// more than `tol`.
    pub fn outside(&self, x: DVec3, tol: f64) -> bool {
        let h = x.dot(self.up);
        self.floor.is_some_and(|f| h < f - tol) || self.ceiling.is_some_and(|c| h > c + tol)
    }

    /// Clears the pixels of a view's depth map (along each pixel's bearing,
    /// 0: none) and world normals whose points lie outside the span by more
    /// than `tol(depth)`. Returns how many it cleared.
    pub fn clear_outside(
        &self,
        depth: &mut [f32],
        normals: &mut [[f32; 3]],
        width: u32,
        height: u32,
        pose: &Pose,
        tol: impl Fn(f64) -> f64,
    ) -> usize {
        let erp = Erp::new(width, height);
        let w = width as usize;
        let inv = pose.inverse();
        let mut cleared = 0;
        for (p, (d, n)) in depth.iter_mut().zip(normals.iter_mut()).enumerate() {
            if *d <= 0.0 {
                continue;
            }
            let x = inv.transform(*d as f64 * erp.pixel_center_bearing((p % w) as u32, (p / w) as u32));
            if self.outside(x, tol(*d as f64)) {
                *d = 0.0;
                *n = [0.0; 3];
                cleared += 1;
            }
        }
        cleared
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::planar::PlanePatch;
    use glam::DMat3;

    const UP: DVec3 = DVec3::Z;

    fn horizontal(facing_up: bool, h: f64) -> PlanePatch {
        let n = if facing_up { UP } else { -UP };
        PlanePatch::unbounded(n, n.dot(UP * h))
    }

    #[test]
    fn the_lowest_floor_and_highest_ceiling_around_the_cameras() {
        let eyes = [DVec3::new(0.0, 0.0, 1.5), DVec3::new(3.0, 1.0, 1.4)];
        let wall = PlanePatch::unbounded(DVec3::X, 2.0);
        let patches =
            [wall, horizontal(true, 0.75), horizontal(true, 0.02), horizontal(false, 2.6), horizontal(false, 2.4), horizontal(true, -0.5)];
        let s = VerticalSpan::of(&patches, UP, &eyes).expect("a floor and a ceiling");
        // A table at 0.75 m is above a camera's foot, and the lowest floor wins.
        assert_eq!(s.floor, Some(-0.5));
        assert_eq!(s.ceiling, Some(2.6));
        assert!(s.outside(DVec3::new(0.0, 0.0, -0.7), 0.1) && !s.outside(DVec3::new(0.0, 0.0, -0.55), 0.1));
        assert!(s.outside(DVec3::new(5.0, 5.0, 2.8), 0.1) && !s.outside(DVec3::new(5.0, 5.0, 2.65), 0.1));
        // The ceiling's reflection in a glossy floor is no floor (the floor
        // at 0.02 mirrors the ceiling at 2.6 to -2.56), nor is the floor's
        // in the ceiling.
        let glossy = [horizontal(true, 0.02), horizontal(false, 2.6), horizontal(true, -2.45), horizontal(false, 5.1)];
        let s = VerticalSpan::of(&glossy, UP, &eyes).expect("a floor and a ceiling");
        assert_eq!((s.floor, s.ceiling), (Some(0.02), Some(2.6)));
        // A ceiling below a camera is no ceiling; walls alone bound nothing.
        assert_eq!(VerticalSpan::of(&[horizontal(false, 1.45)], UP, &eyes), None);
        assert_eq!(VerticalSpan::of(&[wall], UP, &eyes), None);
    }

    #[test]
    fn a_depth_map_loses_what_lies_below_the_floor() {
        let (w, h) = (64u32, 32u32);
        let pose = Pose::from_center(DMat3::from_cols(DVec3::X, -DVec3::Z, DVec3::Y).transpose(), DVec3::new(0.0, 0.0, 1.5));
        let erp = Erp::new(w, h);
        // Every pixel at 2 m: the points below the camera reach 0.5 m under the floor at 0.
        let mut depth = vec![2.0f32; (w * h) as usize];
        let mut normals = vec![[0.0, 0.0, 1.0]; depth.len()];
        depth[0] = 0.0;
        let s = VerticalSpan { up: UP, floor: Some(0.0), ceiling: None };
        let want: Vec<bool> = (0..depth.len())
            .map(|p| depth[p] > 0.0 && (pose.inverse().transform(2.0 * erp.pixel_center_bearing(p as u32 % w, p as u32 / w)).z < -0.05))
            .collect();
        let cleared = s.clear_outside(&mut depth, &mut normals, w, h, &pose, |_| 0.05);
        assert_eq!(cleared, want.iter().filter(|&&b| b).count());
        assert!(cleared > 0 && cleared < depth.len() / 2, "{cleared}");
        for (p, gone) in want.iter().enumerate() {
            assert_eq!(depth[p] == 0.0, *gone || p == 0, "pixel {p}");
            assert_eq!(normals[p] == [0.0; 3], *gone, "pixel {p}");
        }
    }
}
