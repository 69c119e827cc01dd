//! The pairs to match and their matching: each batch of pairs the cache
//! does not hold is matched on the GPU and stored as it finishes, so a
//! stopped run (or a shard) resumes at the next batch.

use super::features::{cache_mode, device_key, extract_all, turned_all};
use super::level::{self, LevelReport};
use super::refine::{close_loops, part_labels, search_failed, second_tries, turned_tries, working_pair, Retry};
use super::report::{Reused, ShardReport};
use super::{image_identity, stem, Options};
use crate::pipeline::Context;
use crate::raster::Raster;
use crate::scene::capture::Capture;
use crate::sfm::features::Features;
use crate::sfm::levelling::Levelling;
use crate::sfm::matcher::{self, MatcherOptions, PairInput, PairResult};
use crate::sfm::matching::Descriptors;
use crate::sfm::pair_cache::PairCache;
use crate::sfm::{pairs, retrieval};
use anyhow::Result;
use std::path::PathBuf;
use std::time::Instant;

/// A pair (indices into the capture's images) and what matching made of it.
pub type Pair = (usize, usize, PairResult);

/// The pairs asked for (empty for retrieval, which chooses them later).
pub(super) fn list(cap: &Capture, o: &Options) -> Result<Vec<(usize, usize)>> {
    let load = |f: &std::path::Path| pairs::load(f, &cap.names, &cap.left_out());
    Ok(match o.pairs.as_deref() {
        Some("auto") => vec![],
        Some("exhaustive") => pairs::exhaustive(cap.names.len()),
        Some(f) => load(&PathBuf::from(f))?,
        None if cap.root.join("pairs.txt").is_file() => load(&cap.root.join("pairs.txt"))?,
        None => pairs::exhaustive(cap.names.len()),
    })
}

pub(super) enum Matched {
    All { results: Vec<Pair>, feature_counts: Vec<usize>, reused: Reused, levelling: Option<LevelReport> },
    Shard(ShardReport),
}

/// Features, (retrieval,) every pair's matching, then the loops and the
/// second tries; `list` becomes retrieval's pairs under `--pairs auto`.
/// A tilted capture is matched twice, as it is and turned level
/// (`level`), and each pair keeps its levelled matching only where that
/// explains clearly more (`level::choose`).
pub(super) fn match_all(
    ctx: &Context,
    cap: &Capture,
    o: &Options,
    size: (u32, u32),
    list: &mut Vec<(usize, usize)>,
    t0: Instant,
) -> Result<Matched> {
    let (feats, working, features_reused) = extract_all(ctx, cap, o, size, &needed(cap, o, list))?;
    let feature_counts = feats.iter().map(|f| f.features.len()).collect();
    if o.auto_pairs() {
        *list = retrieve(ctx, cap, o, &feats)?;
    }
    let identities: Vec<String> = (0..cap.names.len()).map(|k| image_identity(cap, k)).collect();
    let (lev, mut levelling) = level::estimate(ctx, cap, o, list, &feats, &working, &identities)?;
    let levelled = match lev.is_none() {
        true => None,
        false => {
            let (feats, working) = level::apply(ctx, cap, &lev, &feats, &working)?;
            Some(Frame { lev, feats, working, cache: "pair_cache_level", what: "matching level", search: o.pose_search })
        }
    };
    // The pose search assumes level panoramas: the turned ones when there are.
    let search = o.pose_search && levelled.is_none();
    let raw = Frame { lev: Levelling::default(), feats, working, cache: "pair_cache", what: "matching", search };
    let todo = o.shard.map_or_else(|| list.clone(), |s| s.take(list));
    let (raw_pairs, reused, raw_cache) = raw.match_pairs(ctx, cap, o, &todo, &identities)?;
    let levelled_pairs = levelled.as_ref().map(|f| f.match_pairs(ctx, cap, o, &todo, &identities)).transpose()?;
    if let Some(shard) = o.shard {
        let seconds = t0.elapsed().as_secs_f64();
        let cache = ctx.out().join(raw.cache);
        return Ok(Matched::Shard(ShardReport { shard, matched: todo.len(), pairs: list.len(), reused, cache, seconds }));
    }
    let turned = match o.turned_views {
        true => {
            // The images of the failed pairs that `turned_tries` will try.
            let mut tried = vec![false; cap.names.len()];
            for pairs in std::iter::once(&raw_pairs).chain(levelled_pairs.iter().map(|p| &p.0)) {
                let label = part_labels(cap.names.len(), pairs);
                for (i, j, r) in pairs {
                    if !r.is_verified() && !r.pure_rotation && label[*i] == label[*j] {
                        (tried[*i], tried[*j]) = (true, true);
                    }
                }
            }
            Some(turned_all(ctx, cap, o, &tried)?)
        }
        false => None,
    };
    let turned = turned.as_deref();
    let mut results = raw.refine(ctx, cap, o, raw_pairs, &raw_cache, &identities, size, turned)?;
    if let (Some(f), Some((pairs, _, cache))) = (&levelled, levelled_pairs) {
        let turned = f.refine(ctx, cap, o, pairs, &cache, &identities, size, turned)?;
        results = level::choose(results, turned, levelling.as_mut(), size.0, o.full_parallax_deg);
    }
    Ok(Matched::All { results, feature_counts, reused: Reused { features: features_reused, pairs: reused }, levelling })
}

