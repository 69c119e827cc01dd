//! Embeds every `wgsl/**/*.wgsl` file in the binary (see `src/gpu/source.rs`).
//! Validation happens at load time with naga, so an override dir and the
//! embedded set go through the same checks.

use std::{env, fs, path::Path};

fn collect(dir: &Path, prefix: &str, out: &mut Vec<(String, String)>) {
    let mut entries: Vec<_> = fs::read_dir(dir).expect("wgsl/ is readable").flatten().collect();
    entries.sort_by_key(|e| e.file_name());
    for e in entries {
        let path = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        if path.is_dir() {
            collect(&path, &format!("{prefix}{name}/"), out);
        } else if name.ends_with(".wgsl") {
            out.push((format!("{prefix}{name}"), path.canonicalize().unwrap().display().to_string()));
        }
    }
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("wgsl");
    println!("cargo:rerun-if-changed={}", root.display());
    let mut files = Vec::new();
    collect(&root, "", &mut files);
    for (_, p) in &files {
        println!("cargo:rerun-if-changed={p}");
    }
    let mut code =
        String::from("/// `(name relative to wgsl/, source)` of every embedded shader.\npub static EMBEDDED_WGSL: &[(&str, &str)] = &[\n");
    for (name, path) in &files {
        code.push_str(&format!("    ({name:?}, include_str!({path:?})),\n"));
    }
    code.push_str("];\n");
    fs::write(Path::new(&env::var("OUT_DIR").unwrap()).join("embedded_wgsl.rs"), code).unwrap();
}
