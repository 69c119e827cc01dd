//! COLMAP text models (`cameras.txt`, `images.txt`, `points3D.txt`) with
//! `EQUIRECTANGULAR` cameras, as COLMAP 4.1+ and pycolmap 4.x read them.
//! Poses are `cam_from_world` with quaternions (w, x, y, z).

use crate::scene::camera::Pose;
use crate::scene::colmap::{CameraModel, ColmapCamera, ColmapFrame, ColmapImage, ColmapModel, ColmapPoint, ColmapRig};
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;

pub fn write_text(dir: &Path, m: &ColmapModel) -> Result<()> {
    crate::io::create_dir(dir)?;
    let mut cams = String::from("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    for c in &m.cameras {
        let (id, w, h) = (c.id, c.width, c.height);
        match c.model {
            // COLMAP's EQUIRECTANGULAR model carries its size again as its two params.
            CameraModel::Equirectangular => writeln!(cams, "{id} EQUIRECTANGULAR {w} {h} {w} {h}").unwrap(),
            CameraModel::Pinhole { fx, fy, cx, cy } => writeln!(cams, "{id} PINHOLE {w} {h} {fx} {fy} {cx} {cy}").unwrap(),
        }
    }
    let mut imgs = String::from(
        "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n",
    );
    for im in &m.images {
        let q = im.pose.quaternion_wxyz();
        let t = im.pose.translation;
        writeln!(imgs, "{} {} {} {} {} {} {} {} {} {}", im.id, q[0], q[1], q[2], q[3], t.x, t.y, t.z, im.camera_id, im.name).unwrap();
        let line: Vec<String> =
            im.points2d.iter().map(|(xy, p)| format!("{} {} {}", xy[0], xy[1], p.map_or(-1, |k| k as i64 + 1))).collect();
        writeln!(imgs, "{}", line.join(" ")).unwrap();
    }
    let mut pts = format!(
        "# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n# Number of points: {}\n",
        m.points.len()
    );
    for (k, p) in m.points.iter().enumerate() {
        write!(pts, "{} {} {} {} {} {} {} {}", k + 1, p.xyz[0], p.xyz[1], p.xyz[2], p.rgb[0], p.rgb[1], p.rgb[2], p.error).unwrap();
        for &(i, j) in &p.track {
            let im = m.images.get(i).with_context(|| format!("point {} observed by image index {i}, past the model's images", k + 1))?;
            match im.points2d.get(j) {
                Some((_, Some(q))) if *q == k => {}
                _ => bail!("point {} lists image {} keypoint {j}, which does not point back to it", k + 1, im.id),
            }
            write!(pts, " {} {}", im.id, j).unwrap();
        }
        pts.push('\n');
    }
    crate::io::write_atomic(&dir.join("cameras.txt"), cams.as_bytes())?;
    crate::io::write_atomic(&dir.join("images.txt"), imgs.as_bytes())?;
    crate::io::write_atomic(&dir.join("points3D.txt"), pts.as_bytes())?;
    Ok(())
}

/// `rigs.txt` and `frames.txt` beside a model `write_text` wrote.
pub fn write_rigs(dir: &Path, rigs: &[ColmapRig], frames: &[ColmapFrame]) -> Result<()> {
    let pose = |p: &Pose| {
        let (q, t) = (p.quaternion_wxyz(), p.translation);
        format!("{} {} {} {} {} {} {}", q[0], q[1], q[2], q[3], t.x, t.y, t.z)
    };
    let mut r = format!(
        "# Rig calib list with one line of data per calib:\n#   RIG_ID, NUM_SENSORS, REF_SENSOR_TYPE, REF_SENSOR_ID, SENSORS[] as (SENSOR_TYPE, SENSOR_ID, HAS_POSE, [QW, QX, QY, QZ, TX, TY, TZ])\n# Number of rigs: {}\n",
        rigs.len()
    );
    for rig in rigs {
        write!(r, "{} {} CAMERA {}", rig.id, rig.sensors.len() + 1, rig.ref_camera).unwrap();
        for (cam, p) in &rig.sensors {
            write!(r, " CAMERA {cam} 1 {}", pose(p)).unwrap();
        }
        r.push('\n');
    }
    let mut f = format!(
        "# Frame list with one line of data per frame:\n#   FRAME_ID, RIG_ID, RIG_FROM_WORLD[QW, QX, QY, QZ, TX, TY, TZ], NUM_DATA_IDS, DATA_IDS[] as (SENSOR_TYPE, SENSOR_ID, DATA_ID)\n# Number of frames: {}\n",
        frames.len()
    );
    for fr in frames {
        write!(f, "{} {} {} {}", fr.id, fr.rig_id, pose(&fr.rig_from_world), fr.images.len()).unwrap();
        for (cam, img) in &fr.images {
            write!(f, " CAMERA {cam} {img}").unwrap();
        }
        f.push('\n');
    }
    crate::io::write_atomic(&dir.join("rigs.txt"), r.as_bytes())?;
    crate::io::write_atomic(&dir.join("frames.txt"), f.as_bytes())
}

