//! COLMAP text models (`cameras.txt`, `images.txt`, `points3D.txt`) with
//! `EQUIRECTANGULAR` cameras, as COLMAP 4.1+ and pycolmap 4.x read them.
//! Poses are `cam_from_world` with quaternions (w, x, y, z).

use crate::camera::Pose;
use anyhow::{bail, Context, Result};
use std::fmt::Write;
use std::path::Path;

#[derive(Clone, Debug)]
pub struct ColmapImage {
    pub id: u32,
    pub camera_id: u32,
    pub name: String,
    pub pose: Pose,
}

#[derive(Clone, Debug, Default)]
pub struct ColmapModel {
    /// `(camera_id, width, height)`; all cameras are `EQUIRECTANGULAR`.
    pub cameras: Vec<(u32, u32, u32)>,
    pub images: Vec<ColmapImage>,
}

pub fn write_text(dir: &Path, m: &ColmapModel) -> Result<()> {
    crate::io::create_dir(dir)?;
    let mut cams = String::from("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    for (id, w, h) in &m.cameras {
        writeln!(cams, "{id} EQUIRECTANGULAR {w} {h}").unwrap();
    }
    let mut imgs = String::from(
        "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n",
    );
    for im in &m.images {
        let q = im.pose.quaternion_wxyz();
        let t = im.pose.translation;
        writeln!(imgs, "{} {} {} {} {} {} {} {} {} {}\n", im.id, q[0], q[1], q[2], q[3], t.x, t.y, t.z, im.camera_id, im.name).unwrap();
    }
    crate::io::write_atomic(&dir.join("cameras.txt"), cams.as_bytes())?;
    crate::io::write_atomic(&dir.join("images.txt"), imgs.as_bytes())?;
    crate::io::write_atomic(
        &dir.join("points3D.txt"),
        b"# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n",
    )?;
    Ok(())
}

/// Read `images.txt` (and `cameras.txt` when present) from a model folder.
pub fn read_text(dir: &Path) -> Result<ColmapModel> {
    let images_txt = dir.join("images.txt");
    if !images_txt.is_file() {
        bail!("{}: no images.txt; expected a COLMAP text model folder (cameras.txt, images.txt, points3D.txt)", dir.display());
    }
    let text = std::fs::read_to_string(&images_txt).with_context(|| format!("{}: cannot read", images_txt.display()))?;
    let mut m = ColmapModel::default();
    let mut expect_points = false;
    for (n, line) in text.lines().enumerate() {
        if line.starts_with('#') {
            continue;
        }
        if expect_points {
            expect_points = false;
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        let w: Vec<&str> = line.split_whitespace().collect();
        let bad = || anyhow::anyhow!("{}:{}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", images_txt.display(), n + 1);
        if w.len() < 10 {
            return Err(bad());
        }
        let f = |i: usize| w[i].parse::<f64>().map_err(|_| bad());
        let pose = Pose::from_wxyz([f(1)?, f(2)?, f(3)?, f(4)?], [f(5)?, f(6)?, f(7)?]);
        m.images.push(ColmapImage {
            id: w[0].parse().map_err(|_| bad())?,
            camera_id: w[8].parse().map_err(|_| bad())?,
            name: w[9..].join(" "),
            pose,
        });
        expect_points = true;
    }
    if let Ok(cams) = std::fs::read_to_string(dir.join("cameras.txt")) {
        for line in cams.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()) {
            let w: Vec<&str> = line.split_whitespace().collect();
            if w.len() >= 4 {
                if let (Ok(id), Ok(wd), Ok(ht)) = (w[0].parse(), w[2].parse(), w[3].parse()) {
                    m.cameras.push((id, wd, ht));
                }
            }
        }
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DMat3, DVec3};

    #[test]
    fn text_model_round_trips() {
        let dir = std::env::temp_dir().join(format!("im360-colmap-{}", std::process::id()));
        let pose = Pose::from_center(DMat3::from_rotation_y(0.7), DVec3::new(1.0, -1.5, 2.0));
        let m = ColmapModel {
            cameras: vec![(1, 1024, 512)],
            images: vec![ColmapImage { id: 1, camera_id: 1, name: "pano 000.png".into(), pose }],
        };
        write_text(&dir, &m).unwrap();
        let r = read_text(&dir).unwrap();
        assert_eq!(r.cameras, vec![(1, 1024, 512)]);
        assert_eq!(r.images[0].name, "pano 000.png");
        assert!(r.images[0].pose.rotation_angle_to(&pose) < 1e-9);
        assert!((r.images[0].pose.translation - pose.translation).length() < 1e-9);
        let cams = std::fs::read_to_string(dir.join("cameras.txt")).unwrap();
        assert!(cams.contains("1 EQUIRECTANGULAR 1024 512"));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
