//! Each pair's matching outcome, written as soon as the pair is matched, so
//! that an interrupted `match` (and the `sfm` or `run` around it) picks up
//! at the next pair: on a Matterport-scale capture matching is the hour of
//! the pipeline, and a stop near its end would otherwise redo all of it.
//!
//! An entry is valid for the options it was made with (the cache's key, in
//! `key.txt`: another key empties the cache) and for the two images it was
//! made from (their identities, stored in the entry: an image replaced or
//! re-masked since is matched again, and images added to a capture leave the
//! other pairs' entries valid). Entries are compact binary (postcard: floats
//! as their bits, so a resumed run equals an uninterrupted one exactly),
//! each written atomically.

use super::matcher::PairResult;
use crate::io::write_atomic;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// Bumped when `PairResult` or the matcher changes what a pair gives.
const FORMAT: u32 = 2;

#[derive(serde::Serialize, serde::Deserialize)]
struct Entry {
    images: [String; 2],
    result: PairResult,
}

pub struct PairCache {
    dir: PathBuf,
}

impl PairCache {
    /// The cache in `dir` for results made under `key` (the options that
    /// change a pair's outcome). With `fresh`, or when the cache was made
    /// under another key, its entries are removed first. Also returns how
    /// many entries it holds.
    pub fn open(dir: &Path, key: &str, fresh: bool) -> Result<(Self, usize)> {
        crate::io::create_dir(dir)?;
        let key = format!("im360-gpu pair cache, format {FORMAT}, version {}\n{key}\n", env!("CARGO_PKG_VERSION"));
        let key_path = dir.join("key.txt");
        let same = std::fs::read_to_string(&key_path).is_ok_and(|k| k == key);
        let cache = Self { dir: dir.to_path_buf() };
        if fresh || !same {
            if !fresh && key_path.is_file() {
                log::info!("{}: made with other matching options; matching every pair again", dir.display());
            }
            for e in cache.entries()? {
                std::fs::remove_file(&e).with_context(|| format!("{}: cannot remove", e.display()))?;
            }
            write_atomic(&key_path, key.as_bytes())?;
        }
        let n = cache.entries()?.len();
        Ok((cache, n))
    }

    fn entries(&self) -> Result<Vec<PathBuf>> {
        let read = std::fs::read_dir(&self.dir).with_context(|| format!("{}: cannot list", self.dir.display()))?;
        let mut out: Vec<PathBuf> =
            read.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "bin") && p.is_file()).collect();
        out.sort();
        Ok(out)
    }

    fn path(&self, a: &str, b: &str) -> PathBuf {
        self.dir.join(format!("{a}--{b}.bin"))
    }

    /// The pair's result, when an entry made from these two images is there.
    /// An entry that does not read (another build's, a damaged disk) is a
    /// miss: the pair is matched again.
    pub fn get(&self, a: &str, b: &str, images: &[String; 2]) -> Option<PairResult> {
        let path = self.path(a, b);
        let bytes = std::fs::read(&path).ok()?;
        match postcard::from_bytes::<Entry>(&bytes) {
            Ok(e) if &e.images == images => Some(e.result),
            Ok(_) => {
                log::info!("{}: an image of the pair changed; matching it again", path.display());
                None
            }
            Err(err) => {
                log::warn!("{}: unreadable ({err}); matching the pair again", path.display());
                None
            }
        }
    }

    pub fn put(&self, a: &str, b: &str, images: &[String; 2], result: &PairResult) -> Result<()> {
        let entry = Entry { images: images.clone(), result: result.clone() };
        let bytes = postcard::to_stdvec(&entry).context("pair cache: encoding an entry")?;
        write_atomic(&self.path(a, b), &bytes)
    }
}

/// What identifies an image file's content for the cache without reading
/// it: its name, length and modification time (as `make` would; the name
/// and not the path, so that a capture moved with `mv` keeps its cache).
pub fn file_identity(path: &Path) -> String {
    let name = path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
    match std::fs::metadata(path) {
        Ok(m) => {
            let modified = m.modified().ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok()).map_or(0, |d| d.as_nanos());
            format!("{name} {} {modified}", m.len())
        }
        Err(_) => format!("{name} missing"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Pose;
    use crate::sfm::external::PixelMatch;

    fn result(seed: f32) -> PairResult {
        PairResult {
            sparse: (0..5).map(|k| PixelMatch { a: [seed + k as f32 / 3.0, 1.1], b: [2.0, seed.sqrt()], confidence: 0.7 }).collect(),
            pose: Some(Pose::new(glam::DMat3::from_rotation_y(seed as f64 / 7.0), glam::DVec3::new(0.1, -0.2, seed as f64).normalize())),
            sparse_verified: vec![true, false, true, true, false],
            planar: true,
            chosen: Some(0),
            ..Default::default()
        }
    }

    #[test]
    fn entries_read_back_bit_for_bit_and_only_for_their_key_and_images() {
        let dir = std::env::temp_dir().join(format!("im360-pair-cache-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let ids = ["a.png 10 1".to_string(), "b.png 20 2".to_string()];
        let (c, n) = PairCache::open(&dir, "ratio 0.8", false).unwrap();
        assert_eq!(n, 0);
        assert!(c.get("a", "b", &ids).is_none());
        let r = result(std::f32::consts::PI);
        c.put("a", "b", &ids, &r).unwrap();
        let back = c.get("a", "b", &ids).expect("the entry");
        assert_eq!(back.sparse, r.sparse);
        assert_eq!(
            back.pose.unwrap().rotation.to_cols_array().map(f64::to_bits),
            r.pose.unwrap().rotation.to_cols_array().map(f64::to_bits)
        );
        assert_eq!((back.sparse_verified, back.planar, back.chosen), (r.sparse_verified.clone(), true, Some(0)));
        // Another image behind a name: a miss.
        assert!(c.get("a", "b", &[ids[0].clone(), "b.png 20 3".into()]).is_none());
        // A damaged entry: a miss, not an error.
        std::fs::write(dir.join("a--c.bin"), [1u8, 2, 3]).unwrap();
        assert!(c.get("a", "c", &ids).is_none());
        // Reopened with the same key, the entries stay; with another, or
        // fresh, they go.
        assert_eq!(PairCache::open(&dir, "ratio 0.8", false).unwrap().1, 2);
        let (c, n) = PairCache::open(&dir, "ratio 0.7", false).unwrap();
        assert_eq!(n, 0);
        c.put("a", "b", &ids, &r).unwrap();
        assert_eq!(PairCache::open(&dir, "ratio 0.7", true).unwrap().1, 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
