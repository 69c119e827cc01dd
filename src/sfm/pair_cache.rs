//! Outcomes written as soon as they are made, so that an interrupted
//! `match` (and the `sfm` or `run` around it) picks up where it stopped: on
//! a Matterport-scale capture matching is the hour of the pipeline, and a
//! stop near its end would otherwise redo all of it. Two caches share this:
//! each pair's matching outcome (`PairCache`), and each image's features
//! (`FeatureCache`: extraction is minutes on a large capture, and every
//! run, even one whose pairs are all cached, needs them).
//!
//! An entry is valid for the options it was made with (the cache's key, in
//! `key.txt`: another key empties the cache) and for the images it was
//! made from (their identities, stored in the entry: an image replaced or
//! re-masked since is done again, and images added to a capture leave the
//! other entries valid). Entries are compact binary (postcard: floats as
//! their bits, so a resumed run equals an uninterrupted one exactly), each
//! written atomically.

use super::features::Features;
use super::matcher::PairResult;
use crate::io::write_atomic;
use anyhow::{Context, Result};
use serde::{de::DeserializeOwned, Serialize};
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

/// Bumped when `PairResult` or the matcher changes what a pair gives.
const PAIR_FORMAT: u32 = 6;
/// Bumped when `Features` or the extractor changes what an image gives.
const FEATURE_FORMAT: u32 = 1;

/// An entry as read; written as `EntryRef`, the same encoding by reference
/// (postcard writes a slice and a `Vec` alike), so storing needs no copy.
#[derive(serde::Deserialize)]
struct Entry<T> {
    images: Vec<String>,
    value: T,
}

#[derive(serde::Serialize)]
struct EntryRef<'a, T> {
    images: &'a [String],
    value: &'a T,
}

/// How a cache is opened.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Keep the entries made under the same key; another key empties it.
    Reuse,
    /// Empty it.
    Fresh,
    /// Written by several jobs at once (`match --shard`): keep the entries
    /// of the same key, and refuse a cache of another key rather than empty it.
    Shared,
}

impl Mode {
    pub fn fresh(fresh: bool) -> Self {
        if fresh {
            Mode::Fresh
        } else {
            Mode::Reuse
        }
    }
}

/// A directory of entries of `T`, one file per name.
pub struct Cache<T> {
    dir: PathBuf,
    _entries: PhantomData<T>,
}

