//! Scene specs: rooms as axis-aligned rectangles on the floor plan (metres,
//! world x and z; world y points down, as the camera's does), doorways
//! between rooms that face each other across one wall's thickness, and the
//! knobs that make a capture hard: sparse views, plain walls, occluders.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    pub name: String,
    #[serde(default = "defaults::seed")]
    pub seed: u64,
    /// ERP width in pixels (height is half).
    #[serde(default = "defaults::width")]
    pub width: u32,
    /// Supersampling per axis (2 gives 4 rays per pixel).
    #[serde(default = "defaults::supersample")]
    pub supersample: u32,
    #[serde(default = "defaults::ceiling_height")]
    pub ceiling_height: f32,
    /// Training panoramas per square metre of floor (the paper's datasets: 0.23).
    #[serde(default = "defaults::views_per_m2")]
    pub views_per_m2: f32,
    #[serde(default = "defaults::min_views_per_room")]
    pub min_views_per_room: u32,
    /// Held-out test views, as a fraction of the training views.
    #[serde(default = "defaults::test_fraction")]
    pub test_fraction: f32,
    /// Furniture boxes per square metre.
    #[serde(default = "defaults::furniture_density")]
    pub furniture_density: f32,
    #[serde(default)]
    pub materials: MaterialMix,
    pub rooms: Vec<RoomSpec>,
    #[serde(default)]
    pub doors: Vec<DoorSpec>,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialMix {
    /// Amplitude of the value noise on walls and ceilings (0.02 = 2%).
    #[serde(default = "defaults::wall_noise")]
    pub wall_noise: f32,
    /// Floor kinds, cycled over rooms: "wood", "tiles" or "plain".
    #[serde(default = "defaults::floors")]
    pub floors: Vec<String>,
    /// Framed pictures per room.
    #[serde(default = "defaults::pictures")]
    pub pictures_per_room: u32,
    /// Rugs in rooms larger than this many square metres.
    #[serde(default = "defaults::rug_area")]
    pub rug_min_area: f32,
    /// Specular strength of glossy surfaces (tiles, table tops).
    #[serde(default = "defaults::gloss")]
    pub gloss: f32,
}

