//! `gt.json`: ground-truth poses, `cam_from_world`, as DESIGN.md fixes it:
//! `{"images": [{"name", "R": 3x3 (rows), "t": [3]}], "test": [...]}`.

use crate::scene::camera::Pose;
use anyhow::{bail, Context, Result};
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GtImage {
    pub name: String,
    #[serde(rename = "R")]
    pub r: [[f64; 3]; 3],
    pub t: [f64; 3],
    /// Any JSON scalar (datasets write room ids as strings or integers);
    /// kept as its text, so `3` and `"3"` name one room.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "room_id")]
    pub room: Option<String>,
}

fn room_id<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
    use serde_json::Value;
    match Value::deserialize(d)? {
        Value::Null => Ok(None),
        Value::String(s) => Ok(Some(s)),
        Value::Number(n) => Ok(Some(n.to_string())),
        Value::Bool(b) => Ok(Some(b.to_string())),
        other => Err(serde::de::Error::custom(format!("room must be a string or a number, not {other}"))),
    }
}

impl GtImage {
    pub fn new(name: &str, pose: &Pose, room: Option<String>) -> Self {
        let m = pose.rotation.transpose(); // columns of the transpose are the rows
        Self {
            name: name.to_string(),
            r: [m.x_axis.to_array(), m.y_axis.to_array(), m.z_axis.to_array()],
            t: pose.translation.to_array(),
            room,
        }
    }

    pub fn pose(&self) -> Pose {
        let rows = self.r.map(DVec3::from_array);
        Pose::new(DMat3::from_cols(rows[0], rows[1], rows[2]).transpose(), DVec3::from_array(self.t))
    }
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct GroundTruth {
    pub images: Vec<GtImage>,
    #[serde(default)]
    pub test: Vec<GtImage>,
}

impl GroundTruth {
    pub fn load(path: &Path) -> Result<Self> {
        super::check_input_file(path)?;
        let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let gt: GroundTruth = serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: not a valid gt.json: {e}", path.display()))?;
        for im in gt.images.iter().chain(&gt.test) {
            let p = im.pose();
            let err = (p.rotation * p.rotation.transpose() - DMat3::IDENTITY).to_cols_array().iter().fold(0.0f64, |a, b| a.max(b.abs()));
            if err > 1e-6 || (p.rotation.determinant() - 1.0).abs() > 1e-6 {
                bail!("{}: image {:?}: R is not a rotation matrix", path.display(), im.name);
            }
        }
        Ok(gt)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        crate::io::write_atomic(path, serde_json::to_string_pretty(self)?.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_rows() {
        let pose = Pose::new(DMat3::from_rotation_z(0.3), DVec3::new(1.0, 2.0, 3.0));
        let g = GtImage::new("a", &pose, None);
        assert!((g.r[0][1] - pose.rotation.y_axis.x).abs() < 1e-15, "R[0][1] is row 0, column 1");
        assert!(g.pose().rotation_angle_to(&pose) < 1e-12);
    }

    #[test]
    fn a_room_id_is_any_scalar_and_a_list_is_refused_by_name() {
        let image = |room: &str| format!(r#"{{"images": [{{"name": "a.png", "R": [[1,0,0],[0,1,0],[0,0,1]], "t": [0,0,0]{room}}}]}}"#);
        let room = |text: String| serde_json::from_str::<GroundTruth>(&text).map(|g| g.images[0].room.clone());
        assert_eq!(room(image(r#", "room": "kitchen""#)).unwrap().as_deref(), Some("kitchen"));
        assert_eq!(room(image(r#", "room": 3"#)).unwrap().as_deref(), Some("3"));
        assert_eq!(room(image(r#", "room": null"#)).unwrap(), None);
        assert_eq!(room(image("")).unwrap(), None);
        let e = room(image(r#", "room": [1]"#)).unwrap_err().to_string();
        assert!(e.contains("room must be a string or a number"), "{e}");
    }
}
