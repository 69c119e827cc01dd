//! Which entries of a capture's `images/` and `masks/` are taken. Every
//! entry that is not is named with its reason (a directory, a dangling
//! link, an extension that is no image, a mask with no image), and a name
//! that an output format cannot hold is refused before any work.

use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// An entry of `images/` or `masks/` that was not taken, and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Skipped {
    pub path: PathBuf,
    pub why: String,
}

/// What an entry of a folder is, following links.
enum Entry {
    File,
    Dir,
    /// A link whose target does not exist.
    Dangling(PathBuf),
    /// A FIFO, socket or device.
    Other,
}

fn entry_kind(p: &Path) -> Result<Entry> {
    let link = std::fs::symlink_metadata(p).with_context(|| format!("{}: cannot read", p.display()))?;
    let meta = match std::fs::metadata(p) {
        Ok(m) => m,
        Err(_) if link.file_type().is_symlink() => return Ok(Entry::Dangling(std::fs::read_link(p).unwrap_or_default())),
        Err(e) => bail!("{}: cannot read: {e}", p.display()),
    };
    Ok(if meta.is_file() {
        Entry::File
    } else if meta.is_dir() {
        Entry::Dir
    } else {
        Entry::Other
    })
}

fn extension(p: &Path) -> String {
    p.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase()
}

/// The entries of `dir`, sorted, as paths whose names are UTF-8 (our
/// outputs name images by their file names, so any other is refused).
fn entries(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))? {
        let p = e.with_context(|| format!("{}: cannot list", dir.display()))?.path();
        if p.file_name().and_then(|n| n.to_str()).is_none() {
            bail!("{}: the file name is not UTF-8, which the outputs cannot hold; rename it", p.display());
        }
        out.push(p);
    }
    out.sort();
    Ok(out)
}

/// Why an entry that is no regular file cannot be taken, if it is not.
fn not_a_file(p: &Path) -> Result<Option<String>> {
    Ok(match entry_kind(p)? {
        Entry::File => None,
        Entry::Dir => Some("a directory".into()),
        Entry::Dangling(t) => Some(format!("a link to {}, which does not exist", t.display())),
        Entry::Other => Some("not a regular file".into()),
    })
}

/// A name that COLMAP's text model, `tracks.txt` and `pairs.txt` (all
/// whitespace-separated) can hold, or the reason it cannot.
pub fn check_name(path: &Path) -> Result<()> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    if let Some(c) = name.chars().find(|c| c.is_whitespace() || c.is_control()) {
        let fixed: String = name.chars().map(|c| if c.is_whitespace() || c.is_control() { '_' } else { c }).collect();
        bail!(
            "{}: the name holds {}, which COLMAP's text files and pairs.txt cannot hold (they split lines at whitespace); \
             rename it, for example to {fixed:?}",
            path.display(),
            match c {
                ' ' => "a space".to_string(),
                c => format!("{c:?}"),
            }
        );
    }
    Ok(())
}

/// The panoramas of `images/` (JPEG or PNG by extension, in any case),
/// and every other entry with its reason.
pub fn images(dir: &Path) -> Result<(Vec<PathBuf>, Vec<Skipped>)> {
    let (mut images, mut skipped) = (Vec::new(), Vec::new());
    for p in entries(dir)? {
        let why = match not_a_file(&p)? {
            Some(why) => Some(why),
            None if !matches!(extension(&p).as_str(), "jpg" | "jpeg" | "png") => {
                Some("not a JPEG or PNG by its extension (.jpg, .jpeg or .png, in any case)".into())
            }
            None => None,
        };
        match why {
            Some(why) => skipped.push(Skipped { path: p, why }),
            None => {
                check_name(&p)?;
                images.push(p);
            }
        }
    }
    Ok((images, skipped))
}

fn stem(p: &Path) -> String {
    p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

/// Each image's mask in `masks/` (a PNG of the image's stem, the
/// extension in any case), and every entry that is no image's mask.
pub fn masks(root: &Path, images: &[PathBuf]) -> Result<(Vec<Option<PathBuf>>, Vec<Skipped>)> {
    let dir = root.join("masks");
    let mut skipped = Vec::new();
    let mut taken: Vec<Option<PathBuf>> = vec![None; images.len()];
    match entry_kind(&dir) {
        Err(_) => return Ok((taken, skipped)),
        Ok(Entry::Dir) => {}
        Ok(_) => {
            skipped.push(Skipped { path: dir, why: "not a directory, so no image has a mask".into() });
            return Ok((taken, skipped));
        }
    }
    let by_stem: HashMap<String, usize> = images.iter().enumerate().map(|(i, p)| (stem(p), i)).collect();
    let lower: HashMap<String, &Path> = images.iter().map(|p| (stem(p).to_lowercase(), p.as_path())).collect();
    for p in entries(&dir)? {
        let why = match (not_a_file(&p)?, extension(&p).as_str()) {
            (Some(why), _) => Some(why),
            (None, "png") => match by_stem.get(&stem(&p)) {
                Some(&i) => {
                    if let Some(other) = &taken[i] {
                        bail!("{} and {}: two masks of {}; remove one", other.display(), p.display(), images[i].display());
                    }
                    taken[i] = Some(p.clone());
                    None
                }
                None => Some(match lower.get(&stem(&p).to_lowercase()) {
                    Some(img) => {
                        format!("no image has the stem {:?} (names are case-sensitive: {} differs in case)", stem(&p), img.display())
                    }
                    None => format!("no image has the stem {:?}", stem(&p)),
                }),
            },
            (None, "jpg" | "jpeg") => {
                Some("a mask must be a PNG: JPEG's compression turns 0 (ignore) into small values that keep the pixel".into())
            }
            (None, _) => Some("not a PNG by its extension".into()),
        };
        if let Some(why) = why {
            skipped.push(Skipped { path: p, why });
        }
    }
    Ok((taken, skipped))
}
