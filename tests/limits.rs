//! No size aborts: every option that sizes an allocation is refused, with
//! its flag and its range, before any work, whatever its value (up to
//! `u64::MAX`, `NaN` and the wrong type), from a config table or a flag.

use im360::pipeline::{geometry, matches, options, priors, render, scene, sfm, texture};
use serde::{de::DeserializeOwned, Serialize};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::process::Command;

/// Values a config key may be given: edges of every integer type, floats
/// that are not numbers, and the wrong types.
fn hostile() -> Vec<toml::Value> {
    use toml::Value::{Boolean, Float, Integer, String};
    let mut v: Vec<toml::Value> =
        [0, 1, -1, 2, 7, 65, 4095, 65537, 1 << 31, u32::MAX as i64, 1 << 32, i64::MAX, i64::MIN].map(Integer).to_vec();
    v.extend([f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300, -1e300, 0.0, -0.0, 1e-300, 0.5, -2.5].map(Float));
    v.extend([Boolean(true), Boolean(false), String("x".into()), String("0/0".into()), String("auto".into())]);
    v
}

/// `T` from `table`, checked: an error is fine, a panic is not.
fn checked<T: DeserializeOwned + Serialize + Default>(table: &toml::Table, check: &dyn Fn(&T) -> anyhow::Result<()>) -> Result<(), String> {
    match catch_unwind(AssertUnwindSafe(|| options::from_table::<T>(table).and_then(|o| check(&o)))) {
        Ok(_) => Ok(()),
        Err(_) => Err(format!("{table:?} panicked")),
    }
}

fn each_key_each_value<T: DeserializeOwned + Serialize + Default>(stage: &str, check: &dyn Fn(&T) -> anyhow::Result<()>) {
    for key in options::keys::<T>() {
        for v in hostile() {
            let table: toml::Table = [(key.clone(), v)].into_iter().collect();
            checked::<T>(&table, check).unwrap_or_else(|e| panic!("[{stage}] {e}"));
        }
    }
}

fn scene_check(o: &scene::Options) -> anyhow::Result<()> {
    o.spec(&scene::Spec::Preset("tiny")).map(|_| ())
}

#[test]
fn no_value_of_any_key_of_any_stage_panics() {
    each_key_each_value::<matches::Options>("match", &|o| o.validate());
    each_key_each_value::<sfm::Options>("sfm", &|o| o.validate());
    each_key_each_value::<priors::Options>("priors", &|o| o.validate());
    each_key_each_value::<geometry::Options>("geometry", &|o| o.validate());
    each_key_each_value::<texture::Options>("texture", &|o| o.validate());
    each_key_each_value::<render::Options>("render", &|o| o.validate());
    each_key_each_value::<scene::Options>("scene", &scene_check);
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig { cases: 96, ..Default::default() })]
    /// Several hostile values at once, in every stage.
    #[test]
    fn no_mix_of_values_panics(picks in proptest::collection::vec((0usize..1000, 0usize..1000), 1..5)) {
        fn table<T: Serialize + Default>(picks: &[(usize, usize)]) -> toml::Table {
            let (keys, values) = (options::keys::<T>(), hostile());
            picks.iter().map(|&(k, v)| (keys[k % keys.len()].clone(), values[v % values.len()].clone())).collect()
        }
        checked::<matches::Options>(&table::<matches::Options>(&picks), &|o| o.validate()).unwrap();
        checked::<geometry::Options>(&table::<geometry::Options>(&picks), &|o| o.validate()).unwrap();
        checked::<texture::Options>(&table::<texture::Options>(&picks), &|o| o.validate()).unwrap();
        checked::<render::Options>(&table::<render::Options>(&picks), &|o| o.validate()).unwrap();
        checked::<scene::Options>(&table::<scene::Options>(&picks), &scene_check).unwrap();
    }
}