impl Default for MaterialMix {
    fn default() -> Self {
        Self {
            wall_noise: defaults::wall_noise(),
            floors: defaults::floors(),
            pictures_per_room: defaults::pictures(),
            rug_min_area: defaults::rug_area(),
            gloss: defaults::gloss(),
        }
    }
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RoomSpec {
    pub name: String,
    /// Minimum corner `[x, z]` of the floor rectangle.
    pub min: [f32; 2],
    /// Size `[x, z]` in metres.
    pub size: [f32; 2],
    /// Rooms named "corridor..." get no furniture.
    #[serde(default)]
    pub furnished: Option<bool>,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DoorSpec {
    pub a: String,
    pub b: String,
    #[serde(default = "defaults::door_width")]
    pub width: f32,
    #[serde(default = "defaults::door_height")]
    pub height: f32,
    /// Position of the door centre along the shared wall, 0..1 of the overlap.
    #[serde(default = "defaults::door_at")]
    pub at: f32,
}

mod defaults {
    pub fn seed() -> u64 {
        1
    }
    pub fn width() -> u32 {
        1024
    }
    pub fn supersample() -> u32 {
        2
    }
    pub fn ceiling_height() -> f32 {
        2.7
    }
    pub fn views_per_m2() -> f32 {
        0.23
    }
    pub fn min_views_per_room() -> u32 {
        2
    }
    pub fn test_fraction() -> f32 {
        0.2
    }
    pub fn furniture_density() -> f32 {
        0.12
    }
    pub fn wall_noise() -> f32 {
        0.02
    }
    pub fn floors() -> Vec<String> {
        vec!["wood".into(), "tiles".into()]
    }
    pub fn pictures() -> u32 {
        1
    }
    pub fn rug_area() -> f32 {
        12.0
    }
    pub fn gloss() -> f32 {
        0.35
    }
    pub fn door_width() -> f32 {
        0.9
    }
    pub fn door_height() -> f32 {
        2.1
    }
    pub fn door_at() -> f32 {
        0.5
    }
}

/// The presets shipped in `scenes/`, embedded so they work from any directory.
pub const PRESETS: &[(&str, &str)] = &[
    ("tiny", include_str!("../../scenes/tiny.toml")),
    ("apartment", include_str!("../../scenes/apartment.toml")),
    ("office", include_str!("../../scenes/office.toml")),
    ("corridor8", include_str!("../../scenes/corridor8.toml")),
    ("corridor16", include_str!("../../scenes/corridor16.toml")),
    ("corridor32", include_str!("../../scenes/corridor32.toml")),
    ("corridor64", include_str!("../../scenes/corridor64.toml")),
];

impl SceneSpec {
    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        let spec: SceneSpec =
            toml::from_str(text).map_err(|e| anyhow::anyhow!("{origin}: invalid scene spec: {}", e.to_string().trim()))?;
        spec.validate().with_context(|| format!("{origin}: invalid scene spec"))?;
        Ok(spec)
    }

    pub fn load(path: &Path) -> Result<Self> {
        crate::scene::capture::check_input_file(path)?;
        let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }

    pub fn preset(name: &str) -> Result<Self> {
        match PRESETS.iter().find(|(n, _)| *n == name) {
            Some((n, text)) => Self::parse(text, &format!("preset {n}")),
            None => bail!("unknown preset {name:?}; presets: {}", PRESETS.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ")),
        }
    }

    pub fn height(&self) -> u32 {
        self.width / 2
    }

    pub fn floor_area(&self) -> f32 {
        self.rooms.iter().map(|r| r.size[0] * r.size[1]).sum()
    }

    fn validate(&self) -> Result<()> {
        if self.width < 16 || !self.width.is_multiple_of(2) || self.width > 16384 {
            bail!("width = {}: must be even and between 16 and 16384", self.width);
        }
        if !(1..=8).contains(&self.supersample) {
            bail!("supersample = {}: must be 1 to 8", self.supersample);
        }
        if !(2.2..=6.0).contains(&self.ceiling_height) {
            bail!("ceiling_height = {}: must be 2.2 to 6 m (cameras stand at 1.4 to 1.6 m)", self.ceiling_height);
        }
        if !(self.views_per_m2 > 0.0 && self.views_per_m2 <= 10.0) {
            bail!("views_per_m2 = {}: must be in (0, 10]", self.views_per_m2);
        }
        if self.rooms.is_empty() {
            bail!("no [[rooms]]: a scene needs at least one room");
        }
        for r in &self.rooms {
            if r.size[0] < 1.2 || r.size[1] < 1.2 {
                bail!("room {:?} is {}x{} m; rooms must be at least 1.2 m each way", r.name, r.size[0], r.size[1]);
            }
            if self.rooms.iter().filter(|o| o.name == r.name).count() > 1 {
                bail!("room name {:?} is used twice", r.name);
            }
        }
        for d in &self.doors {
            for n in [&d.a, &d.b] {
                if !self.rooms.iter().any(|r| &r.name == n) {
                    bail!("door {:?} - {:?}: there is no room named {n:?}", d.a, d.b);
                }
            }
            if d.height >= self.ceiling_height || d.height < 1.8 || d.width < 0.6 {
                bail!("door {:?} - {:?}: {} x {} m does not fit (width >= 0.6, 1.8 <= height < ceiling)", d.a, d.b, d.width, d.height);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_parse_and_have_the_promised_sizes() {
        let tiny = SceneSpec::preset("tiny").unwrap();
        assert_eq!((tiny.rooms.len(), tiny.width), (2, 512));
        let apt = SceneSpec::preset("apartment").unwrap();
        assert!((4..=6).contains(&apt.rooms.len()) && apt.width == 1024);
        assert!(apt.rooms.iter().any(|r| r.name.starts_with("corridor")));
        let office = SceneSpec::preset("office").unwrap();
        assert!(office.rooms.len() >= 8);
        assert!(office.floor_area() * office.views_per_m2 >= 60.0);
    }

    #[test]
    fn bad_specs_say_what_is_wrong() {
        let e = SceneSpec::parse("name = \"x\"\nrooms = []\n", "s.toml").unwrap_err();
        assert!(format!("{e:#}").contains("no [[rooms]]"), "{e:#}");
        let e = SceneSpec::parse("name = \"x\"\nbogus = 1\n[[rooms]]\nname=\"a\"\nmin=[0,0]\nsize=[3,3]\n", "s.toml").unwrap_err();
        assert!(format!("{e:#}").contains("bogus"), "{e:#}");
        let e = SceneSpec::parse("name = \"x\"\n[[rooms]]\nname=\"a\"\nmin=[0,0]\nsize=[3,3]\n[[doors]]\na=\"a\"\nb=\"zz\"\n", "s.toml")
            .unwrap_err();
        assert!(format!("{e:#}").contains("no room named \"zz\""), "{e:#}");
        assert!(SceneSpec::preset("nope").unwrap_err().to_string().contains("tiny"));
    }
}
