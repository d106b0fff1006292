//! SIGTERM, SIGINT and SIGHUP to a service (what `timeout`, systemd, `docker stop`, a closed
//! terminal and a supervisor that is gone send): the service stops within a second, saying so,
//! with exit code 1, rather than dying mid-step without a word (docs/faults.md, "Termination").

use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// What a service does when it is told to stop.
pub enum OnSignal {
    /// Note it for [`requested`], which the service's loop reads (the time-master, which ends
    /// the run for everyone and writes its files).
    Flag,
    /// Exit at once with code 1, logging `name` (a participant: it writes no file, and its
    /// time-master sees it gone).
    Exit(String),
}

/// Installs the handler of the three signals, once per process (a later call is refused by the
/// signal crate, and warned of).
pub fn install(on_signal: OnSignal) {
    let installed = ctrlc::set_handler(move || match &on_signal {
        OnSignal::Flag => REQUESTED.store(true, Ordering::Relaxed),
        OnSignal::Exit(name) => {
            tracing::error!("{name}: stopped by a signal (SIGTERM, SIGINT or SIGHUP)");
            std::process::exit(1);
        }
    });
    if let Err(e) = installed {
        tracing::warn!("the stop signals will not be handled: {e}");
    }
}

/// Whether a stop signal came since [`install`] with [`OnSignal::Flag`].
pub fn requested() -> bool {
    REQUESTED.load(Ordering::Relaxed)
}
