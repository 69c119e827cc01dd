//! Matches from other matchers (for example EDM run in Python), one text
//! file per pair in a directory:
//!
//! ```text
//! # any comment
//! pair pano_000.png pano_003.png
//! # xA yA xB yB confidence   (ERP pixels, DESIGN.md convention: the centre
//! #                           of column c is x = c + 0.5; confidence in [0, 1])
//! 812.25 301.5 90.0 288.75 0.93
//! ...
//! ```
//!
//! Imported matches go through the same quantisation and tracks as ours.

use crate::scene::matches::{PairMatches, PixelMatch};
use anyhow::{bail, Context, Result};
use std::path::Path;

/// Parse one file; coordinates are checked against the image size `(w, h)`.
pub fn parse(text: &str, origin: &str, names: &[String], size: (u32, u32)) -> Result<PairMatches> {
    let mut pair: Option<(usize, usize)> = None;
    let mut matches = vec![];
    let (w, h) = (size.0 as f32, size.1 as f32);
    for (k, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let at = || format!("{origin}:{}", k + 1);
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields[0] == "pair" {
            if fields.len() != 3 || pair.is_some() {
                bail!("{}: expected one `pair NAME_A NAME_B` line", at());
            }
            let find = |n: &str| names.iter().position(|m| m == n).with_context(|| format!("{}: unknown image {n:?}", at()));
            pair = Some((find(fields[1])?, find(fields[2])?));
            continue;
        }
        if pair.is_none() {
            bail!("{}: matches before the `pair NAME_A NAME_B` line", at());
        }
        if fields.len() != 5 {
            bail!("{}: expected `xA yA xB yB confidence`, got {:?}", at(), raw);
        }
        let v: Vec<f32> = fields
            .iter()
            .map(|f| f.parse::<f32>())
            .collect::<Result<_, _>>()
            .map_err(|_| anyhow::anyhow!("{}: not a number in {:?}", at(), raw))?;
        let inside = |x: f32, y: f32| (0.0..=w).contains(&x) && (0.0..=h).contains(&y);
        if !inside(v[0], v[1]) || !inside(v[2], v[3]) {
            bail!("{}: coordinates outside the {}x{} panorama: {:?}", at(), size.0, size.1, raw);
        }
        if !(0.0..=1.0).contains(&v[4]) {
            bail!("{}: confidence {} is not in [0, 1]", at(), v[4]);
        }
        matches.push(PixelMatch { a: [v[0], v[1]], b: [v[2], v[3]], confidence: v[4] });
    }
    let (a, b) = pair.with_context(|| format!("{origin}: no `pair NAME_A NAME_B` line"))?;
    Ok(PairMatches { a, b, matches })
}

/// Every `*.txt` in `dir`, in file-name order.
pub fn load_dir(dir: &Path, names: &[String], size: (u32, u32)) -> Result<Vec<PairMatches>> {
    if !dir.is_dir() {
        bail!("--matches {}: not a directory", dir.display());
    }
    let mut files: Vec<_> =
        std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))?.flatten().map(|e| e.path()).collect();
    files.retain(|p| p.extension().is_some_and(|e| e == "txt"));
    files.sort();
    if files.is_empty() {
        bail!("--matches {}: no .txt match files", dir.display());
    }
    files
        .iter()
        .map(|p| {
            let text = std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?;
            parse(&text, &p.display().to_string(), names, size)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Vec<String> {
        ["a.png", "b.png"].map(String::from).to_vec()
    }

    #[test]
    fn parses_a_pair_file() {
        let m = parse("# from EDM\npair b.png a.png\n10.5 20 30 40.25 0.9\n0 0 100 50 1\n", "m.txt", &names(), (100, 50)).unwrap();
        assert_eq!((m.a, m.b, m.matches.len()), (1, 0, 2));
        assert_eq!(m.matches[0].b, [30.0, 40.25]);
    }

    #[test]
    fn bad_files_name_the_line() {
        let e = parse("pair a.png c.png\n", "m.txt", &names(), (100, 50)).unwrap_err().to_string();
        assert!(e.contains("m.txt:1") && e.contains("c.png"), "{e}");
        let e = parse("pair a.png b.png\n1 2 3\n", "m.txt", &names(), (100, 50)).unwrap_err().to_string();
        assert!(e.contains("m.txt:2"), "{e}");
        let e = parse("pair a.png b.png\n1 2 3 400 0.5\n", "m.txt", &names(), (100, 50)).unwrap_err().to_string();
        assert!(e.contains("outside"), "{e}");
        let e = parse("1 2 3 4 0.5\n", "m.txt", &names(), (100, 50)).unwrap_err().to_string();
        assert!(e.contains("before the `pair"), "{e}");
    }
}
