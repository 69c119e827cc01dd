//! Fault injection for the crash tests: `IM360_KILL_AT=POINT:N` makes the
//! process kill itself with SIGKILL the `N`-th time it passes `POINT`, as
//! `kill -9` (a power cut, the OOM killer) would, but at a chosen place.
//! Without the variable a point costs one load of a cached flag.
//!
//! | point | where |
//! | --- | --- |
//! | `match.batch` | a batch of pairs stored in `pair_cache/` |
//! | `sfm.register` | the mapper about to register an image |
//! | `geometry.step` | a training step done |
//! | `texture.iteration` | a texture optimisation step queued |
//! | `write:NAME` | the output file `NAME`'s temporary twin written, not yet renamed into place |

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

/// The point and the count at which to die, from the environment.
fn target() -> Option<&'static (String, usize)> {
    static TARGET: OnceLock<Option<(String, usize)>> = OnceLock::new();
    TARGET
        .get_or_init(|| {
            let v = std::env::var("IM360_KILL_AT").ok()?;
            // `POINT:N`, or `POINT` alone for its first pass (a point may hold colons).
            match v.rsplit_once(':').and_then(|(p, n)| Some((p, n.parse().ok()?))) {
                Some((point, n)) => Some((point.to_string(), n)),
                None => Some((v.clone(), 1)),
            }
        })
        .as_ref()
}

/// Whether a point is set (to skip naming points nobody waits for).
pub fn armed() -> bool {
    target().is_some()
}

static PASSED: AtomicUsize = AtomicUsize::new(0);

/// Passes the point `name`; dies here when it is the target's `N`-th time.
pub fn point(name: &str) {
    let Some((point, n)) = target() else { return };
    if point == name && PASSED.fetch_add(1, Ordering::SeqCst) + 1 == *n {
        eprintln!("IM360_KILL_AT: killed at {name}:{n}");
        #[cfg(unix)]
        // SAFETY: sends a signal to this process; nothing runs after it.
        unsafe {
            libc::raise(libc::SIGKILL);
        }
        std::process::abort();
    }
}
