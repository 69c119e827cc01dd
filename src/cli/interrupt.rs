//! Ctrl-C (SIGINT, and SIGTERM as a scheduler sends it). Every output is
//! written atomically, so quitting at once loses only the work in flight;
//! the one loop worth stopping gracefully is geometry's training, which
//! then writes a checkpoint first (a second Ctrl-C quits at once).

use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};

/// Exit status of a run stopped by a signal (128 + SIGINT), as shells expect.
pub const EXIT_INTERRUPTED: i32 = 130;

static GRACEFUL: AtomicBool = AtomicBool::new(false);
static PRESSES: AtomicU8 = AtomicU8::new(0);

/// Installs the handler; call once, before any work.
pub fn install() {
    let handler = || {
        let n = PRESSES.fetch_add(1, Ordering::SeqCst);
        if n == 0 && GRACEFUL.load(Ordering::SeqCst) {
            eprintln!("\ninterrupted: writing a checkpoint after this step (Ctrl-C again to quit now)");
        } else {
            eprintln!("\ninterrupted: outputs written so far are complete; run the same command again to resume");
            std::process::exit(EXIT_INTERRUPTED);
        }
    };
    if let Err(e) = ctrlc::set_handler(handler) {
        log::warn!("cannot handle Ctrl-C ({e}); an interrupted run still resumes from its last complete output");
    }
}

/// While the guard lives, the first Ctrl-C only sets [`requested`].
pub struct Graceful;

impl Graceful {
    pub fn begin() -> Self {
        GRACEFUL.store(true, Ordering::SeqCst);
        Graceful
    }

    /// Whether a Ctrl-C asked the loop to stop.
    pub fn requested(&self) -> bool {
        PRESSES.load(Ordering::SeqCst) > 0
    }
}

impl Drop for Graceful {
    fn drop(&mut self) {
        GRACEFUL.store(false, Ordering::SeqCst);
    }
}

/// The error a gracefully stopped stage returns, recognised by `main`
/// for its exit status.
#[derive(Debug, thiserror::Error)]
#[error("interrupted {0}; run the same command again to resume")]
pub struct Interrupted(pub String);
