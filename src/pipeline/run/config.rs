//! The config file of a run: a TOML table per stage (`[scene]`, `[sfm]`,
//! `[geometry]`, `[texture]`) whose keys are that stage's long flags
//! without the dashes, read straight into the stages' `Options`. Every
//! table is checked when the file is read, so that a typo fails the run
//! before its first stage rather than an hour in.

use crate::pipeline::{geometry, options, scene, sfm, texture};
use anyhow::{bail, Context as _, Result};
use serde::{de::DeserializeOwned, Serialize};
use std::path::{Path, PathBuf};

/// Each stage's options; the defaults where the file has no table.
#[derive(Clone, Debug, Default)]
pub struct Config {
    pub scene: scene::Options,
    pub sfm: sfm::Options,
    pub geometry: geometry::Options,
    pub texture: texture::Options,
    /// The file it was read from, for the run's report.
    pub path: Option<PathBuf>,
}

const STAGES: [&str; 4] = ["scene", "sfm", "geometry", "texture"];

/// Keys `run` sets itself, from its own arguments.
const RESERVED: &[&str] = &["output", "out", "capture", "gt", "preset", "spec"];

impl Config {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read the config", path.display()))?;
        Self::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e:#}", path.display())).map(|c| Config { path: Some(path.into()), ..c })
    }

    /// A config from TOML text.
    pub fn parse(text: &str) -> Result<Self> {
        let t: toml::Table = text.parse().map_err(|e: toml::de::Error| anyhow::anyhow!("not TOML: {}", e.message()))?;
        if let Some(k) = t.keys().find(|k| !STAGES.contains(&k.as_str())) {
            bail!("[{k}] is no stage of `run` (tables: {})", STAGES.join(", "));
        }
        let c = Config {
            scene: table(&t, "scene")?,
            sfm: table(&t, "sfm")?,
            geometry: table(&t, "geometry")?,
            texture: table(&t, "texture")?,
            path: None,
        };
        c.validate()?;
        Ok(c)
    }

    /// Every stage's values, as each stage checks them when it starts.
    pub fn validate(&self) -> Result<()> {
        self.sfm.validate().context("[sfm]")?;
        self.geometry.validate().context("[geometry]")?;
        self.texture.validate().context("[texture]")
    }
}

fn table<T: DeserializeOwned + Serialize + Default>(t: &toml::Table, stage: &str) -> Result<T> {
    let Some(v) = t.get(stage) else { return Ok(T::default()) };
    let table = v.as_table().with_context(|| format!("[{stage}] must be a table of flags"))?;
    if let Some(k) = table.keys().find(|k| RESERVED.contains(&k.as_str())) {
        bail!("[{stage}] {k}: `run` sets this itself (from its own arguments); remove it");
    }
    options::from_table(table).with_context(|| format!("[{stage}]"))
}
