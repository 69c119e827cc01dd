//! A levelled panorama's height above the floor, from the points it sees
//! below it. Two reconstructions of the same camera (the map, and one pair
//! triangulated at unit baseline) measure that height in their own units,
//! so their ratio is the scale between them even when they share no
//! points: on `apartment` the corridor pairs that join its two halves share
//! 2 to 7 triangulated points with the map, too few for a scale, but both
//! see the corridor floor.

/// Rays at least this far below the horizon count as looking at the floor.
pub const MIN_DOWN_DEG: f64 = 20.0;

/// Vertical drop (along +y, down in the camera frame of DESIGN.md) of a
/// point in camera coordinates, when it lies `MIN_DOWN_DEG` or more below
/// the horizon.
pub fn drop_below(x_cam: glam::DVec3) -> Option<f64> {
    let n = x_cam.length();
    (n > 0.0 && x_cam.y / n > MIN_DOWN_DEG.to_radians().sin()).then_some(x_cam.y)
}

/// The floor's height below the camera: the densest cluster of drops
/// (within 4% of each other), furniture and wall bases being scattered
/// above it and mistriangulated points anywhere. `None` with fewer than 8
/// drops in the cluster, or when it holds under a quarter of them.
pub fn height(drops: &[f64]) -> Option<f64> {
    let mut d: Vec<f64> = drops.iter().copied().filter(|x| x.is_finite() && *x > 0.0).collect();
    d.sort_by(|a, b| a.total_cmp(b));
    let mut best = (0usize, 0usize); // (start, count)
    let mut end = 0;
    for start in 0..d.len() {
        end = end.max(start);
        while end < d.len() && d[end] <= d[start] * 1.04 {
            end += 1;
        }
        if end - start > best.1 {
            best = (start, end - start);
        }
    }
    let (start, count) = best;
    if count < 8 || (count as f64) < 0.25 * d.len() as f64 {
        return None;
    }
    Some(d[start + count / 2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    #[test]
    fn the_floor_is_the_densest_drop() {
        // 30 floor points at 1.5 m (+-1%), 20 scattered above, 3 wild ones.
        let mut drops: Vec<f64> = (0..30).map(|k| 1.5 * (1.0 + 0.01 * ((k % 7) as f64 - 3.0) / 3.0)).collect();
        drops.extend((0..20).map(|k| 0.2 + 0.06 * k as f64));
        drops.extend([3.9, 5.0, -1.0]);
        let h = height(&drops).expect("floor");
        assert!((h - 1.5).abs() < 0.02, "{h}");
        // The same scaled: the height scales with it.
        let scaled: Vec<f64> = drops.iter().map(|x| 0.3 * x).collect();
        assert!((height(&scaled).unwrap() / h - 0.3).abs() < 1e-9);
    }

    #[test]
    fn no_floor_without_a_cluster() {
        assert_eq!(height(&[]), None);
        assert_eq!(height(&(0..40).map(|k| 0.1 * 1.1f64.powi(k)).collect::<Vec<_>>()), None);
        assert_eq!(height(&[1.0; 5]), None);
    }

    #[test]
    fn only_rays_below_the_horizon_drop() {
        assert_eq!(drop_below(DVec3::new(0.0, 1.5, 0.2)), Some(1.5));
        assert_eq!(drop_below(DVec3::new(3.0, 0.5, 0.0)), None); // 9.5 degrees down
        assert_eq!(drop_below(DVec3::new(0.0, -1.0, 0.0)), None); // the ceiling
        assert_eq!(drop_below(DVec3::ZERO), None);
    }
}
