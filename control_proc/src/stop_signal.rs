//! SIGINT and SIGTERM as a flag the loop reads each cycle without taking a lock.
//!
//! Why not iceoryx2's `SignalHandler::termination_requested()`: it locks the handler's
//! process-wide mutex on every call, a lock the real-time loop would take 500 times a second.
//! `ctrlc` turns the signal into a call on its own normal-priority thread, which sets the
//! flag; the loop's read is one atomic load.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);
static INSTALLED: OnceLock<Result<(), String>> = OnceLock::new();

/// The process's SIGINT/SIGTERM handler could not be installed.
#[derive(Debug, thiserror::Error)]
#[error("installing the SIGINT/SIGTERM handler: {0}")]
pub struct InstallError(String);

/// Installs the handler (once per process; later calls return the first call's result).
/// Call it before the loop thread goes real-time, so that the handler's thread keeps the
/// normal policy. Without it a signal is not seen by [`requested`].
pub fn install() -> Result<(), InstallError> {
    INSTALLED
        .get_or_init(|| {
            ctrlc::set_handler(|| REQUESTED.store(true, Ordering::Release))
                .map_err(|e| e.to_string())
        })
        .clone()
        .map_err(InstallError)
}

/// Whether SIGINT or SIGTERM arrived since [`install`]. It stays true: a stop request is
/// not consumed by reading it.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::Acquire)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    #[test]
    fn sigterm_sets_the_flag_and_reading_it_does_not_clear_it() {
        install().unwrap();
        install().expect("a second install is the first one's result");
        // SAFETY: raise(3) of a signal whose handler was just installed.
        assert_eq!(unsafe { libc::raise(libc::SIGTERM) }, 0);
        let deadline = Instant::now() + Duration::from_secs(5);
        while !requested() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!(requested(), "SIGTERM did not reach the flag within 5 s");
        assert!(requested(), "reading the flag cleared it");
    }
}
