//! Cube faces: six 90-degree pinhole views of a panorama, ordered
//! +X, -X, +Y, -Y, +Z, -Z. Each face is a camera of the panorama's rig:
//! `X_face = R_face * X_pano`. Side faces keep the panorama's "down" (+y);
//! the +Y (floor) and -Y (ceiling) faces are the +Z view tilted down and up.

use super::Pinhole;
use glam::{DMat3, DVec3};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum CubeFace {
    PosX = 0,
    NegX = 1,
    PosY = 2,
    NegY = 3,
    PosZ = 4,
    NegZ = 5,
}

pub const CUBE_FACES: [CubeFace; 6] = [CubeFace::PosX, CubeFace::NegX, CubeFace::PosY, CubeFace::NegY, CubeFace::PosZ, CubeFace::NegZ];

impl CubeFace {
    pub fn index(self) -> usize {
        self as usize
    }

    pub fn from_index(i: usize) -> Self {
        CUBE_FACES[i]
    }

    /// Short name used in file names.
    pub fn name(self) -> &'static str {
        ["posx", "negx", "posy", "negy", "posz", "negz"][self.index()]
    }

    /// The face camera's (right, down, forward) axes in the panorama frame.
    pub fn axes(self) -> [DVec3; 3] {
        use DVec3 as V;
        match self {
            CubeFace::PosX => [V::NEG_Z, V::Y, V::X],
            CubeFace::NegX => [V::Z, V::Y, V::NEG_X],
            CubeFace::PosY => [V::X, V::NEG_Z, V::Y],
            CubeFace::NegY => [V::X, V::Z, V::NEG_Y],
            CubeFace::PosZ => [V::X, V::Y, V::Z],
            CubeFace::NegZ => [V::NEG_X, V::Y, V::NEG_Z],
        }
    }

    /// `face_from_pano`: rows are the face axes.
    pub fn rotation(self) -> DMat3 {
        let [x, y, z] = self.axes();
        DMat3::from_cols(x, y, z).transpose()
    }

    /// The face's intrinsics at `size x size` pixels.
    pub fn pinhole(size: u32) -> Pinhole {
        let h = 0.5 * size as f64;
        Pinhole { width: size, height: size, fx: h, fy: h, cx: h, cy: h }
    }

    /// Panorama-frame direction (not normalised) of continuous face pixel coordinates.
    pub fn pixel_to_dir(self, size: u32, x: f64, y: f64) -> DVec3 {
        let [ax, ay, az] = self.axes();
        let h = 0.5 * size as f64;
        let (u, v) = (x / h - 1.0, y / h - 1.0);
        ax * u + ay * v + az
    }

    /// The face a direction falls on (largest axis; ties go to the earlier
    /// face in the order x, y, z) and its continuous pixel coordinates.
    pub fn from_dir(size: u32, d: DVec3) -> (CubeFace, f64, f64) {
        let a = d.abs();
        let face = if a.x >= a.y && a.x >= a.z {
            if d.x >= 0.0 {
                CubeFace::PosX
            } else {
                CubeFace::NegX
            }
        } else if a.y >= a.z {
            if d.y >= 0.0 {
                CubeFace::PosY
            } else {
                CubeFace::NegY
            }
        } else if d.z >= 0.0 {
            CubeFace::PosZ
        } else {
            CubeFace::NegZ
        };
        let [ax, ay, az] = face.axes();
        let depth = az.dot(d);
        let h = 0.5 * size as f64;
        let x = (ax.dot(d) / depth + 1.0) * h;
        let y = (ay.dot(d) / depth + 1.0) * h;
        (face, x, y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_are_proper_and_axes_right_handed() {
        for f in CUBE_FACES {
            let r = f.rotation();
            assert!((r.determinant() - 1.0).abs() < 1e-12, "{f:?}");
            let [x, y, z] = f.axes();
            assert!((x.cross(y) - z).length() < 1e-12, "{f:?} not right-handed");
            // The optical axis is the face's named axis.
            assert!((r * z - DVec3::Z).length() < 1e-12);
        }
    }

    #[test]
    fn face_pixels_round_trip_and_centres_hit_their_axis() {
        let size = 37;
        for f in CUBE_FACES {
            let c = f.pixel_to_dir(size, 18.5, 18.5).normalize();
            assert!((c - f.axes()[2]).length() < 1e-12);
            for &(x, y) in &[(0.5, 0.5), (36.5, 0.5), (10.25, 30.0), (18.5, 18.5)] {
                let (g, u, v) = CubeFace::from_dir(size, f.pixel_to_dir(size, x, y) * 2.5);
                assert_eq!(g, f);
                assert!((u - x).abs() < 1e-9 && (v - y).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn faces_agree_with_the_pinhole_model() {
        let size = 64;
        let cam = CubeFace::pinhole(size);
        for f in CUBE_FACES {
            let d = f.pixel_to_dir(size, 5.5, 40.5);
            let (x, y) = cam.project(f.rotation() * d).unwrap();
            assert!((x - 5.5).abs() < 1e-9 && (y - 40.5).abs() < 1e-9);
        }
    }

    #[test]
    fn neighbouring_faces_share_edges() {
        // The top edge of +Z (looking up) meets the -Y face's bottom edge.
        let d = CubeFace::PosZ.pixel_to_dir(64, 32.0, 0.0);
        let (g, _, y) = CubeFace::from_dir(64, d * (1.0 + 1e-9) + DVec3::NEG_Y * 1e-6);
        assert_eq!(g, CubeFace::NegY);
        assert!((y - 64.0).abs() < 1e-3);
        // The floor face's top edge borders +Z.
        let d = CubeFace::PosY.pixel_to_dir(64, 32.0, 0.0);
        assert!(d.z > 0.99 && d.y > 0.99);
    }
}
