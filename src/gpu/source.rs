//! Shader sources: the embedded `wgsl/` tree, optionally overridden file by
//! file from a directory (`--wgsl-dir` / `IM360_WGSL_DIR`), and `#import`.
//!
//! `#import name` on a line of its own pulls in `common/name.wgsl`, once per
//! module, recursively. WGSL declarations are order-independent, so the text
//! is spliced in place. A line map lets naga's errors point at the original
//! file and line, whichever file they came from.

use super::error::{GpuError, Result};
use std::path::{Path, PathBuf};

include!(concat!(env!("OUT_DIR"), "/embedded_wgsl.rs"));

#[derive(Clone, Debug, Default)]
pub struct ShaderSources {
    override_dir: Option<PathBuf>,
}

/// A kernel's source after `#import`s, with a map back to its files.
#[derive(Clone, Debug)]
pub struct Preprocessed {
    pub text: String,
    /// For each line of `text`: (display name of its file, 1-based line).
    pub lines: Vec<(String, u32)>,
}

impl Preprocessed {
    /// Original `(file, line)` of a 1-based line of the spliced text.
    pub fn origin(&self, line: u32) -> (String, u32) {
        match self.lines.get(line.saturating_sub(1) as usize) {
            Some((f, l)) => (f.clone(), *l),
            None => (self.lines.first().map(|l| l.0.clone()).unwrap_or_default(), line),
        }
    }
}

impl ShaderSources {
    pub fn new(override_dir: Option<PathBuf>) -> Result<Self> {
        if let Some(d) = &override_dir {
            if !d.is_dir() {
                return Err(GpuError::OverrideDir { path: d.clone() });
            }
        }
        Ok(Self { override_dir })
    }

    pub fn override_dir(&self) -> Option<&Path> {
        self.override_dir.as_deref()
    }

    /// Names of every embedded kernel (top-level `wgsl/*.wgsl`, without extension).
    pub fn embedded_kernels() -> Vec<&'static str> {
        EMBEDDED_WGSL.iter().filter(|(n, _)| !n.contains('/')).map(|(n, _)| n.trim_end_matches(".wgsl")).collect()
    }

    /// Raw text and display name of `rel` (a path relative to `wgsl/`).
    fn load(&self, rel: &str) -> Result<Option<(String, String)>> {
        if let Some(dir) = &self.override_dir {
            let p = dir.join(rel);
            if p.is_file() {
                let text = std::fs::read_to_string(&p).map_err(|e| GpuError::OverrideRead { path: p.clone(), source: e })?;
                log::info!("shader override: {}", p.display());
                return Ok(Some((p.display().to_string(), text)));
            }
        }
        Ok(EMBEDDED_WGSL.iter().find(|(n, _)| *n == rel).map(|(n, s)| (format!("wgsl/{n} (embedded)"), s.to_string())))
    }

    /// The kernel `name` (file `name.wgsl`) with its imports spliced in.
    pub fn kernel(&self, name: &str) -> Result<Preprocessed> {
        let rel = format!("{name}.wgsl");
        let (display, text) = self
            .load(&rel)?
            .ok_or_else(|| GpuError::UnknownKernel { name: name.to_string(), known: Self::embedded_kernels().join(", ") })?;
        let mut out = Preprocessed { text: String::new(), lines: Vec::new() };
        let mut seen = vec![];
        self.splice(&display, &text, &mut out, &mut seen)?;
        Ok(out)
    }

    fn splice(&self, display: &str, text: &str, out: &mut Preprocessed, seen: &mut Vec<String>) -> Result<()> {
        for (i, line) in text.lines().enumerate() {
            if let Some(rest) = line.trim_start().strip_prefix("#import") {
                let import = rest.trim().trim_matches('"').trim_end_matches(".wgsl").to_string();
                if seen.contains(&import) {
                    // Keep line numbers honest: an already-imported module becomes a blank line.
                    out.text.push('\n');
                    out.lines.push((display.to_string(), i as u32 + 1));
                    continue;
                }
                seen.push(import.clone());
                let rel = format!("common/{import}.wgsl");
                let (d, t) = self.load(&rel)?.ok_or_else(|| GpuError::UnknownImport {
                    file: display.to_string(),
                    import: import.clone(),
                    hint: match &self.override_dir {
                        Some(d) => format!(" in {} and the embedded set", d.display()),
                        None => " in the embedded set".into(),
                    },
                })?;
                self.splice(&d, &t, out, seen)?;
            } else {
                out.text.push_str(line);
                out.text.push('\n');
                out.lines.push((display.to_string(), i as u32 + 1));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imports_are_spliced_once_and_mapped_back() {
        let dir = std::env::temp_dir().join(format!("im360-src-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("common")).unwrap();
        std::fs::write(dir.join("common/a.wgsl"), "#import b\nconst A: u32 = 1u;\n").unwrap();
        std::fs::write(dir.join("common/b.wgsl"), "const B: u32 = 2u;\n").unwrap();
        std::fs::write(dir.join("k.wgsl"), "#import a\n#import b\nfn f() {}\n").unwrap();
        let src = ShaderSources::new(Some(dir.clone())).unwrap();
        let p = src.kernel("k").unwrap();
        assert_eq!(p.text.matches("const B").count(), 1);
        let last = p.lines.len() as u32;
        let (file, line) = p.origin(last);
        assert!(file.ends_with("k.wgsl") && line == 3, "{file}:{line}");
        let (file, line) = p.origin(2);
        assert!(file.ends_with("common/a.wgsl") && line == 2, "{file}:{line}");
        std::fs::write(dir.join("bad.wgsl"), "#import nope\n").unwrap();
        assert!(matches!(src.kernel("bad"), Err(GpuError::UnknownImport { .. })));
        assert!(matches!(src.kernel("missing_kernel"), Err(GpuError::UnknownKernel { .. })));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
