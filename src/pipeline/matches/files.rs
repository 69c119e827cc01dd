//! The match stage's files, and the key that says what they were made from.

use super::pairs::Pair;
use super::{pairs_file, stem, Options};
use crate::io::write_atomic;
use crate::pipeline::fingerprint::{self, Fingerprint};
use crate::pipeline::Context;
use crate::scene::camera::Pose;
use crate::scene::capture::Capture;
use crate::scene::matches::{PairMatches, PixelMatch};
use crate::sfm::matcher::PairResult;
use crate::sfm::tracks::{self, TrackStats};
use anyhow::Result;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The file in the output folder that says what its matches were made from.
pub const FINGERPRINT: &str = "match_fingerprint.json";

/// A pose as `two_view.json` and the reports write it (cam_from_world,
/// COLMAP's quaternion order).
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct PoseRecord {
    pub qvec_wxyz: [f64; 4],
    pub t: [f64; 3],
}

impl From<&Pose> for PoseRecord {
    fn from(p: &Pose) -> Self {
        Self { qvec_wxyz: p.quaternion_wxyz(), t: p.translation.to_array() }
    }
}

impl PoseRecord {
    pub fn pose(&self) -> Pose {
        Pose::from_wxyz(self.qvec_wxyz, self.t)
    }
}

/// One verified relative pose of `two_view.json`, which the mapper reads.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TwoView {
    pub a: String,
    pub b: String,
    pub b_from_a: PoseRecord,
    /// The matches that agree with it.
    #[serde(default)]
    pub support: usize,
    /// The cameras only turned: no translation to map from.
    #[serde(default)]
    pub pure_rotation: bool,
    #[serde(default)]
    pub second_try: bool,
}

/// A verified pair's matches, as the files and the tracks take them.
pub(super) fn verified(i: usize, j: usize, r: &PairResult) -> PairMatches {
    PairMatches { a: i, b: j, matches: r.verified() }
}

/// `matches/`, `pairs_verified.txt`, `tracks.txt` and `two_view.json`.
pub(super) fn write(
    out: &Path,
    cap: &Capture,
    verified: &[PairMatches],
    results: &[Pair],
    size: (u32, u32),
    grid: f32,
) -> Result<TrackStats> {
    // Files of an earlier run into OUT/matches would read as this run's.
    for e in std::fs::read_dir(out.join("matches"))?.flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        if n.ends_with(".txt") && n.contains("--") {
            std::fs::remove_file(e.path())?;
        }
    }
    let mut list = String::from("# verified pairs: nameA nameB matches\n");
    for p in verified {
        list.push_str(&format!("{} {} {}\n", cap.names[p.a], cap.names[p.b], p.matches.len()));
    }
    write_atomic(&out.join("pairs_verified.txt"), list.as_bytes())?;
    for p in verified {
        let path = out.join("matches").join(format!("{}--{}.txt", stem(cap, p.a), stem(cap, p.b)));
        write_pair(&path, &cap.names[p.a], &cap.names[p.b], &p.matches)?;
    }
    let (trk, stats) = tracks::build(verified, size, grid);
    let mut t = String::from("# one track per line: (image_name x y)...\n");
    for tr in &trk {
        for (k, (img, p)) in tr.observations.iter().enumerate() {
            t.push_str(&format!("{}{} {} {}", if k > 0 { " " } else { "" }, cap.names[*img], p[0], p[1]));
        }
        t.push('\n');
    }
    write_atomic(&out.join("tracks.txt"), t.as_bytes())?;
    let two_view: Vec<TwoView> = results
        .iter()
        .filter_map(|(i, j, r)| {
            Some(TwoView {
                a: cap.names[*i].clone(),
                b: cap.names[*j].clone(),
                b_from_a: (&r.pose?).into(),
                support: r.verified().len(),
                pure_rotation: r.pure_rotation,
                second_try: r.thin,
            })
        })
        .collect();
    write_atomic(&out.join("two_view.json"), serde_json::to_string_pretty(&two_view)?.as_bytes())?;
    Ok(stats)
}

fn write_pair(path: &Path, a: &str, b: &str, m: &[PixelMatch]) -> Result<()> {
    let mut s = format!("# im360-gpu matches: xA yA xB yB confidence (ERP pixels)\npair {a} {b}\n");
    for x in m {
        s.push_str(&format!("{} {} {} {} {}\n", x.a[0], x.a[1], x.b[0], x.b[1], x.confidence));
    }
    write_atomic(path, s.as_bytes())
}

/// What the outputs depend on: the capture, the options (but where the
/// pairs file is), and the pairs asked for (a pairs file by its content).
pub fn fingerprint(ctx: &Context, o: &Options, cap: &Capture) -> Result<Fingerprint> {
    let pairs = match pairs_file(o, cap) {
        Some(p) if p.is_file() => fingerprint::files_hash(&[&p])?,
        _ => o.pairs.clone().unwrap_or_else(|| "exhaustive".into()),
    };
    let options = fingerprint::options_hash(&o.result_options(), &["pairs", "matches"]);
    let mut upstream: std::collections::BTreeMap<String, String> = [("pairs".to_string(), pairs)].into();
    if let Some(dir) = &o.matches {
        upstream.insert("imported matches".into(), fingerprint::listing_hash(dir));
    }
    Ok(Fingerprint::new(ctx, cap, options, upstream))
}
