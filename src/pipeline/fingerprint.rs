//! What made a stage's outputs: the capture's images and masks (by name
//! and content), the stage's options, and the fingerprints of the outputs
//! it read. Each stage writes its fingerprint beside its outputs, last, so
//! that a stopped stage leaves them marked incomplete; `run` skips a stage only when the
//! fingerprint there is the one its inputs would make now, and a stage
//! refuses upstream outputs made from another capture.

use super::Context;
use crate::scene::capture::Capture;
use anyhow::{bail, Context as _, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The file a stage writes into its own folder of the output folder.
pub const FILE: &str = "fingerprint.json";

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fingerprint {
    /// A hash of everything below: what downstream stages and
    /// `report.json` record.
    pub id: String,
    /// A hash of the capture's images and masks, by name and content.
    pub capture: String,
    /// A hash of the options that change the stage's outputs.
    pub options: String,
    /// What else it read, by name: upstream stages' ids, or the hash of a
    /// file given instead (`gt.json`, an imported mesh or priors).
    pub upstream: BTreeMap<String, String>,
    /// False while the stage is rewriting its outputs: they stand for
    /// nothing yet, but are known to be this capture's.
    pub complete: bool,
}

use crate::digest::hex as hash_bytes;

pub fn hash(text: &str) -> String {
    hash_bytes(text.as_bytes())
}

/// The hash of files' bytes, for inputs read as files (a model, a mesh,
/// `gt.json`, a pairs list): what they hold, wherever they came from.
pub fn files_hash(paths: &[&Path]) -> Result<String> {
    let mut all = String::new();
    for p in paths {
        let bytes = std::fs::read(p).with_context(|| format!("{}: cannot read", p.display()))?;
        all.push_str(&hash_bytes(&bytes));
    }
    Ok(hash(&all))
}

/// The names, sizes and times of the files under `dir`: for a folder given
/// as an input (imported priors), too large to hash whole.
pub fn listing_hash(dir: &Path) -> String {
    let mut entries = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                todo.push(p);
            } else {
                entries.push(format!("{} {}", p.strip_prefix(dir).unwrap_or(&p).display(), crate::sfm::pair_cache::file_identity(&p)));
            }
        }
    }
    entries.sort();
    hash(&entries.join("\n"))
}

/// `options` as their serialised value without the keys that do not change
/// the outputs (`force`, how work is batched, ...).
pub fn options_hash<T: Serialize>(options: &T, ignore: &[&str]) -> String {
    let mut v = serde_json::to_value(options).unwrap_or_default();
    if let Some(m) = v.as_object_mut() {
        for k in ignore {
            m.remove(*k);
        }
    }
    hash(&v.to_string())
}

impl Fingerprint {
    pub fn new(ctx: &Context, cap: &Capture, options: String, upstream: BTreeMap<String, String>) -> Self {
        Self::of(ctx, hash(&cap.identity), options, upstream)
    }

    /// A fingerprint whose capture part is given as a hash (a generated
    /// capture's preset, before there are images). Kernels swapped in with
    /// `--wgsl-dir` count as an input, by their files' listing.
    pub fn of(ctx: &Context, capture: String, options: String, mut upstream: BTreeMap<String, String>) -> Self {
        if let Some(dir) = &ctx.gpu_options().wgsl_dir {
            upstream.insert("kernels".into(), listing_hash(dir));
        }
        let all = format!("{capture}\n{options}\n{upstream:?}");
        Fingerprint { id: hash(&all), capture, options, upstream, complete: true }
    }

    /// The fingerprint at `path`, when there is a readable one.
    pub fn read(path: &Path) -> Option<Self> {
        serde_json::from_slice(&std::fs::read(path).ok()?).ok()
    }

    /// Written last, after the outputs it stands for.
    pub fn write(&self, path: &Path) -> Result<()> {
        crate::io::write_atomic(path, serde_json::to_string_pretty(&Fingerprint { complete: true, ..self.clone() })?.as_bytes())
    }

    /// Written first, before a stage changes any output: until [`write`]
    /// ends the stage, its outputs are marked incomplete (a stopped stage
    /// leaves them so), yet still known to be this capture's.
    ///
    /// [`write`]: Fingerprint::write
    pub fn begin(&self, path: &Path) -> Result<()> {
        if let Some(dir) = path.parent() {
            crate::io::create_dir(dir)?;
        }
        crate::io::write_atomic(path, serde_json::to_string_pretty(&Fingerprint { complete: false, ..self.clone() })?.as_bytes())
    }

    /// Why outputs with fingerprint `self` do not stand for `want`: the
    /// first difference, in words, or `None` when they do.
    pub fn differs(&self, want: &Fingerprint) -> Option<String> {
        if !self.complete {
            return Some("were left incomplete by a stage that stopped or failed".into());
        }
        if self.capture != want.capture {
            return Some("were made from another capture (other images or masks)".into());
        }
        if self.options != want.options {
            return Some("were made with other options".into());
        }
        for (k, v) in &want.upstream {
            if self.upstream.get(k) != Some(v) {
                return Some(format!("were made from other {k}"));
            }
        }
        (self.id != want.id).then(|| "were made from other inputs".into())
    }
}

/// Where outputs stand against the fingerprint `want`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Standing {
    /// Made from these inputs.
    Current,
    /// No fingerprint there (no outputs, or outputs a stopped stage left).
    Missing,
    /// Made from other inputs: why.
    Stale(String),
}

pub fn standing(path: &Path, want: &Fingerprint) -> Standing {
    match Fingerprint::read(path) {
        None => Standing::Missing,
        Some(f) => f.differs(want).map_or(Standing::Current, Standing::Stale),
    }
}

/// Refuses to read upstream outputs whose fingerprint is at `path` when
/// they were made from another capture: `what` names them, `redo` says
/// how to remake them. Outputs without one (made elsewhere) are taken.
pub fn check_capture(path: &Path, cap: &Capture, what: &str, redo: &str) -> Result<()> {
    if let Some(f) = Fingerprint::read(path) {
        if f.capture != hash(&cap.identity) {
            bail!("{}: {what} made from another capture than {}; {redo}", path.display(), cap.root.display());
        }
    }
    Ok(())
}