/// The panoramas in one frame, as they are or turned level, and where
/// their pairs' matchings are cached.
struct Frame {
    lev: Levelling,
    feats: Vec<Features>,
    working: Vec<Option<Raster>>,
    cache: &'static str,
    what: &'static str,
    /// Failed pairs get candidates from a pose search (`search_failed`).
    search: bool,
}

impl Frame {
    /// Every pair of `todo` matched in this frame (from the cache where it
    /// holds them), how many came from the cache, and the cache.
    fn match_pairs(
        &self,
        ctx: &Context,
        cap: &Capture,
        o: &Options,
        todo: &[(usize, usize)],
        identities: &[String],
    ) -> Result<(Vec<Pair>, usize, PairCache)> {
        let cache_dir = ctx.out().join(self.cache);
        // The pose search's entries have names of their own.
        let key = format!(
            "{:?}\n{}",
            Options { pairs: None, pose_search: false, turned_views: false, ..o.result_options() },
            device_key(ctx.gpu()?)
        );
        let (cache, _) = PairCache::open(&cache_dir, &key, cache_mode(ctx, o))?;
        let ids = self.identities(identities);
        let (results, reused) = match_batches(ctx, cap, o, &o.matcher(), todo, &self.feats, &self.working, &cache, &ids, self.what)?;
        if reused > 0 {
            log::info!(
                "{}: {reused} of {} pairs taken from {} (matched by an earlier run; --fresh matches them again)",
                self.what,
                todo.len(),
                cache_dir.display()
            );
        }
        Ok((results, reused, cache))
    }

    /// What a cache entry of each image depends on in this frame.
    fn identities(&self, identities: &[String]) -> Vec<String> {
        identities.iter().enumerate().map(|(k, id)| format!("{id}{}", self.lev.identity(k))).collect()
    }

    /// The pose search, the tries with turned views (`turned`: each image's
    /// sets in the panoramas' own frames), the loops and the second tries of
    /// this frame's `results`, then the results in the panoramas' own frames.
    #[allow(clippy::too_many_arguments)]
    fn refine(
        &self,
        ctx: &Context,
        cap: &Capture,
        o: &Options,
        mut results: Vec<Pair>,
        cache: &PairCache,
        identities: &[String],
        size: (u32, u32),
        turned: Option<&[Vec<Features>]>,
    ) -> Result<Vec<Pair>> {
        let (g, opts) = (ctx.gpu()?, o.matcher());
        let ids = self.identities(identities);
        let retry = Retry { cap, working: &self.working, opts: &opts, cache, identities: &ids, width: size.0 };
        if self.search {
            let n = crate::timing::time("pose_search", || search_failed(ctx, retry, &mut results))?;
            if n > 0 {
                log::info!("{}: a pose search gave candidates to {n} failed pairs that could close triangles", self.what);
            }
        }
        if let Some(sets) = turned {
            let level = |sets: &[Vec<Features>]| -> Vec<Vec<Features>> {
                sets.iter().enumerate().map(|(i, s)| s.iter().map(|f| self.lev.features(i, f)).collect()).collect()
            };
            let levelled = (!self.lev.is_none()).then(|| level(sets));
            let sets = levelled.as_deref().unwrap_or(sets);
            let n = crate::timing::time("turned_views", || turned_tries(g, retry, sets, &mut results))?;
            if n > 0 {
                log::info!("{}: {n} failed pairs verified with turned cube faces", self.what);
            }
        }
        if let Some(d) = &opts.dense {
            crate::timing::time("loops", || close_loops(g, cap, &mut results, &self.working, d, &opts, size))?;
        }
        crate::timing::time("second_try", || second_tries(g, retry, &mut results))?;
        for (i, j, r) in &mut results {
            self.lev.unlevel(*i, *j, r, size.0);
        }
        Ok(results)
    }
}

