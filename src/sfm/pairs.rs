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
    crate::scene::capture::check_input_file(path)?;
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    parse(&text, &path.display().to_string(), names, left_out)
}

/// Every pair.
pub fn exhaustive(n: usize) -> Vec<(usize, usize)> {
    (0..n).flat_map(|i| (i + 1..n).map(move |j| (i, j))).collect()
}

/// One of `count` deterministic slices of a pair list (`match --shard
/// INDEX/COUNT`): pair `k` of the list belongs to shard `k % count`, so
/// every shard gets pairs from all over the capture and the slices have
/// sizes within one of each other.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Shard {
    /// 0 to `count - 1` (Kubernetes' `JOB_COMPLETION_INDEX`, or a Slurm
    /// array of `0-(count-1)`).
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// This shard's pairs of `pairs`, in list order.
    pub fn take<T: Copy>(&self, pairs: &[T]) -> Vec<T> {
        pairs.iter().skip(self.index).step_by(self.count).copied().collect()
    }
}

/// A config file gives a shard as the flag does, `"INDEX/COUNT"`.
impl TryFrom<String> for Shard {
    type Error = String;

    fn try_from(s: String) -> std::result::Result<Self, String> {
        s.parse()
    }
}

impl From<Shard> for String {
    fn from(s: Shard) -> String {
        format!("{}/{}", s.index, s.count)
    }
}

impl std::str::FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let bad = || format!("{s:?}: give INDEX/COUNT with 0 <= INDEX < COUNT, for example 0/4 for the first of four shards");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (usize, usize) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_pairs_in_order() {
        let pairs: Vec<(usize, usize)> = (0..10).map(|k| (k, k + 1)).collect();
        let shards: Vec<Vec<(usize, usize)>> = (0..3).map(|i| Shard { index: i, count: 3 }.take(&pairs)).collect();
        assert_eq!(shards.iter().map(Vec::len).collect::<Vec<_>>(), [4, 3, 3]);
        let mut all: Vec<(usize, usize)> = shards.concat();
        all.sort();
        assert_eq!(all, pairs);
        assert_eq!(shards[1][..2], [(1, 2), (4, 5)]);
        assert_eq!("2/3".parse::<Shard>(), Ok(Shard { index: 2, count: 3 }));
        for bad in ["3/3", "0/0", "1", "a/b", "-1/2", "1/2/3"] {
            assert!(bad.parse::<Shard>().unwrap_err().contains("INDEX/COUNT"), "{bad}");
        }
        assert!(Shard { index: 5, count: 9 }.take(&pairs[..3]).is_empty());
    }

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