/// Read a text model folder: `images.txt`, with `cameras.txt` and
/// `points3D.txt` when present. Without `points3D.txt` the model has no
/// points, and its keypoints refer to none.
pub fn read_text(dir: &Path) -> Result<ColmapModel> {
    read_model(dir, true)
}

/// `read_text` without the keypoints and points: the cameras and poses
/// alone (scoring poses needs no more, and a flaw in the points of a model
/// from elsewhere does not stop it).
pub fn read_poses(dir: &Path) -> Result<ColmapModel> {
    read_model(dir, false)
}

fn read_model(dir: &Path, with_points: bool) -> Result<ColmapModel> {
    let images_txt = dir.join("images.txt");
    if !images_txt.is_file() {
        bail!("{}: no images.txt; expected a COLMAP text model folder (cameras.txt, images.txt, points3D.txt)", dir.display());
    }
    let (mut images, refs) = read_images(&images_txt, with_points)?;
    let points_txt = dir.join("points3D.txt");
    let mut points = vec![];
    if with_points && points_txt.is_file() {
        let index;
        (points, index) = read_points(&points_txt, &images)?;
        link_keypoints(&mut images, &refs, &index, &images_txt)?;
        check_tracks(&images, &points, &points_txt)?;
    }
    Ok(ColmapModel { cameras: read_cameras(&dir.join("cameras.txt")), images, points })
}

/// Each keypoint that names a point: `(image, keypoint, POINT3D_ID, line of images.txt)`.
type KeypointRefs = Vec<(usize, usize, u64, usize)>;

fn read_images(path: &Path, keypoints: bool) -> Result<(Vec<ColmapImage>, KeypointRefs)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let (mut images, mut refs) = (Vec::<ColmapImage>::new(), KeypointRefs::new());
    let mut expect_points = false;
    for (n, line) in text.lines().enumerate() {
        if line.starts_with('#') {
            continue;
        }
        if expect_points {
            expect_points = false;
            let k = images.len() - 1;
            if keypoints {
                images[k].points2d = read_keypoints(line, n + 1, path, |j, id| refs.push((k, j, id, n + 1)))?;
            }
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        let w: Vec<&str> = line.split_whitespace().collect();
        let bad = || anyhow::anyhow!("{}:{}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", path.display(), n + 1);
        if w.len() < 10 {
            return Err(bad());
        }
        let f = |i: usize| w[i].parse::<f64>().map_err(|_| bad());
        let pose = Pose::from_wxyz([f(1)?, f(2)?, f(3)?, f(4)?], [f(5)?, f(6)?, f(7)?]);
        let id = w[0].parse().map_err(|_| bad())?;
        if images.iter().any(|im| im.id == id) {
            bail!("{}:{}: image {id} is listed twice", path.display(), n + 1);
        }
        images.push(ColmapImage { id, camera_id: w[8].parse().map_err(|_| bad())?, name: w[9..].join(" "), pose, points2d: vec![] });
        expect_points = true;
    }
    Ok((images, refs))
}

/// One POINTS2D line: `X Y POINT3D_ID` triples, -1 (or 2^64 - 1, as some
/// writers put it) for a keypoint with no point; `refer(keypoint, id)`
/// hears of every other one.
fn read_keypoints(line: &str, n: usize, path: &Path, mut refer: impl FnMut(usize, u64)) -> Result<Vec<([f64; 2], Option<usize>)>> {
    let w: Vec<&str> = line.split_whitespace().collect();
    let bad = || anyhow::anyhow!("{}:{n}: expected POINTS2D as X Y POINT3D_ID triples", path.display());
    if !w.len().is_multiple_of(3) {
        return Err(bad());
    }
    let mut out = Vec::with_capacity(w.len() / 3);
    for (j, t) in w.chunks_exact(3).enumerate() {
        let xy = [finite(t[0]).ok_or_else(bad)?, finite(t[1]).ok_or_else(bad)?];
        match (t[2].parse::<i64>(), t[2].parse::<u64>()) {
            (Ok(-1), _) | (_, Ok(u64::MAX)) => {}
            (Ok(id), _) if id >= 0 => refer(j, id as u64),
            _ => return Err(bad()),
        }
        out.push((xy, None));
    }
    Ok(out)
}

