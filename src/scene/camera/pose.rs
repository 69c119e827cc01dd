//! Rigid poses, always `cam_from_world`: `X_c = R X_w + t`.
//! Quaternions are (w, x, y, z), as in COLMAP's text format.

use glam::{DMat3, DQuat, DVec3};

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Pose {
    pub rotation: DMat3,
    pub translation: DVec3,
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    pub const IDENTITY: Pose = Pose { rotation: DMat3::IDENTITY, translation: DVec3::ZERO };

    pub fn new(rotation: DMat3, translation: DVec3) -> Self {
        Self { rotation, translation }
    }

    /// From COLMAP's `QW QX QY QZ TX TY TZ`. The quaternion is normalised.
    pub fn from_wxyz(q: [f64; 4], t: [f64; 3]) -> Self {
        let q = DQuat::from_xyzw(q[1], q[2], q[3], q[0]).normalize();
        Self { rotation: DMat3::from_quat(q), translation: DVec3::from_array(t) }
    }

    /// The rotation as (w, x, y, z) with w >= 0, so the sign is canonical.
    pub fn quaternion_wxyz(&self) -> [f64; 4] {
        let q = DQuat::from_mat3(&self.rotation).normalize();
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        [s * q.w, s * q.x, s * q.y, s * q.z]
    }

    /// A camera placed at `center` in the world, with `cam_from_world` rotation `rotation`.
    pub fn from_center(rotation: DMat3, center: DVec3) -> Self {
        Self { rotation, translation: -(rotation * center) }
    }

    /// The camera centre in world coordinates, `-R^T t`.
    pub fn center(&self) -> DVec3 {
        -(self.rotation.transpose() * self.translation)
    }

    pub fn transform(&self, x_world: DVec3) -> DVec3 {
        self.rotation * x_world + self.translation
    }

    /// `cam_from_world` as three f32 rows `(R row k, t_k)`: the pose layout
    /// the kernels read (`Camera` in `wgsl/ba_linearize.wgsl`, `Pose` in
    /// `wgsl/p3p_score.wgsl`).
    pub fn gpu_rows(&self) -> [f32; 12] {
        let r = self.rotation.transpose(); // columns of R^T are the rows of R
        let t = self.translation;
        let mut m = [0f32; 12];
        for (k, (row, tk)) in [(r.x_axis, t.x), (r.y_axis, t.y), (r.z_axis, t.z)].into_iter().enumerate() {
            m[4 * k..4 * k + 4].copy_from_slice(&[row.x as f32, row.y as f32, row.z as f32, tk as f32]);
        }
        m
    }

    /// `world_from_cam`.
    pub fn inverse(&self) -> Pose {
        let rt = self.rotation.transpose();
        Pose { rotation: rt, translation: -(rt * self.translation) }
    }

    /// `self * other`: apply `other` first. For `a_from_b * b_from_c = a_from_c`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose { rotation: self.rotation * other.rotation, translation: self.rotation * other.translation + self.translation }
    }

    /// Angle of the relative rotation to `other`, in radians. From the
    /// quaternion with atan2, which stays exact near zero where acos of the
    /// trace loses half the digits.
    pub fn rotation_angle_to(&self, other: &Pose) -> f64 {
        let q = DQuat::from_mat3(&(self.rotation.transpose() * other.rotation));
        2.0 * q.xyz().length().atan2(q.w.abs())
    }

    /// How far apart two relative poses are, degrees: the larger of the
    /// rotation between them and the angle between their translation
    /// directions (the two-view error the pose AUC also uses).
    pub fn relative_pose_difference_deg(&self, other: &Pose) -> f64 {
        self.rotation_angle_to(other).to_degrees().max(self.translation.angle_between(other.translation).to_degrees())
    }

    /// How far this pose's rotation turns the camera's vertical axis (y),
    /// radians. Panoramas are captured upright (a tripod, or a camera that
    /// levels its output), so between two of them this stays small; a
    /// relative pose that turns the vertical over is the twisted-pair
    /// solution of an essential matrix whose points cheirality could not
    /// tell apart (all near the epipoles, down a corridor).
    pub fn tilt(&self) -> f64 {
        (self.rotation * DVec3::Y).angle_between(DVec3::Y)
    }
}

/// `b_from_a` of two `cam_from_world` poses: the relative pose that takes
/// camera `a`'s frame to camera `b`'s.
pub fn relative(a: &Pose, b: &Pose) -> Pose {
    b.compose(&a.inverse())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_pose() -> Pose {
        let q = DQuat::from_axis_angle(DVec3::new(0.3, -1.0, 0.2).normalize(), 2.1);
        Pose::new(DMat3::from_quat(q), DVec3::new(0.5, -2.0, 3.0))
    }

    #[test]
    fn tilt_ignores_yaw_and_sees_roll_and_pitch() {
        let yaw = Pose::new(DMat3::from_rotation_y(2.5), DVec3::X);
        assert!(yaw.tilt() < 1e-12);
        let roll = Pose::new(DMat3::from_rotation_z(0.3) * DMat3::from_rotation_y(1.0), DVec3::ZERO);
        assert!((roll.tilt() - 0.3).abs() < 1e-12);
        // A twisted pair about a horizontal baseline turns the camera over.
        let twisted = Pose::new(DMat3::from_axis_angle(DVec3::X, std::f64::consts::PI), DVec3::ZERO);
        assert!((twisted.tilt() - std::f64::consts::PI).abs() < 1e-9);
    }

    #[test]
    fn quaternion_round_trip_is_wxyz() {
        let p = sample_pose();
        let q = p.quaternion_wxyz();
        assert!(q[0] >= 0.0);
        let back = Pose::from_wxyz(q, p.translation.to_array());
        assert!(p.rotation_angle_to(&back) < 1e-9);
        // A rotation of 90 degrees about z is (cos 45, 0, 0, sin 45) in (w, x, y, z).
        let rz = Pose::new(DMat3::from_rotation_z(std::f64::consts::FRAC_PI_2), DVec3::ZERO);
        let q = rz.quaternion_wxyz();
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((q[0] - h).abs() < 1e-12 && (q[3] - h).abs() < 1e-12 && q[1].abs() < 1e-12);
    }

    #[test]
    fn inverse_compose_and_center() {
        let p = sample_pose();
        let id = p.compose(&p.inverse());
        assert!(id.rotation_angle_to(&Pose::IDENTITY) < 1e-12 && id.translation.length() < 1e-12);
        // The centre maps to the camera origin.
        assert!(p.transform(p.center()).length() < 1e-12);
        let c = DVec3::new(1.0, 2.0, 3.0);
        assert!((Pose::from_center(p.rotation, c).center() - c).length() < 1e-12);
    }
}
