//! View selection: one panorama per face, from the data term
//! (`score`) and a Potts prior between faces that share an edge, by min-sum
//! loopy belief propagation (TexRecon solves the same energy by graph cuts
//! or BP). Each face's labels are only the views that scored it, so
//! messages are short. Host code: graph work over faces, synchronous
//! updates in a fixed order, so the result is deterministic.
//!
//! Energy: `sum_f D_f(l_f) + lambda * #{edges (f, g) with l_f != l_g}`,
//! where `D_f(l) = 1 - min(1, s_f(l) / S)` lies in [0, 1] (`candidates`
//! says what S is).

use super::bake::NO_VIEW;

/// Candidate views of one face and their data costs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Candidates {
    pub views: Vec<u32>,
    pub cost: Vec<f32>,
}

/// Data costs from per-view score lists (`scores[v][f]`); a face no view
/// scored has no candidates. Scores are scaled by one number for the whole
/// mesh, the 99.5th percentile of all positive scores, and clamped (as
/// TexRecon does), not per face: a textureless wall then costs nearly the
/// same in every view and the Potts term keeps it in one piece, where
/// per-face scaling lets pixel noise pick a different view for every face.
pub fn candidates(scores: &[Vec<u32>], n_faces: usize) -> Vec<Candidates> {
    let mut all: Vec<u32> = scores.iter().flatten().copied().filter(|&s| s > 0).collect();
    all.sort_unstable();
    let scale = all.get(all.len() * 995 / 1000).copied().unwrap_or(1).max(1) as f32;
    (0..n_faces)
        .map(|f| {
            let mut c = Candidates::default();
            for (v, s) in scores.iter().enumerate().filter(|(_, s)| s[f] > 0) {
                c.views.push(v as u32);
                c.cost.push(1.0 - (s[f] as f32 / scale).min(1.0));
            }
            c
        })
        .collect()
}

/// Faces no view scored (smaller than a pixel, or seen only edge-on) take
/// the view most of their labelled neighbours have, ring by ring: their
/// texels are then baked from a view that sees the surface around them.
pub fn fill_unseen(labels: &mut [u32], adj: &[Vec<u32>], rounds: usize) {
    for _ in 0..rounds {
        let prev = labels.to_vec();
        let mut any = false;
        for (f, nb) in adj.iter().enumerate().filter(|(f, _)| prev[*f] == NO_VIEW) {
            let mut seen: Vec<u32> = nb.iter().map(|&g| prev[g as usize]).filter(|&l| l != NO_VIEW).collect();
            if seen.is_empty() {
                continue;
            }
            seen.sort_unstable();
            // The most common; ties to the lower view.
            let mut best = (0usize, NO_VIEW);
            for run in seen.chunk_by(|a, b| a == b) {
                if run.len() > best.0 {
                    best = (run.len(), run[0]);
                }
            }
            labels[f] = best.1;
            any = true;
        }
        if !any {
            break;
        }
    }
}

/// Passes of labels for the bake: `labels` first, then each face's next
/// best candidates by data cost, `extra` of them, for texels the chosen
/// view cannot see (something stands in front of part of the face).
pub fn fallback_passes(cands: &[Candidates], labels: &[u32], extra: usize) -> Vec<Vec<u32>> {
    let ranked: Vec<Vec<u32>> = cands
        .iter()
        .zip(labels)
        .map(|(c, &l)| {
            let mut order: Vec<usize> = (0..c.views.len()).filter(|&k| c.views[k] != l).collect();
            order.sort_by(|&a, &b| c.cost[a].total_cmp(&c.cost[b]).then(c.views[a].cmp(&c.views[b])));
            order.into_iter().map(|k| c.views[k]).collect()
        })
        .collect();
    let mut passes = vec![labels.to_vec()];
    for r in 0..extra {
        passes.push(ranked.iter().map(|v| v.get(r).copied().unwrap_or(NO_VIEW)).collect());
    }
    passes
}

/// The total energy of a labelling (for tests and reports).
pub fn energy(cands: &[Candidates], adj: &[Vec<u32>], labels: &[u32], lambda: f32) -> f64 {
    let mut e = 0.0f64;
    for (f, c) in cands.iter().enumerate() {
        if let Some(k) = c.views.iter().position(|&v| v == labels[f]) {
            e += c.cost[k] as f64;
        }
        e += adj[f].iter().filter(|&&g| (g as usize) > f && labels[g as usize] != labels[f]).count() as f64 * lambda as f64;
    }
    e
}

