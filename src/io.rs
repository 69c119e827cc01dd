//! Output files are written atomically: to a temporary file beside the
//! target, then renamed, so an interrupted run never leaves a half file.

use anyhow::{Context, Result};
use std::path::Path;

pub fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create output directory", dir.display()))?;
    Ok(())
}

/// The temporary twin of `path` that [`write_atomic`] writes first:
/// `.NAME.tmp-HOST-PID`, so that processes on several machines sharing one
/// output folder (shards) never take each other's.
fn temporary(path: &Path) -> std::path::PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}{}", this_process()))
}

/// `.tmp-HOST-PID` of this process.
fn this_process() -> String {
    format!("{TMP_MARK}{}-{}", host(), std::process::id())
}

fn host() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most `buf.len()` bytes into `buf`.
    let ok = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } == 0;
    let name = if ok {
        String::from_utf8_lossy(&buf[..buf.iter().position(|&b| b == 0).unwrap_or(buf.len())]).into_owned()
    } else {
        String::new()
    };
    name.replace(['-', '/', '.'], "_")
}

/// What names a temporary file (`.NAME.tmp-PID`).
const TMP_MARK: &str = ".tmp-";

/// Writes `path` whole or not at all: a failed write (a full disk, a file
/// size limit) removes its temporary file and leaves an earlier `path` as it was.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temporary(path);
    let written =
        std::fs::write(&tmp, bytes).with_context(|| format!("{}: cannot write ({} bytes)", path.display(), bytes.len())).and_then(|()| {
            if crate::faults::armed() {
                crate::faults::point(&format!("write:{}", path.file_name().unwrap_or_default().to_string_lossy()));
            }
            std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot move {} into place", path.display(), tmp.display()))
        });
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// An output folder's directories before a command, so that a command
/// that fails or is refused can take back the empty folders it made and
/// the temporary files it left: it leaves the folder as it found it, but
/// for complete outputs.
pub struct Tidy {
    root: std::path::PathBuf,
    dirs: std::collections::HashSet<std::path::PathBuf>,
}

impl Tidy {
    pub fn snapshot(root: &Path) -> Self {
        let dirs = walk(root).into_iter().filter(|(_, is_dir)| *is_dir).map(|(p, _)| p).collect();
        Tidy { root: root.to_path_buf(), dirs }
    }

    /// Removes this process's temporary files, then the folders made since
    /// the snapshot that are empty, deepest first.
    pub fn undo(&self) {
        let mine = this_process();
        let mut made = Vec::new();
        for (p, is_dir) in walk(&self.root) {
            if is_dir && !self.dirs.contains(&p) {
                made.push(p);
            } else if !is_dir && p.file_name().is_some_and(|n| n.to_string_lossy().ends_with(&mine)) {
                let _ = std::fs::remove_file(&p);
            }
        }
        made.sort_by_key(|p| std::cmp::Reverse(p.components().count()));
        for d in made {
            // Fails, as it should, where the folder holds anything.
            let _ = std::fs::remove_dir(&d);
        }
    }
}

/// Removes the temporary files under `root` that a killed process of this
/// machine left (`.NAME.tmp-HOST-PID` whose PID runs no longer): a write
/// that never reached its rename. Other machines' are left alone; so is
/// everything where `/proc` does not say which processes run.
pub fn sweep_stale_temporaries(root: &Path) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let ours = format!("{TMP_MARK}{}-", host());
    for (p, is_dir) in walk(root) {
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let pid = name.rsplit_once(&ours).and_then(|(_, pid)| pid.parse::<u32>().ok());
        if let (false, Some(pid)) = (is_dir, pid) {
            if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
                let _ = std::fs::remove_file(&p);
            }
        }
    }
}

/// Every entry under `root` (with `root`), and whether it is a directory (links are not followed).
fn walk(root: &Path) -> Vec<(std::path::PathBuf, bool)> {
    let mut out = Vec::new();
    if !root.is_dir() {
        return out;
    }
    let mut todo = vec![root.to_path_buf()];
    while let Some(d) = todo.pop() {
        out.push((d.clone(), true));
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            match e.file_type() {
                Ok(t) if t.is_dir() => todo.push(e.path()),
                _ => out.push((e.path(), false)),
            }
        }
    }
    out
}

pub fn save_png(path: &Path, img: &image::RgbaImage) -> Result<()> {
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .with_context(|| format!("{}: cannot encode PNG", path.display()))?;
    write_atomic(path, &bytes)
}
