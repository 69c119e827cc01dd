//! Multi-view tracks from pairwise matches, as in the paper: match positions
//! are quantised to a grid, `round(x / r) * r` in ERP pixels (wrapping across
//! the seam), so that matches from different pairs meet on shared keypoints;
//! then union-find joins them into tracks.
//!
//! A track may never hold two observations in one image. Matches are joined
//! strongest first (by confidence) and a join that would put two keypoints
//! of one image in a track is refused, which splits such tracks at their
//! weakest link.

use crate::scene::matches::PairMatches;
use std::collections::HashMap;

#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    /// `(image, [x, y])` at quantised ERP positions, sorted by image.
    pub observations: Vec<(usize, [f32; 2])>,
}

/// Read `tracks.txt` as `match` writes it: one track per line, `(image_name x y)...`.
pub fn load(path: &std::path::Path, names: &[String]) -> anyhow::Result<Vec<Track>> {
    use anyhow::{bail, Context};
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let mut out = vec![];
    for (k, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if !f.len().is_multiple_of(3) {
            bail!("{}:{}: expected (image_name x y) triples, got {} fields", path.display(), k + 1, f.len());
        }
        let mut obs = vec![];
        for c in f.chunks(3) {
            let Some(i) = names.iter().position(|n| n == c[0]) else {
                bail!("{}:{}: unknown image {:?}", path.display(), k + 1, c[0]);
            };
            let (x, y) = (c[1].parse::<f32>(), c[2].parse::<f32>());
            let (Ok(x), Ok(y)) = (x, y) else {
                bail!("{}:{}: bad coordinates {:?} {:?}", path.display(), k + 1, c[1], c[2]);
            };
            obs.push((i, [x, y]));
        }
        out.push(Track { observations: obs });
    }
    Ok(out)
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrackStats {
    pub input_matches: usize,
    /// Matches that fell onto an already-known keypoint pair.
    pub merged_duplicates: usize,
    /// Joins refused because they would give a track two observations in one image.
    pub conflicts: usize,
    pub tracks: usize,
    pub mean_length: f64,
}

/// Quantised keypoint of one image.
#[derive(Clone, Copy, Debug, Hash, PartialEq, Eq)]
struct Key {
    image: usize,
    ix: i64,
    iy: i64,
}

struct Grid {
    r: f32,
    cols: i64,
    rows: i64,
}

impl Grid {
    fn key(&self, image: usize, p: [f32; 2]) -> Key {
        let ix = ((p[0] / self.r).round() as i64).rem_euclid(self.cols);
        let iy = ((p[1] / self.r).round() as i64).clamp(0, self.rows);
        Key { image, ix, iy }
    }
}

struct UnionFind {
    parent: Vec<usize>,
    images: Vec<Vec<usize>>,
}

impl UnionFind {
    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    /// Join unless the two sets share an image; returns whether it joined.
    fn union(&mut self, a: usize, b: usize) -> Option<bool> {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return Some(false);
        }
        if self.images[ra].iter().any(|i| self.images[rb].contains(i)) {
            return None;
        }
        let (keep, gone) = if self.images[ra].len() >= self.images[rb].len() { (ra, rb) } else { (rb, ra) };
        let moved = std::mem::take(&mut self.images[gone]);
        self.images[keep].extend(moved);
        self.parent[gone] = keep;
        Some(true)
    }
}