impl<T: Serialize + DeserializeOwned> Cache<T> {
    /// The cache in `dir` for entries of `kind` (its name in messages and
    /// key) made under `key` (the options that change an entry). With
    /// `fresh`, or when the cache was made under another key, its entries
    /// are removed first. Also returns how many entries it holds.
    fn open_kind(dir: &Path, kind: &str, format: u32, key: &str, mode: Mode) -> Result<(Self, usize)> {
        crate::io::create_dir(dir)?;
        let key = format!("im360-gpu {kind} cache, format {format}, version {}\n{key}\n", env!("CARGO_PKG_VERSION"));
        let key_path = dir.join("key.txt");
        let old = std::fs::read_to_string(&key_path).ok();
        let same = old.as_deref() == Some(key.as_str());
        let cache = Self { dir: dir.to_path_buf(), _entries: PhantomData };
        if mode == Mode::Shared && !same {
            // Another job may be writing entries under the right key right
            // now: removing entries here could remove its work.
            let n = cache.entries()?.len();
            if n > 0 || old.is_some() {
                anyhow::bail!(
                    "{}: holds {n} {kind} entries made with other options or on another device ({}); a shard never empties a \
                     shared cache, so remove the folder (or run once without --shard and with --fresh) before starting the shards",
                    dir.display(),
                    key_path.display()
                );
            }
            write_atomic(&key_path, key.as_bytes())?;
        }
        if mode == Mode::Fresh || (mode == Mode::Reuse && !same) {
            let fresh = mode == Mode::Fresh;
            if !fresh && key_path.is_file() {
                log::info!("{}: made with other options; every {kind} is done again", dir.display());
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

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.bin"))
    }

    /// The entry `name`, when one made from these images is there. An
    /// entry that does not read (another build's, a damaged disk) is a
    /// miss: it is made again.
    pub fn get_named(&self, name: &str, images: &[String]) -> Option<T> {
        let path = self.path(name);
        let bytes = std::fs::read(&path).ok()?;
        match postcard::from_bytes::<Entry<T>>(&bytes) {
            Ok(e) if e.images == images => Some(e.value),
            Ok(_) => {
                log::info!("{}: an image changed since; it is done again", path.display());
                None
            }
            Err(err) => {
                log::warn!("{}: unreadable ({err}); it is done again", path.display());
                None
            }
        }
    }

    pub fn put_named(&self, name: &str, images: &[String], value: &T) -> Result<()> {
        let bytes =
            postcard::to_stdvec(&EntryRef { images, value }).with_context(|| format!("{}: encoding an entry", self.dir.display()))?;
        write_atomic(&self.path(name), &bytes)
    }
}

/// Each pair's matching outcome, named `a--b` by the images' stems.
pub struct PairCache(Cache<PairResult>);

impl PairCache {
    pub fn open(dir: &Path, key: &str, mode: Mode) -> Result<(Self, usize)> {
        Cache::open_kind(dir, "pair", PAIR_FORMAT, key, mode).map(|(c, n)| (Self(c), n))
    }

    /// The pair's result, when an entry made from these two images is there.
    pub fn get(&self, a: &str, b: &str, images: &[String; 2]) -> Option<PairResult> {
        self.0.get_named(&format!("{a}--{b}"), images)
    }

    pub fn put(&self, a: &str, b: &str, images: &[String; 2], result: &PairResult) -> Result<()> {
        self.0.put_named(&format!("{a}--{b}"), images, result)
    }
}

/// Each image's features, named by its stem.
pub struct FeatureCache(Cache<Features>);

impl FeatureCache {
    pub fn open(dir: &Path, key: &str, mode: Mode) -> Result<(Self, usize)> {
        Cache::open_kind(dir, "feature", FEATURE_FORMAT, key, mode).map(|(c, n)| (Self(c), n))
    }

    pub fn get(&self, stem: &str, image: &str) -> Option<Features> {
        self.0.get_named(stem, &[image.to_string()])
    }

    pub fn put(&self, stem: &str, image: &str, f: &Features) -> Result<()> {
        self.0.put_named(stem, &[image.to_string()], f)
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
    use crate::scene::camera::Pose;
    use crate::scene::matches::PixelMatch;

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
        let (c, n) = PairCache::open(&dir, "ratio 0.8", Mode::Reuse).unwrap();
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
        assert_eq!(PairCache::open(&dir, "ratio 0.8", Mode::Reuse).unwrap().1, 2);
        let (c, n) = PairCache::open(&dir, "ratio 0.7", Mode::Reuse).unwrap();
        assert_eq!(n, 0);
        c.put("a", "b", &ids, &r).unwrap();
        assert_eq!(PairCache::open(&dir, "ratio 0.7", Mode::Fresh).unwrap().1, 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_shared_cache_keeps_its_entries_and_refuses_another_key_without_emptying() {
        let dir = std::env::temp_dir().join(format!("im360-shared-cache-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let ids = ["a.png 10 1".to_string(), "b.png 20 2".to_string()];
        // Shards open a new folder one after another (or at once): each keeps the others' entries.
        let (c, _) = PairCache::open(&dir, "ratio 0.8", Mode::Shared).unwrap();
        c.put("a", "b", &ids, &result(1.0)).unwrap();
        let (c, n) = PairCache::open(&dir, "ratio 0.8", Mode::Shared).unwrap();
        assert_eq!(n, 1);
        c.put("a", "c", &ids, &result(2.0)).unwrap();
        let e = PairCache::open(&dir, "ratio 0.7", Mode::Shared).err().expect("another key is refused").to_string();
        assert!(e.contains("2 pair entries") && e.contains("remove the folder"), "{e}");
        assert_eq!(PairCache::open(&dir, "ratio 0.8", Mode::Reuse).unwrap().1, 2, "the refusal removed nothing");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn features_read_back_exactly_and_only_for_their_image() {
        use crate::sfm::features::Feature;
        let dir = std::env::temp_dir().join(format!("im360-feature-cache-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let f = Features {
            width: 64,
            height: 32,
            features: vec![Feature {
                x: 1.0 / 3.0,
                y: 7.5,
                bearing: [0.6, -0.0, 0.8],
                scale: 2.25,
                angle: -1.0,
                face: 5,
                octave: 2,
                response: 1e-3,
            }],
            descriptors: crate::sfm::matching::Descriptors { bytes: (0..128).map(|k| (k * 7) as u8).collect() },
        };
        let (c, n) = FeatureCache::open(&dir, "contrast 0.01", Mode::Reuse).unwrap();
        assert_eq!(n, 0);
        c.put("pano_000", "pano_000.png 10 1", &f).unwrap();
        let back = c.get("pano_000", "pano_000.png 10 1").expect("the entry");
        assert_eq!((back.width, back.height, &back.features, &back.descriptors), (64, 32, &f.features, &f.descriptors));
        assert!(c.get("pano_000", "pano_000.png 10 2").is_none(), "another image behind the name");
        assert_eq!(FeatureCache::open(&dir, "contrast 0.02", Mode::Reuse).unwrap().1, 0, "other options empty it");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
