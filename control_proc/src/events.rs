//! Things worth a log line that happen on the loop thread. The loop must not format,
//! allocate or wait on a lock, so it sends small `Copy` events through a bounded lock-free
//! queue ([`crate::handoff`]) and a logger thread turns them into `tracing` lines.

use crate::handoff::{self, Receiver, Sender};
use crate::robot::RobotError;
use shm_types::{CommandKind, ControlMode, JobFailure};
use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// Something that happened in the control loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// A command was accepted.
    Command {
        /// Its kind.
        kind: CommandKind,
        /// The job it started (0 = none).
        job_id: u64,
    },
    /// A command was refused.
    Rejected {
        /// Its kind.
        kind: CommandKind,
        /// Why.
        reason: &'static str,
    },
    /// A job finished successfully.
    JobDone {
        /// The mode it ran in.
        mode: ControlMode,
        /// Its id.
        job_id: u64,
        /// Estimates applied / samples played.
        steps: u32,
    },
    /// A servo settled where refined estimates agree, none confident enough to claim
    /// (`control.servo.settle_estimates`); the arm is at rest.
    JobSettled {
        /// Its id.
        job_id: u64,
        /// Estimates applied.
        steps: u32,
    },
    /// A job ended without success; the arm is brought to rest.
    JobFailed {
        /// The mode it ran in.
        mode: ControlMode,
        /// Its id.
        job_id: u64,
        /// Why.
        failure: JobFailure,
    },
    /// An input went stale: zero velocity.
    WatchdogTripped {
        /// Which input.
        input: &'static str,
        /// Its timeout, ms.
        timeout_ms: u64,
    },
    /// A stale input is fresh again.
    WatchdogCleared {
        /// Which input.
        input: &'static str,
    },
    /// Alignment estimates are being ignored (reported when the reason changes).
    EstimateIgnored {
        /// Why.
        reason: &'static str,
    },
    /// The arm reached the workspace boundary.
    WorkspaceClamped,
    /// A replay trajectory is ready.
    ReplayLoaded {
        /// Job id.
        job_id: u64,
        /// Samples.
        samples: usize,
        /// Duration, seconds.
        duration_s: f64,
    },
    /// The robot backend reported an error; zero velocity was commanded.
    RobotFault(RobotError),
    /// The robot reads again after a fault.
    RobotRecovered,
    /// Shared memory misbehaved.
    Ipc {
        /// What failed.
        what: &'static str,
    },
    /// Shutdown began.
    ShutdownRequested {
        /// Signal or command.
        by: &'static str,
    },
}

impl fmt::Display for Event {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Event::Command { kind, job_id } => {
                write!(f, "command {kind:?} accepted (job {job_id})")
            }
            Event::Rejected { kind, reason } => write!(f, "command {kind:?} rejected: {reason}"),
            Event::JobDone {
                mode,
                job_id,
                steps,
            } => {
                write!(f, "{mode:?} job {job_id} done after {steps} steps")
            }
            Event::JobSettled { job_id, steps } => write!(
                f,
                "Servo job {job_id} settled after {steps} estimates, none confident: unverified"
            ),
            Event::JobFailed {
                mode,
                job_id,
                failure,
            } => {
                write!(
                    f,
                    "{mode:?} job {job_id} failed: {failure}; arm brought to rest"
                )
            }
            Event::WatchdogTripped { input, timeout_ms } => write!(
                f,
                "watchdog: no fresh {input} for {timeout_ms} ms, commanding zero velocity"
            ),
            Event::WatchdogCleared { input } => write!(f, "watchdog: {input} fresh again"),
            Event::EstimateIgnored { reason } => {
                write!(f, "ignoring alignment estimates: {reason}")
            }
            Event::WorkspaceClamped => write!(f, "arm stopped at the workspace boundary"),
            Event::ReplayLoaded {
                job_id,
                samples,
                duration_s,
            } => write!(
                f,
                "replay job {job_id}: {samples} samples, {duration_s:.2} s"
            ),
            Event::RobotFault(e) => write!(f, "robot: {e}; commanding zero velocity"),
            Event::RobotRecovered => write!(f, "robot: reading again"),
            Event::Ipc { what } => write!(f, "shared memory: {what}"),
            Event::ShutdownRequested { by } => {
                write!(f, "shutdown requested by {by}: decelerating to rest")
            }
        }
    }
}

impl Event {
    /// Whether it is a warning rather than information.
    pub fn is_warning(&self) -> bool {
        matches!(
            self,
            Event::Rejected { .. }
                | Event::JobFailed { .. }
                | Event::WatchdogTripped { .. }
                | Event::WorkspaceClamped
                | Event::RobotFault(_)
                | Event::Ipc { .. }
        )
    }
}

/// The loop's end of the event channel. Sending never blocks or allocates; when the logger
/// falls behind, events are counted as dropped instead.
#[derive(Debug, Clone)]
pub struct EventSink {
    tx: Sender<Event>,
    dropped: Arc<AtomicU64>,
}

/// Capacity of the event channel.
pub const EVENT_CAPACITY: usize = 256;

impl EventSink {
    /// A sink and the receiver its events arrive on.
    pub fn channel() -> (Self, Receiver<Event>) {
        let (tx, rx) = handoff::bounded(EVENT_CAPACITY);
        let sink = Self {
            tx,
            dropped: Arc::new(AtomicU64::new(0)),
        };
        (sink, rx)
    }

    /// A sink whose events nobody reads (they count as dropped), for in-process runs that
    /// learn how jobs ended from the controller's status.
    pub fn discarding() -> Self {
        Self::channel().0
    }

    /// A sink whose events go to `tracing` from a background thread. The thread ends once
    /// every clone of the sink is dropped; join it to flush the last lines before exiting.
    pub fn to_log() -> (Self, std::thread::JoinHandle<()>) {
        let (sink, rx) = Self::channel();
        let handle = std::thread::Builder::new()
            .name("control-log".into())
            .spawn(move || {
                for ev in rx {
                    if ev.is_warning() {
                        tracing::warn!("{ev}");
                    } else {
                        tracing::info!("{ev}");
                    }
                }
            })
            .expect("spawning the log thread");
        (sink, handle)
    }

    /// Sends `ev` if there is room.
    pub fn send(&self, ev: Event) {
        if self.tx.try_send(ev).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Events that could not be sent.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}
