//! Triangulation on bearings: the point nearest to every observing ray
//! (least squares over perpendicular distances), accepted only with enough
//! parallax, in front of every camera along its full ray, and within an
//! angular error bound. For panoramas "in front" means a positive depth
//! along the bearing, wherever on the sphere it points.

use crate::scene::camera::Pose;
use glam::{DMat3, DVec3};

/// One observation: the camera (`cam_from_world`) and the unit bearing it saw.
#[derive(Clone, Copy, Debug)]
pub struct Observation {
    pub pose: Pose,
    pub bearing: DVec3,
}

#[derive(Clone, Copy, Debug)]
pub struct TriangulationOptions {
    /// Least angle between any two rays at the point, degrees.
    pub min_angle_deg: f64,
    /// Largest angle between an observed bearing and the point's direction, degrees.
    pub max_error_deg: f64,
}

impl Default for TriangulationOptions {
    fn default() -> Self {
        Self { min_angle_deg: 1.5, max_error_deg: 1.0 }
    }
}

/// Why a track did not give a point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rejected {
    TooFewViews,
    Degenerate,
    LowParallax,
    BehindCamera,
    LargeError,
}

/// Angle in degrees between the observed bearing and the direction to `x`.
pub fn angular_error_deg(o: &Observation, x: DVec3) -> f64 {
    o.pose.transform(x).angle_between(o.bearing).to_degrees()
}

/// Least-squares point of the rays: `sum_i (I - d_i d_i^T)(x - c_i) = 0`.
pub fn nearest_point(obs: &[Observation]) -> Option<DVec3> {
    let mut a = DMat3::ZERO;
    let mut b = DVec3::ZERO;
    for o in obs {
        let d = (o.pose.rotation.transpose() * o.bearing).normalize();
        let c = o.pose.center();
        let p = DMat3::IDENTITY - DMat3::from_cols(d * d.x, d * d.y, d * d.z);
        a += p;
        b += p * c;
    }
    if a.determinant().abs() < 1e-12 {
        return None;
    }
    Some(a.inverse() * b)
}

/// Triangulate one track, or say why not.
pub fn triangulate(obs: &[Observation], o: &TriangulationOptions) -> Result<DVec3, Rejected> {
    if obs.len() < 2 {
        return Err(Rejected::TooFewViews);
    }
    let x = nearest_point(obs).ok_or(Rejected::Degenerate)?;
    // Parallax: the widest angle between two rays at the point.
    let dirs: Vec<DVec3> = obs.iter().map(|v| (x - v.pose.center()).normalize_or_zero()).collect();
    let mut widest = 0.0f64;
    for i in 0..dirs.len() {
        for j in i + 1..dirs.len() {
            widest = widest.max(dirs[i].angle_between(dirs[j]));
        }
    }
    if widest.to_degrees() < o.min_angle_deg {
        return Err(Rejected::LowParallax);
    }
    for v in obs {
        if v.pose.transform(x).dot(v.bearing) <= 0.0 {
            return Err(Rejected::BehindCamera);
        }
    }
    if obs.iter().any(|v| angular_error_deg(v, x) > o.max_error_deg) {
        return Err(Rejected::LargeError);
    }
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangulates_with_checks() {
        let a = Pose::IDENTITY;
        let b = Pose::from_center(DMat3::from_rotation_y(0.8), DVec3::new(1.5, 0.0, 0.2));
        let x = DVec3::new(-0.7, 0.4, -2.5); // behind camera a's forward axis: fine for a panorama
        let obs =
            [Observation { pose: a, bearing: a.transform(x).normalize() }, Observation { pose: b, bearing: b.transform(x).normalize() }];
        let o = TriangulationOptions::default();
        assert!((triangulate(&obs, &o).unwrap() - x).length() < 1e-9);
        // The same bearing pointed the other way is behind the camera.
        let flipped = [obs[0], Observation { bearing: -obs[1].bearing, ..obs[1] }];
        assert!(triangulate(&flipped, &o).is_err());
        // A far point has too little parallax.
        let far = DVec3::new(0.0, 0.0, 500.0);
        let obs_far = [
            Observation { pose: a, bearing: a.transform(far).normalize() },
            Observation { pose: b, bearing: b.transform(far).normalize() },
        ];
        assert_eq!(triangulate(&obs_far, &o), Err(Rejected::LowParallax));
        assert_eq!(triangulate(&obs[..1], &o), Err(Rejected::TooFewViews));
    }
}