/// Min-sum BP for `iterations` rounds, then each face's best belief
/// (`NO_VIEW` for faces without candidates). `adj` must be symmetric.
pub fn select(cands: &[Candidates], adj: &[Vec<u32>], lambda: f32, iterations: usize) -> Vec<u32> {
    let n = cands.len();
    // Where f sits in each neighbour's list, so f's message to g is found
    // as g's incoming slot.
    let slot: Vec<Vec<usize>> = (0..n)
        .map(|f| adj[f].iter().map(|&g| adj[g as usize].iter().position(|&h| h as usize == f).expect("symmetric adjacency")).collect())
        .collect();
    // incoming[g][k]: the message from adj[g][k] to g, over g's candidates.
    let mut incoming: Vec<Vec<Vec<f32>>> = (0..n).map(|g| vec![vec![0.0; cands[g].views.len()]; adj[g].len()]).collect();
    let belief = |incoming: &Vec<Vec<Vec<f32>>>, f: usize| -> Vec<f32> {
        let mut b = cands[f].cost.clone();
        for m in &incoming[f] {
            b.iter_mut().zip(m).for_each(|(x, y)| *x += y);
        }
        b
    };
    for _ in 0..iterations {
        let mut next = incoming.clone();
        for f in 0..n {
            if cands[f].views.is_empty() {
                continue;
            }
            let b = belief(&incoming, f);
            for (k, &g) in adj[f].iter().enumerate() {
                let g = g as usize;
                let back = &incoming[f][k];
                // h(l) = belief without what g told f.
                let h: Vec<f32> = b.iter().zip(back).map(|(x, y)| x - y).collect();
                let floor = h.iter().copied().fold(f32::INFINITY, f32::min) + lambda;
                let msg = &mut next[g][slot[f][k]];
                for (j, &v) in cands[g].views.iter().enumerate() {
                    let same = cands[f].views.iter().position(|&u| u == v).map_or(f32::INFINITY, |i| h[i]);
                    msg[j] = same.min(floor);
                }
                // Normalised, so that values do not drift over rounds.
                let lo = msg.iter().copied().fold(f32::INFINITY, f32::min);
                if lo.is_finite() {
                    msg.iter_mut().for_each(|x| *x -= lo);
                }
            }
        }
        incoming = next;
    }
    (0..n)
        .map(|f| {
            let b = belief(&incoming, f);
            // Ties to the lower view index, for determinism.
            b.iter().enumerate().min_by(|x, y| x.1.total_cmp(y.1).then(x.0.cmp(&y.0))).map_or(NO_VIEW, |(k, _)| cands[f].views[k])
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain(n: usize) -> Vec<Vec<u32>> {
        (0..n).map(|i| [i.checked_sub(1), (i + 1 < n).then_some(i + 1)].into_iter().flatten().map(|j| j as u32).collect()).collect()
    }

    /// Every labelling of a small graph, for the optimum.
    fn brute_force(cands: &[Candidates], adj: &[Vec<u32>], lambda: f32) -> f64 {
        let mut best = f64::INFINITY;
        let mut idx = vec![0usize; cands.len()];
        loop {
            let labels: Vec<u32> = idx.iter().zip(cands).map(|(&i, c)| c.views[i]).collect();
            best = best.min(energy(cands, adj, &labels, lambda));
            let mut k = 0;
            while k < idx.len() {
                idx[k] += 1;
                if idx[k] < cands[k].views.len() {
                    break;
                }
                idx[k] = 0;
                k += 1;
            }
            if k == idx.len() {
                return best;
            }
        }
    }

    #[test]
    fn belief_propagation_is_exact_on_a_chain() {
        // A tree, where min-sum BP finds the optimum.
        let mut s = 3u64;
        let mut rand = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 33) as u32
        };
        for trial in 0..20 {
            let n = 7;
            let scores: Vec<Vec<u32>> = (0..3).map(|_| (0..n).map(|_| rand() % 100).collect()).collect();
            let cands = candidates(&scores, n);
            let adj = chain(n);
            let lambda = 0.1 + 0.1 * (trial % 5) as f32;
            let labels = select(&cands, &adj, lambda, 20);
            let e = energy(&cands, &adj, &labels, lambda);
            let best = brute_force(&cands, &adj, lambda);
            assert!((e - best).abs() < 1e-5, "trial {trial}: BP {e} against the optimum {best}");
        }
    }

    #[test]
    fn isolated_faces_follow_their_neighbours_and_unseen_faces_have_no_view() {
        // A 10 x 10 grid of faces: view 0 is best everywhere except a few
        // scattered faces where view 1 is slightly better; a 3 x 3 corner
        // where view 0 sees little and view 1 much; one face nobody saw.
        let (w, n) = (10usize, 100usize);
        let adj: Vec<Vec<u32>> = (0..n)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let mut v = Vec::new();
                if x > 0 {
                    v.push(i - 1)
                }
                if x + 1 < w {
                    v.push(i + 1)
                }
                if y > 0 {
                    v.push(i - w)
                }
                if y + 1 < w {
                    v.push(i + w)
                }
                v.into_iter().map(|j| j as u32).collect()
            })
            .collect();
        let mut scores = vec![vec![100u32; n], vec![50u32; n]];
        for &i in &[23usize, 47, 55, 76] {
            scores[1][i] = 110;
        }
        for y in 0..3 {
            for x in 0..3 {
                scores[0][y * w + x] = 20;
                scores[1][y * w + x] = 400;
            }
        }
        scores[0][99] = 0;
        scores[1][99] = 0;
        let cands = candidates(&scores, n);
        assert!(cands[99].views.is_empty());
        let labels = select(&cands, &adj, 0.3, 30);
        assert_eq!(labels[99], NO_VIEW);
        for &i in &[23usize, 47, 55, 76] {
            assert_eq!(labels[i], 0, "isolated face {i} kept its own view");
        }
        for y in 0..3 {
            for x in 0..3 {
                assert_eq!(labels[y * w + x], 1, "the corner lost its far better view");
            }
        }
        let mut filled = labels.clone();
        fill_unseen(&mut filled, &adj, 3);
        assert_eq!(filled[99], 0, "the unseen face took its neighbours' view");
        // And the energy is below the data-only choice's.
        let greedy: Vec<u32> = cands
            .iter()
            .map(|c| c.cost.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).map_or(NO_VIEW, |(k, _)| c.views[k]))
            .collect();
        assert!(energy(&cands, &adj, &labels, 0.3) < energy(&cands, &adj, &greedy, 0.3));
        assert_eq!(labels, select(&cands, &adj, 0.3, 30));
        // Fallbacks: the other view, then none.
        let passes = fallback_passes(&cands, &labels, 2);
        assert_eq!(passes[0], labels);
        assert_eq!((passes[1][0], passes[1][50], passes[1][99], passes[2][0]), (0, 1, NO_VIEW, NO_VIEW));
    }
}