/// The images whose features are needed: a shard of known pairs needs
/// only its own; retrieval and levelling (which matches every pair) need all.
fn needed(cap: &Capture, o: &Options, list: &[(usize, usize)]) -> Vec<bool> {
    match o.shard {
        Some(s) if !o.auto_pairs() && !o.levels() => {
            let mut n = vec![false; cap.names.len()];
            for (i, j) in s.take(list) {
                (n[i], n[j]) = (true, true);
            }
            n
        }
        _ => vec![true; cap.names.len()],
    }
}

/// `--pairs auto`: candidate pairs by VLAD retrieval, written to
/// `pairs_candidates.txt`.
fn retrieve(ctx: &Context, cap: &Capture, o: &Options, feats: &[Features]) -> Result<Vec<(usize, usize)>> {
    let g = ctx.gpu()?;
    let sets: Vec<&Descriptors> = feats.iter().map(|f| &f.descriptors).collect();
    let _retrieval = crate::timing::span("retrieval");
    let vocab = retrieval::vocabulary(g, &sets, o.vocabulary, 8, o.seed)?;
    let global = retrieval::global_descriptors(g, &sets, &vocab)?;
    let cands = retrieval::candidates(&global, o.retrieval_k);
    let mut txt = String::from("# candidate pairs from VLAD retrieval: nameA nameB similarity\n");
    for (i, j, v) in &cands {
        txt.push_str(&format!("{} {} {v:.4}\n", cap.names[*i], cap.names[*j]));
    }
    crate::io::write_atomic(&ctx.out().join("pairs_candidates.txt"), txt.as_bytes())?;
    Ok(cands.iter().map(|c| (c.0, c.1)).collect())
}

/// Every pair of `todo`, from the cache or matched in batches of
/// `--pair-batch`, in the order of `todo`; and how many came from the cache.
/// `what` names the pass on the progress bar.
#[allow(clippy::too_many_arguments)]
pub(super) fn match_batches(
    ctx: &Context,
    cap: &Capture,
    o: &Options,
    opts: &MatcherOptions,
    todo: &[(usize, usize)],
    feats: &[Features],
    working: &[Option<Raster>],
    cache: &PairCache,
    identities: &[String],
    what: &str,
) -> Result<(Vec<Pair>, usize)> {
    let g = ctx.gpu()?;
    let bar = ctx.bar(todo.len(), &format!("{what} [{{bar:30}}] {{pos}}/{{len}} {{msg}}"));
    let ids = |i: usize, j: usize| [identities[i].clone(), identities[j].clone()];
    let mut slots: Vec<Option<PairResult>> = vec![None; todo.len()];
    let (mut batch, mut reused) = (vec![], 0);
    for (k, &(i, j)) in todo.iter().enumerate() {
        if let Some(r) = cache.get(&stem(cap, i), &stem(cap, j), &ids(i, j)) {
            reused += 1;
            slots[k] = Some(r);
            bar.inc(1);
        } else {
            batch.push(k);
        }
        if batch.len() == o.pair_batch as usize || (k + 1 == todo.len() && !batch.is_empty()) {
            let names: Vec<String> = batch.iter().map(|&k| format!("{} {}", cap.names[todo[k].0], cap.names[todo[k].1])).collect();
            bar.set_message(names.join(", "));
            // The debug lines that follow are these pairs' (the bar is not in a log).
            log::debug!("pairs {}", names.join(", "));
            let inputs: Vec<PairInput> = batch
                .iter()
                .map(|&k| todo[k])
                .map(|(i, j)| PairInput { fa: &feats[i], fb: &feats[j], working: working_pair(working, i, j) })
                .collect();
            for (&k, r) in batch.iter().zip(matcher::match_pairs(g, &inputs, opts)?) {
                let (i, j) = todo[k];
                cache.put(&stem(cap, i), &stem(cap, j), &ids(i, j), &r)?;
                slots[k] = Some(r);
                bar.inc(1);
            }
            batch.clear();
            crate::faults::point("match.batch");
        }
    }
    bar.finish_and_clear();
    Ok((todo.iter().zip(slots).map(|(&(i, j), r)| (i, j, r.expect("every pair matched or cached"))).collect(), reused))
}
