//! Each stage of a run: ran or skipped, its time and memory, and its own
//! report. A skipped stage keeps the figures of the run that made its
//! outputs, so a report rewritten by a later run still says what each
//! stage cost.

use crate::memory;
use crate::pipeline::fingerprint::{self, Fingerprint, Standing};
use anyhow::{Context as _, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Ran,
    Skipped,
}

/// Where a stage's figures were measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Measured {
    #[serde(rename = "this run")]
    ThisRun,
    /// A skipped stage's figures, carried from the run that made its outputs.
    #[serde(rename = "an earlier run")]
    EarlierRun,
}

#[derive(Clone, Debug, Serialize)]
pub struct StageReport {
    pub name: &'static str,
    pub status: Status,
    pub seconds: f64,
    pub peak_rss_bytes: Option<u64>,
    /// Resident memory when the stage began, after freed heap went back.
    pub start_rss_bytes: Option<u64>,
    /// Null for a skipped stage that no earlier report measured.
    pub measured_in: Option<Measured>,
    /// The fingerprint of the stage's outputs: what made them.
    pub fingerprint: String,
    /// Whether the outputs there were taken as they were (made from these
    /// inputs by an earlier run), rather than made by this one.
    pub reused: bool,
    /// The stage's own report.json (null where it writes none here).
    pub report: serde_json::Value,
}

/// A stage as an earlier `report.json` holds it.
#[derive(Deserialize)]
struct Earlier {
    name: String,
    seconds: f64,
    peak_rss_bytes: Option<u64>,
    start_rss_bytes: Option<u64>,
    measured_in: Option<Measured>,
}

#[derive(Deserialize)]
struct EarlierReport {
    /// Read entry by entry: one that does not parse loses only its own figures.
    stages: Vec<serde_json::Value>,
}

struct Step {
    name: &'static str,
    fingerprint: String,
    ran: bool,
    seconds: f64,
    peak_rss: Option<u64>,
    start_rss: Option<u64>,
    report: Option<PathBuf>,
}

/// A stage's outputs as a run finds them.
pub(super) struct Stage<'a> {
    /// Its fingerprint's file.
    pub path: &'a Path,
    /// The fingerprint its inputs make now.
    pub want: &'a Fingerprint,
    /// Whether its outputs' files are all there.
    pub present: bool,
    /// Its own report, for `report.json`.
    pub report: Option<PathBuf>,
}

pub(super) struct Steps {
    done: Vec<Step>,
    count: usize,
    force: bool,
    started: Instant,
}

impl Steps {
    pub fn new(count: usize, force: bool, started: Instant) -> Self {
        Self { done: Vec::new(), count, force, started }
    }

    /// Runs `f` unless the stage's outputs are there (`present`) and its
    /// fingerprint at `path` is `want` (and not forced), measuring it; says
    /// why outputs that are there are redone.
    pub fn step(&mut self, name: &'static str, stage: Stage, f: &mut dyn FnMut() -> Result<()>) -> Result<()> {
        let t0 = Instant::now();
        let standing = fingerprint::standing(stage.path, stage.want);
        let ran = self.force || !stage.present || standing != Standing::Current;
        if !self.force && stage.present {
            match &standing {
                Standing::Stale(why) => log::warn!("{name}: the outputs {why}: redoing"),
                Standing::Missing => {
                    log::warn!("{name}: the outputs there have no fingerprint (a stopped stage, or an older version made them): redoing")
                }
                Standing::Current => {}
            }
        }
        let k = self.done.len() + 1;
        // Each stage's peak stands on what the earlier ones still hold, not
        // on what they freed.
        memory::release_freed_heap();
        let windowed = memory::reset_peak_rss();
        let start_rss = memory::rss();
        if ran {
            log::info!("== [{k}/{}] {name} ({:.0} s into the run)", self.count, self.started.elapsed().as_secs_f64());
            f().with_context(|| format!("`run` stopped in its {name} stage (run it again to resume there)"))?;
        } else {
            log::info!("== [{k}/{}] {name}: outputs made from these inputs, reused (--force redoes it)", self.count);
        }
        let peak_rss = if ran && windowed { memory::peak_rss() } else { None };
        let start_rss = if ran { start_rss } else { None };
        let (fingerprint, report) = (stage.want.id.clone(), stage.report);
        self.done.push(Step { name, fingerprint, ran, seconds: t0.elapsed().as_secs_f64(), peak_rss, start_rss, report });
        Ok(())
    }

    /// Every stage's figures, a skipped one's carried from `previous`.
    pub fn reports(&self, previous: &Path) -> Vec<StageReport> {
        let earlier: Vec<Earlier> = std::fs::read_to_string(previous)
            .ok()
            .and_then(|t| serde_json::from_str::<EarlierReport>(&t).ok())
            .map_or_else(Vec::new, |r| r.stages.into_iter().filter_map(|v| serde_json::from_value(v).ok()).collect());
        self.done
            .iter()
            .map(|s| {
                let before = (!s.ran).then(|| earlier.iter().find(|p| p.name == s.name && p.measured_in.is_some())).flatten();
                StageReport {
                    name: s.name,
                    status: if s.ran { Status::Ran } else { Status::Skipped },
                    seconds: before.map_or(s.seconds, |p| p.seconds),
                    peak_rss_bytes: before.map_or(s.peak_rss, |p| p.peak_rss_bytes),
                    start_rss_bytes: before.map_or(s.start_rss, |p| p.start_rss_bytes),
                    measured_in: if s.ran { Some(Measured::ThisRun) } else { before.map(|_| Measured::EarlierRun) },
                    fingerprint: s.fingerprint.clone(),
                    reused: !s.ran,
                    report: read_json(s.report.as_deref()),
                }
            })
            .collect()
    }
}

fn read_json(path: Option<&Path>) -> serde_json::Value {
    path.and_then(|p| std::fs::read_to_string(p).ok()).and_then(|t| serde_json::from_str(&t).ok()).unwrap_or(serde_json::Value::Null)
}
