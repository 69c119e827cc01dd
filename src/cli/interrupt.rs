//! Ctrl-C (SIGINT, and SIGTERM as a scheduler sends it). Every output is
//! written atomically, so quitting at once loses only the work in flight;
//! a stage that listens (geometry's training) is asked to stop instead,
//! and writes a checkpoint first (a second Ctrl-C quits at once).

use im360::pipeline::interrupt::{Interrupt, EXIT_INTERRUPTED};
use std::sync::atomic::{AtomicU8, Ordering};

/// Installs the handler; call once, before any work.
pub fn install(interrupt: Interrupt) {
    let presses = AtomicU8::new(0);
    let handler = move || {
        if presses.fetch_add(1, Ordering::SeqCst) == 0 && interrupt.request() {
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