/// Tracks from pairwise matches in panoramas of `size = (W, H)`, grid `r` pixels.
pub fn build(pairs: &[PairMatches], size: (u32, u32), r: f32) -> (Vec<Track>, TrackStats) {
    let r = r.max(1e-3);
    let grid = Grid { r, cols: ((size.0 as f32 / r).round() as i64).max(1), rows: (size.1 as f32 / r).round() as i64 };
    let mut ids: HashMap<Key, usize> = HashMap::new();
    let mut keys: Vec<Key> = vec![];
    let mut id = |k: Key, keys: &mut Vec<Key>| {
        *ids.entry(k).or_insert_with(|| {
            keys.push(k);
            keys.len() - 1
        })
    };
    // (confidence, input order, node a, node b)
    let mut edges: Vec<(f32, usize, usize, usize)> = vec![];
    for p in pairs {
        if p.a == p.b {
            continue;
        }
        for m in &p.matches {
            let ka = id(grid.key(p.a, m.a), &mut keys);
            let kb = id(grid.key(p.b, m.b), &mut keys);
            let n = edges.len();
            edges.push((m.confidence, n, ka, kb));
        }
    }
    edges.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
    let mut uf = UnionFind { parent: (0..keys.len()).collect(), images: keys.iter().map(|k| vec![k.image]).collect() };
    let mut stats = TrackStats { input_matches: edges.len(), ..Default::default() };
    for &(_, _, a, b) in &edges {
        match uf.union(a, b) {
            Some(true) => {}
            Some(false) => stats.merged_duplicates += 1,
            None => stats.conflicts += 1,
        }
    }
    let mut groups: HashMap<usize, Vec<usize>> = HashMap::new();
    for n in 0..keys.len() {
        let root = uf.find(n);
        groups.entry(root).or_default().push(n);
    }
    let mut tracks: Vec<Track> = groups
        .into_values()
        .filter(|g| g.len() >= 2)
        .map(|g| {
            let mut obs: Vec<(usize, [f32; 2])> =
                g.iter().map(|&n| (keys[n].image, [keys[n].ix as f32 * r, keys[n].iy as f32 * r])).collect();
            obs.sort_by_key(|a| a.0);
            Track { observations: obs }
        })
        .collect();
    tracks
        .sort_by(|a, b| a.observations[0].0.cmp(&b.observations[0].0).then(a.observations[0].1.partial_cmp(&b.observations[0].1).unwrap()));
    stats.tracks = tracks.len();
    stats.mean_length =
        if tracks.is_empty() { 0.0 } else { tracks.iter().map(|t| t.observations.len()).sum::<usize>() as f64 / tracks.len() as f64 };
    (tracks, stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::matches::PixelMatch;

    fn pm(a: usize, b: usize, m: &[([f32; 2], [f32; 2], f32)]) -> PairMatches {
        PairMatches { a, b, matches: m.iter().map(|&(a, b, c)| PixelMatch { a, b, confidence: c }).collect() }
    }

    #[test]
    fn quantisation_merges_nearby_matches_into_one_three_view_track() {
        // The same point seen in 0, 1, 2, with sub-grid jitter between pairs.
        let pairs = vec![pm(0, 1, &[([100.2, 50.1], [300.0, 60.0], 0.9)]), pm(1, 2, &[([300.4, 59.8], [500.0, 70.0], 0.8)])];
        let (t, s) = build(&pairs, (1024, 512), 2.0);
        assert_eq!(t.len(), 1);
        assert_eq!(t[0].observations.len(), 3);
        assert_eq!(t[0].observations[0], (0, [100.0, 50.0]));
        assert_eq!(s.mean_length, 3.0);
    }

    #[test]
    fn quantisation_wraps_across_the_seam() {
        let pairs = vec![
            pm(0, 1, &[([1023.9, 10.0], [5.0, 5.0], 0.9)]),
            pm(1, 2, &[([5.0, 5.0], [7.0, 7.0], 0.9)]),
            pm(0, 2, &[([0.1, 10.0], [7.0, 7.0], 0.9)]),
        ];
        let (t, s) = build(&pairs, (1024, 512), 2.0);
        assert_eq!(t.len(), 1, "x = 1023.9 and x = 0.1 are the same grid cell");
        assert_eq!(t[0].observations.len(), 3);
        assert_eq!(s.merged_duplicates, 1);
    }

    #[test]
    fn no_track_holds_two_observations_of_one_image() {
        // 0:A-1:B strong, 1:B-2:C strong, 2:C-0:D weak would put A and D (both image 0) together.
        let pairs = vec![
            pm(0, 1, &[([10.0, 10.0], [20.0, 20.0], 0.9)]),
            pm(1, 2, &[([20.0, 20.0], [30.0, 30.0], 0.8)]),
            pm(2, 0, &[([30.0, 30.0], [90.0, 90.0], 0.1)]),
        ];
        let (t, s) = build(&pairs, (1024, 512), 2.0);
        assert_eq!(s.conflicts, 1);
        for tr in &t {
            let mut imgs: Vec<usize> = tr.observations.iter().map(|o| o.0).collect();
            imgs.dedup();
            assert_eq!(imgs.len(), tr.observations.len(), "{tr:?}");
        }
        assert_eq!(t.iter().map(|x| x.observations.len()).max(), Some(3));
        let (empty, s) = build(&[], (64, 32), 2.0);
        assert!(empty.is_empty() && s.tracks == 0);
    }

    #[test]
    fn loads_tracks_and_names_bad_lines() {
        let d = std::env::temp_dir().join(format!("im360-tracks-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let names = vec!["a.png".to_string(), "b.png".to_string()];
        let p = d.join("tracks.txt");
        std::fs::write(&p, "# header\na.png 1 2 b.png 3.5 4\n").unwrap();
        let t = load(&p, &names).unwrap();
        assert_eq!(t.len(), 1);
        assert_eq!(t[0].observations, vec![(0, [1.0, 2.0]), (1, [3.5, 4.0])]);
        std::fs::write(&p, "a.png 1 2\nc.png 1 2\n").unwrap();
        let e = load(&p, &names).unwrap_err().to_string();
        assert!(e.contains("tracks.txt:2") && e.contains("c.png"), "{e}");
        std::fs::write(&p, "a.png 1\n").unwrap();
        assert!(load(&p, &names).unwrap_err().to_string().contains(":1:"));
    }
}