/// `points3D.txt`, with tracks as indices into `images`; and each POINT3D_ID's index.
fn read_points(path: &Path, images: &[ColmapImage]) -> Result<(Vec<ColmapPoint>, BTreeMap<u64, usize>)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let image_of: BTreeMap<u32, usize> = images.iter().enumerate().map(|(k, im)| (im.id, k)).collect();
    let (mut points, mut index) = (vec![], BTreeMap::new());
    for (n, line) in text.lines().enumerate() {
        if line.starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let w: Vec<&str> = line.split_whitespace().collect();
        let bad =
            || anyhow::anyhow!("{}:{}: expected POINT3D_ID X Y Z R G B ERROR then (IMAGE_ID POINT2D_IDX) pairs", path.display(), n + 1);
        if w.len() < 8 || !(w.len() - 8).is_multiple_of(2) {
            return Err(bad());
        }
        let f = |i: usize| finite(w[i]).ok_or_else(bad);
        let c = |i: usize| w[i].parse::<u8>().map_err(|_| bad());
        let mut track = vec![];
        for o in w[8..].chunks_exact(2) {
            let id: u32 = o[0].parse().map_err(|_| bad())?;
            let image = *image_of.get(&id).with_context(|| format!("{}:{}: image {id} is not in images.txt", path.display(), n + 1))?;
            let j: usize = o[1].parse().map_err(|_| bad())?;
            if j >= images[image].points2d.len() {
                bail!("{}:{}: image {id} has no keypoint {j} in images.txt", path.display(), n + 1);
            }
            track.push((image, j));
        }
        let id: u64 = w[0].parse().map_err(|_| bad())?;
        if index.insert(id, points.len()).is_some() {
            bail!("{}:{}: point {id} is listed twice", path.display(), n + 1);
        }
        points.push(ColmapPoint { xyz: [f(1)?, f(2)?, f(3)?], rgb: [c(4)?, c(5)?, c(6)?], error: f(7)?, track });
    }
    Ok((points, index))
}

/// A finite number, or `None`.
fn finite(s: &str) -> Option<f64> {
    s.parse::<f64>().ok().filter(|v| v.is_finite())
}

/// Keypoints pointed at their points' indices.
fn link_keypoints(images: &mut [ColmapImage], refs: &KeypointRefs, index: &BTreeMap<u64, usize>, path: &Path) -> Result<()> {
    for &(k, j, id, n) in refs {
        let p = *index
            .get(&id)
            .with_context(|| format!("{}:{n}: keypoint {j} refers to point {id}, which points3D.txt does not list", path.display()))?;
        images[k].points2d[j].1 = Some(p);
    }
    Ok(())
}

/// Every track's keypoints name its point back, as `write_text` demands.
fn check_tracks(images: &[ColmapImage], points: &[ColmapPoint], path: &Path) -> Result<()> {
    for (p, point) in points.iter().enumerate() {
        for &(i, j) in &point.track {
            if images[i].points2d[j].1 != Some(p) {
                bail!("{}: a point's track lists image {} keypoint {j}, which names another point", path.display(), images[i].id);
            }
        }
    }
    Ok(())
}

