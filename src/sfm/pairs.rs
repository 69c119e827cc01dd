//! Matching pairs from a `pairs.txt` (`nameA nameB` per line; `#` comments
//! and blank lines allowed), checked against the capture's image names.

use anyhow::{bail, Context, Result};
use std::collections::HashSet;
use std::path::Path;

/// Pairs as indices into `names`, each `(i, j)` with `i < j`, unique, in
/// file order. A line naming one of `left_out` (images the capture left
/// out as copies of another) is skipped with a warning.
pub fn parse(text: &str, origin: &str, names: &[String], left_out: &[String]) -> Result<Vec<(usize, usize)>> {
    let index = |n: &str, line: usize| {
        names.iter().position(|m| m == n).ok_or_else(|| {
            anyhow::anyhow!(
                "{origin}:{line}: unknown image {n:?}; the capture's images are named like {:?}",
                names.first().map(String::as_str).unwrap_or("")
            )
        })
    };
    let mut seen = HashSet::new();
    let mut out = vec![];
    for (k, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let w: Vec<&str> = line.split_whitespace().collect();
        if w.len() != 2 {
            bail!("{origin}:{}: expected two image names, got {:?}", k + 1, raw);
        }
        if let Some(n) = w.iter().find(|n| left_out.iter().any(|m| m == *n)) {
            log::warn!("{origin}:{}: {n:?} was left out as a copy of another image; pair skipped", k + 1);
            continue;
        }
        let (a, b) = (index(w[0], k + 1)?, index(w[1], k + 1)?);
        if a == b {
            bail!("{origin}:{}: an image cannot be paired with itself ({:?})", k + 1, w[0]);
        }
        let p = (a.min(b), a.max(b));
        if seen.insert(p) {
            out.push(p);
        }
    }
    Ok(out)
}

pub fn load(path: &Path, names: &[String], left_out: &[String]) -> Result<Vec<(usize, usize)>> {
    crate::capture::check_input_file(path)?;
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    parse(&text, &path.display().to_string(), names, left_out)
}

/// Every pair.
pub fn exhaustive(n: usize) -> Vec<(usize, usize)> {
    (0..n).flat_map(|i| (i + 1..n).map(move |j| (i, j))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Vec<String> {
        ["a.png", "b.png", "c.png"].map(String::from).to_vec()
    }

    #[test]
    fn parses_dedups_and_orders() {
        let p = parse("# pairs\na.png b.png\n\nc.png a.png  # door\nb.png a.png\n", "p.txt", &names(), &[]).unwrap();
        assert_eq!(p, vec![(0, 1), (0, 2)]);
        assert_eq!(exhaustive(3), vec![(0, 1), (0, 2), (1, 2)]);
    }

    #[test]
    fn unknown_names_are_reported_with_their_line() {
        let e = parse("a.png b.png\na.png zebra.png\n", "p.txt", &names(), &[]).unwrap_err().to_string();
        assert!(e.starts_with("p.txt:2:") && e.contains("zebra.png"), "{e}");
        let e = parse("a.png\n", "p.txt", &names(), &[]).unwrap_err().to_string();
        assert!(e.contains("p.txt:1:") && e.contains("two image names"), "{e}");
        assert!(parse("a.png a.png\n", "p.txt", &names(), &[]).is_err());
        // A left-out copy's pairs are skipped, not an error.
        let p = parse("a.png copy.png\na.png b.png\n", "p.txt", &names(), &["copy.png".into()]).unwrap();
        assert_eq!(p, vec![(0, 1)]);
    }
}
