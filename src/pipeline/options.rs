//! What every stage's `Options` share. One struct is both the command
//! line's flags (clap `Args`) and a config file's table (serde), so a
//! default is stated once, on its field, and a config key is its flag
//! without the dashes.

use anyhow::{bail, Result};
use serde::{de::DeserializeOwned, Serialize};

/// `T` as its flags' defaults make it (the `Default` of every `Options`).
pub fn defaults<T: clap::Args + clap::FromArgMatches>() -> T {
    let cmd = T::augment_args(clap::Command::new("defaults").no_binary_name(true));
    let m = cmd.try_get_matches_from(std::iter::empty::<&str>()).expect("every option has a default");
    T::from_arg_matches(&m).expect("defaults parse")
}

/// The keys a table of `T` may hold: its serialised default's (flattened
/// options included).
pub fn keys<T: Serialize + Default>() -> Vec<String> {
    match serde_json::to_value(T::default()) {
        Ok(serde_json::Value::Object(m)) => m.keys().cloned().collect(),
        _ => Vec::new(),
    }
}

/// `T` from a config table; a key that is no option of `T` is refused
/// (serde alone cannot refuse them where options are flattened).
pub fn from_table<T: DeserializeOwned + Serialize + Default>(table: &toml::Table) -> Result<T> {
    let known = keys::<T>();
    if let Some(k) = table.keys().find(|k| !known.contains(k)) {
        bail!("unknown key `{k}`; the keys are the stage's long flags without the dashes: {}", known.join(", "));
    }
    toml::Value::Table(table.clone()).try_into().map_err(|e: toml::de::Error| {
        // Flattened options lose the key a value came with: find it by
        // reading each entry alone.
        let alone = |k: &String, v: &toml::Value| toml::Value::Table([(k.clone(), v.clone())].into_iter().collect()).try_into::<T>().err();
        match table.iter().find_map(|(k, v)| alone(k, v).map(|e| (k, e))) {
            Some((k, e)) => anyhow::anyhow!("{k}: {}", e.message()),
            None => anyhow::anyhow!("{}", e.message()),
        }
    })
}

/// Refuses `value` of `flag` outside `range`, naming the range and what it counts.
pub fn in_range<T: PartialOrd + std::fmt::Display>(flag: &str, value: T, range: std::ops::RangeInclusive<T>, what: &str) -> Result<()> {
    if !range.contains(&value) {
        bail!("{flag} {value}: give {} to {} {what}", range.start(), range.end());
    }
    Ok(())
}