#[test]
fn sizes_that_would_abort_are_refused_by_their_options_check_naming_flag_and_range() {
    let e = |r: anyhow::Result<()>| format!("{:#}", r.unwrap_err());
    let g = |t: &str| -> anyhow::Result<()> { options::from_table::<geometry::Options>(&t.parse().unwrap())?.validate() };
    assert!(e(g("rays = 1000000000")).contains("--rays 1000000000: give 1 to 65536"));
    assert!(e(g("rays = 0")).contains("--rays 0"));
    assert!(e(g("samples = 4294967296")).contains("--samples 4294967296"));
    assert!(e(g("face-size = 0")).contains("--face-size 0"));
    assert!(e(g("log2-table = 40")).contains("--log2-table 40"));
    assert!(e(g("occupancy-res = 100000")).contains("--occupancy-res 100000"));
    assert!(e(g("prior-width = 1000000")).contains("--prior-width 1000000"));
    // The largest allowed step still fits the host, or is refused with the bytes.
    let big = g("rays = 65536\nsamples = 1024");
    if let Err(err) = big {
        let m = format!("{err:#}");
        assert!(m.contains("bytes) of memory, but") && m.contains("are available"), "{m}");
    }
    let t = |s: &str| -> anyhow::Result<()> { options::from_table::<texture::Options>(&s.parse().unwrap())?.validate() };
    assert!(e(t("atlas-size = 100000")).contains("--atlas-size 100000: give 8 to 16384"));
    assert!(e(t("gutter = 4294967295")).contains("--gutter 4294967295"));
    assert!(e(t("view-size = 1000000")).contains("--view-size 1000000"));
    let r = |s: &str| -> anyhow::Result<()> { options::from_table::<render::Options>(&s.parse().unwrap())?.validate() };
    assert!(e(r("erp-width = 1000000")).contains("--erp-width 1000000: give at most 16384 pixels at --supersample 2"));
    assert!(e(r("pinhole = \"4294967295x2\"")).contains("--pinhole 4294967295x2"));
    let m = |s: &str| -> anyhow::Result<()> { options::from_table::<matches::Options>(&s.parse().unwrap())?.validate() };
    assert!(e(m("dense-width = 4294967295")).contains("--dense-width 4294967295"));
    assert!(e(m("grid = nan")).contains("--grid NaN"));
    let s = options::from_table::<sfm::Options>(&"cubemap-size = 100000".parse().unwrap()).unwrap();
    assert!(e(s.validate()).contains("--cubemap-size 100000"));
    let sc = options::from_table::<scene::Options>(&"width = 1000000".parse().unwrap()).unwrap();
    assert!(e(scene_check(&sc)).contains("--width 1000000"));
}

#[test]
fn a_run_config_with_a_bad_size_is_refused_when_read() {
    for (text, says) in [("[geometry]\nrays = 0\n", "--rays 0"), ("[texture]\natlas-size = 100000\n", "--atlas-size 100000")] {
        let e = format!("{:#}", im360::pipeline::run::Config::parse(text).unwrap_err());
        assert!(e.contains(says), "{text:?}: {e}");
    }
}

/// The long flags of `T` that take a value.
fn valued_flags<T: clap::Args>() -> Vec<String> {
    let cmd = T::augment_args(clap::Command::new("t"));
    cmd.get_arguments().filter(|a| a.get_action().takes_values()).filter_map(|a| a.get_long().map(String::from)).collect()
}

#[test]
fn no_flag_value_makes_a_command_panic_or_abort_or_leave_an_output_folder() {
    let d = std::env::temp_dir().join(format!("im360-limits-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let (missing, out) = (d.join("no-capture"), d.join("out"));
    let o = |p: &PathBuf| p.to_str().unwrap().to_string();
    let commands: Vec<(Vec<String>, Vec<String>)> = vec![
        (vec!["match".into(), o(&missing), "-o".into(), o(&out)], valued_flags::<matches::Options>()),
        (vec!["sfm".into(), o(&missing), "-o".into(), o(&out)], valued_flags::<sfm::Options>()),
        (vec!["priors".into(), o(&out), "--capture".into(), o(&missing)], valued_flags::<priors::Options>()),
        (vec!["geometry".into(), o(&out), "--capture".into(), o(&missing)], valued_flags::<geometry::Options>()),
        (vec!["texture".into(), o(&out), "--capture".into(), o(&missing)], valued_flags::<texture::Options>()),
        (vec!["render".into(), o(&out), "--pose".into(), "1,0,0,0,0,0,0".into()], valued_flags::<render::Options>()),
    ];
    let values = ["0", "4294967295", "4294967296", "18446744073709551615", "-1", "nan", "1e400", "x"];
    for (base, flags) in &commands {
        for flag in flags {
            for v in values {
                let r = Command::new(env!("CARGO_BIN_EXE_im360-gpu")).args(base).arg(format!("--{flag}={v}")).output().unwrap();
                let err = String::from_utf8_lossy(&r.stderr);
                let said = format!("{} --{flag}={v}: exit {:?}\n{err}", base[0], r.status.code());
                assert!(matches!(r.status.code(), Some(1) | Some(2)), "{said}");
                assert!(!err.contains("panicked"), "{said}");
                assert!(!out.exists(), "a refusal made the output folder: {said}");
            }
        }
    }
    std::fs::remove_dir_all(&d).unwrap();
}
