//! Helpers shared by the integration tests.
// Each test crate uses some of them.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// A scratch folder for one test, removed when the test passes (kept after
/// a failure, for a look at what was written).
pub struct Scratch(pub PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

impl std::ops::Deref for Scratch {
    type Target = PathBuf;
    fn deref(&self) -> &PathBuf {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for Scratch {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

/// An empty scratch folder named for the test crate (`suite`) and the test.
pub fn tmp(suite: &str, tag: &str) -> Scratch {
    let d = std::env::temp_dir().join(format!("im360-{suite}-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    Scratch(d)
}

/// A capture folder `d/cap` of `n` distinct 64x32 panoramas.
pub fn small_capture(d: &Path, n: usize) -> PathBuf {
    let cap = d.join("cap");
    std::fs::create_dir_all(cap.join("images")).unwrap();
    for k in 0..n {
        let img = image::RgbImage::from_fn(64, 32, |x, y| {
            image::Rgb([(x * 4 + k as u32 * 40) as u8, (y * 8) as u8, ((x ^ y) * 3 + k as u32) as u8])
        });
        img.save(cap.join(format!("images/p{k}.png"))).unwrap();
    }
    cap
}