/// `cameras.txt`, when present; lines it cannot read are left out (a
/// model's images name their camera, and a missing one is an error there).
fn read_cameras(path: &Path) -> Vec<ColmapCamera> {
    let Ok(text) = std::fs::read_to_string(path) else { return vec![] };
    let mut cameras = vec![];
    for line in text.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()) {
        let w: Vec<&str> = line.split_whitespace().collect();
        if w.len() >= 4 {
            if let (Ok(id), Ok(wd), Ok(ht)) = (w[0].parse(), w[2].parse(), w[3].parse()) {
                let p: Vec<f64> = w[4..].iter().filter_map(|v| v.parse().ok()).collect();
                let model = match (w[1], p.as_slice()) {
                    ("PINHOLE", [fx, fy, cx, cy]) => CameraModel::Pinhole { fx: *fx, fy: *fy, cx: *cx, cy: *cy },
                    _ => CameraModel::Equirectangular,
                };
                cameras.push(ColmapCamera { id, width: wd, height: ht, model });
            }
        }
    }
    cameras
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
            cameras: vec![ColmapCamera::erp(1, 1024, 512)],
            images: vec![ColmapImage {
                id: 1,
                camera_id: 1,
                name: "pano 000.png".into(),
                pose,
                points2d: vec![([10.5, 20.5], Some(0)), ([3.0, 4.0], None)],
            }],
            points: vec![ColmapPoint { xyz: [1.0, 2.0, 3.0], rgb: [9, 8, 7], error: 0.5, track: vec![(0, 0)] }],
        };
        write_text(&dir, &m).unwrap();
        let r = read_text(&dir).unwrap();
        assert_eq!(r.cameras, vec![ColmapCamera::erp(1, 1024, 512)]);
        assert_eq!(r.images[0].name, "pano 000.png");
        assert!(r.images[0].pose.rotation_angle_to(&pose) < 1e-9);
        assert!((r.images[0].pose.translation - pose.translation).length() < 1e-9);
        let cams = std::fs::read_to_string(dir.join("cameras.txt")).unwrap();
        assert!(cams.contains("1 EQUIRECTANGULAR 1024 512 1024 512"));
        let imgs = std::fs::read_to_string(dir.join("images.txt")).unwrap();
        assert!(imgs.contains("\n10.5 20.5 1 3 4 -1\n"), "{imgs}");
        let pts = std::fs::read_to_string(dir.join("points3D.txt")).unwrap();
        assert!(pts.contains("\n1 1 2 3 9 8 7 0.5 1 0\n"), "{pts}");
        assert_eq!(r.images[0].points2d, m.images[0].points2d);
        assert_eq!(r.points.len(), 1);
        let (p, q) = (&r.points[0], &m.points[0]);
        assert_eq!((p.xyz, p.rgb, p.error, &p.track), (q.xyz, q.rgb, q.error, &q.track));
        // A track that names a keypoint not pointing back is refused.
        let mut bad = m.clone();
        bad.points[0].track = vec![(0, 1)];
        assert!(write_text(&dir, &bad).is_err());
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn points_are_optional_and_bad_references_are_named() {
        let dir = std::env::temp_dir().join(format!("im360-colmap-refs-{}", std::process::id()));
        crate::io::create_dir(&dir).unwrap();
        let images = "1 1 0 0 0 0 0 0 1 a.png\n5 6 -1 1.5 2.5 7\n";
        std::fs::write(dir.join("images.txt"), images).unwrap();
        let m = read_text(&dir).unwrap();
        assert!(m.points.is_empty());
        assert_eq!(m.images[0].points2d, vec![([5.0, 6.0], None), ([1.5, 2.5], None)]);
        std::fs::write(dir.join("points3D.txt"), "3 0 0 1 1 2 3 0.1 1 1\n").unwrap();
        let e = format!("{:#}", read_text(&dir).unwrap_err());
        assert!(e.contains("images.txt:2") && e.contains("point 7"), "{e}");
        std::fs::write(dir.join("points3D.txt"), "7 0 0 1 1 2 3 0.1 1 4\n").unwrap();
        let e = format!("{:#}", read_text(&dir).unwrap_err());
        assert!(e.contains("points3D.txt:1") && e.contains("no keypoint 4"), "{e}");
        // An empty points3D.txt lists no point either; the poses alone still read.
        std::fs::write(dir.join("points3D.txt"), "").unwrap();
        assert!(format!("{:#}", read_text(&dir).unwrap_err()).contains("point 7"));
        assert_eq!(read_poses(&dir).unwrap().images[0].points2d, vec![]);
        std::fs::write(dir.join("points3D.txt"), "7 0 0 1 1 2 3 0.1 1 1\n").unwrap();
        let m = read_text(&dir).unwrap();
        assert_eq!(m.images[0].points2d[1].1, Some(0));
        assert_eq!(m.points[0].track, vec![(0, 1)]);
        std::fs::write(dir.join("images.txt"), "1 1 0 0 0 0 0 0 1 a.png\n5 6\n").unwrap();
        let e = format!("{:#}", read_text(&dir).unwrap_err());
        assert!(e.contains("images.txt:2") && e.contains("triples"), "{e}");
        // 2^64 - 1 is no point too; an image listed twice is refused.
        std::fs::write(dir.join("images.txt"), "1 1 0 0 0 0 0 0 1 a.png\n5 6 18446744073709551615 1.5 2.5 7\n").unwrap();
        assert_eq!(read_text(&dir).unwrap().images[0].points2d[0].1, None);
        std::fs::write(dir.join("images.txt"), "1 1 0 0 0 0 0 0 1 a.png\n\n1 1 0 0 0 0 0 0 1 b.png\n\n").unwrap();
        let e = format!("{:#}", read_poses(&dir).unwrap_err());
        assert!(e.contains("images.txt:3") && e.contains("listed twice"), "{e}");
        // A track whose keypoint names another point.
        std::fs::write(dir.join("images.txt"), "1 1 0 0 0 0 0 0 1 a.png\n5 6 8 1.5 2.5 7\n").unwrap();
        std::fs::write(dir.join("points3D.txt"), "7 0 0 1 1 2 3 0.1 1 0\n8 0 0 1 1 2 3 0.1 1 0\n").unwrap();
        assert!(format!("{:#}", read_text(&dir).unwrap_err()).contains("names another point"));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
