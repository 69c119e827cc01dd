//! Stopping a stage from outside (Ctrl-C, a scheduler's SIGTERM, another
//! thread). Every output is written atomically, so stopping at once loses
//! only the work in flight; the one loop worth stopping gracefully is
//! geometry's training, which writes a checkpoint first. While such a loop
//! listens, [`Interrupt::request`] asks it to stop and says so.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

/// Exit status of a run stopped by a signal (128 + SIGINT), as shells expect.
pub const EXIT_INTERRUPTED: i32 = 130;

#[derive(Clone, Default)]
pub struct Interrupt(Arc<State>);

#[derive(Default)]
struct State {
    requested: AtomicBool,
    listening: AtomicUsize,
}

impl Interrupt {
    /// Asks the stage to stop. True when a loop listens and will stop at
    /// its next checkpoint; false when none does, and the caller should
    /// stop the work itself.
    pub fn request(&self) -> bool {
        self.0.requested.store(true, Ordering::SeqCst);
        self.0.listening.load(Ordering::SeqCst) > 0
    }

    pub fn requested(&self) -> bool {
        self.0.requested.load(Ordering::SeqCst)
    }

    /// While the guard lives, [`Interrupt::request`] reaches this loop.
    pub fn listen(&self) -> Listening<'_> {
        self.0.listening.fetch_add(1, Ordering::SeqCst);
        Listening(self)
    }
}

pub struct Listening<'a>(&'a Interrupt);

impl Listening<'_> {
    pub fn requested(&self) -> bool {
        self.0.requested()
    }
}

impl Drop for Listening<'_> {
    fn drop(&mut self) {
        self.0 .0.listening.fetch_sub(1, Ordering::SeqCst);
    }
}

/// The error a gracefully stopped stage returns, recognised by the command
/// line for its exit status.
#[derive(Debug, thiserror::Error)]
#[error("interrupted {0}; run the same command again to resume")]
pub struct Interrupted(pub String);
