//! The passive recorder: its own thread and iceoryx2 node, reading only trace headers and
//! heartbeats. It never publishes, so nothing in the pipeline waits on it; frames are read in
//! place (the 1.5 MB pixels are never touched or copied).

use shm_types::bus::Ipc;
use shm_types::topics::{Alignments, Embeddings, Frames, Heartbeats, RobotStates};
use shm_types::{Bus, BusError, EstimateStatus, Heartbeat, LoopTiming, Trace, monotonic_ns};
use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::port::subscriber::Subscriber;

/// Poll period while attached. Every robot state repeats the estimate in use, which stays
/// in use for at least one perception period (tens of ms), and a state buffer holds the
/// newest 8 (16 ms at 500 Hz): draining every 10 ms sees every applied estimate and every
/// frame (2-deep buffer at 30 Hz) while waking only 100 times a second.
const POLL_ATTACHED: Duration = Duration::from_millis(10);
/// Poll period of the heartbeat-only baseline (64-deep buffer, ~30 beats/s).
const POLL_BASELINE: Duration = Duration::from_millis(20);

/// Which part of the session a heartbeat fell in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Only heartbeats are read: the control loop as it runs without the recorder.
    Baseline,
    /// The recorder is subscribed to every topic.
    Attached,
}

/// One heartbeat as recorded.
#[derive(Debug, Clone, Copy)]
pub struct Beat {
    /// When the recorder took it (CLOCK_MONOTONIC, ns).
    pub at_ns: u64,
    /// Phase it fell in.
    pub phase: Phase,
    /// Process name.
    pub process: shm_types::FixedStr<32>,
    /// Reported output rate, Hz.
    pub rate_hz: f32,
    /// Loop timing (control only; zero elsewhere).
    pub timing: LoopTiming,
    /// The process's status line (control: mode, real-time treatment, figures).
    pub detail: shm_types::FixedStr<96>,
}

/// One alignment estimate's trace and status.
#[derive(Debug, Clone, Copy)]
pub struct Estimate {
    /// The frame's trace as perception forwarded and stamped it.
    pub trace: Trace,
    /// Whether it carried a usable transform.
    pub valid: bool,
}

/// Everything the recorder saw.
#[derive(Debug, Default)]
pub struct Recording {
    /// When the baseline began and when the recorder attached and detached (ns).
    pub baseline_start_ns: u64,
    /// When the recorder subscribed to the data topics.
    pub attached_ns: u64,
    /// When it stopped reading.
    pub detached_ns: u64,
    /// Camera frames' traces (Captured, Published), in arrival order.
    pub frames: Vec<Trace>,
    /// Alignment estimates, in arrival order.
    pub estimates: Vec<Estimate>,
    /// Embeddings' traces, in arrival order.
    pub embeddings: Vec<Trace>,
    /// The control loop's `RobotState.applied` traces, one per estimate (by frame seq), with
    /// the most complete stamps seen.
    pub applied: Vec<Trace>,
    /// Robot states read while attached (not all of them: see the poll period).
    pub robot_states: u64,
    /// Heartbeats of every process, both phases.
    pub beats: Vec<Beat>,
}

/// Records heartbeats for `baseline`, then attaches to the data topics and records until
/// `stop` is set. Runs on the calling thread (iceoryx2 ports are single-threaded).
pub fn record(
    namespace: &str,
    baseline: Duration,
    stop: &Arc<AtomicBool>,
) -> Result<Recording, BusError> {
    let bus = Bus::with_namespace("profiler", namespace, false)?;
    let heartbeats = bus.subscriber::<Heartbeats>()?;
    let mut rec = Recording {
        baseline_start_ns: monotonic_ns(),
        ..Recording::default()
    };
    let baseline_end = rec.baseline_start_ns + baseline.as_nanos() as u64;
    while monotonic_ns() < baseline_end && !stop.load(Ordering::SeqCst) {
        drain_beats(&heartbeats, Phase::Baseline, &mut rec.beats);
        std::thread::sleep(POLL_BASELINE);
    }
    let ports = DataPorts::open(&bus)?;
    rec.attached_ns = monotonic_ns();
    let mut applied = AppliedLog::default();
    while !stop.load(Ordering::SeqCst) {
        drain_beats(&heartbeats, Phase::Attached, &mut rec.beats);
        ports.drain(&mut rec, &mut applied);
        std::thread::sleep(POLL_ATTACHED);
    }
    rec.detached_ns = monotonic_ns();
    rec.applied = applied.into_sorted();
    Ok(rec)
}

struct DataPorts {
    frames: Subscriber<Ipc, shm_types::RgbdFrame, ()>,
    alignments: Subscriber<Ipc, shm_types::AlignmentEstimate, ()>,
    embeddings: Subscriber<Ipc, shm_types::Embedding, ()>,
    states: Subscriber<Ipc, shm_types::RobotState, ()>,
}

impl DataPorts {
    fn open(bus: &Bus) -> Result<Self, BusError> {
        Ok(Self {
            frames: bus.subscriber::<Frames>()?,
            alignments: bus.subscriber::<Alignments>()?,
            embeddings: bus.subscriber::<Embeddings>()?,
            states: bus.subscriber::<RobotStates>()?,
        })
    }

    fn drain(&self, rec: &mut Recording, applied: &mut AppliedLog) {
        // Only the header of a frame is read; the sample goes back at once.
        while let Ok(Some(f)) = self.frames.receive() {
            rec.frames.push(f.payload().trace);
        }
        while let Ok(Some(a)) = self.alignments.receive() {
            let a = a.payload();
            rec.estimates.push(Estimate {
                trace: a.trace,
                valid: a.status == EstimateStatus::Valid,
            });
        }
        while let Ok(Some(e)) = self.embeddings.receive() {
            rec.embeddings.push(e.payload().trace);
        }
        while let Ok(Some(s)) = self.states.receive() {
            rec.robot_states += 1;
            applied.note(&s.payload().applied);
        }
    }
}

fn drain_beats(sub: &Subscriber<Ipc, Heartbeat, ()>, phase: Phase, out: &mut Vec<Beat>) {
    while let Ok(Some(hb)) = sub.receive() {
        let hb = hb.payload();
        out.push(Beat {
            at_ns: monotonic_ns(),
            phase,
            process: hb.process,
            rate_hz: hb.rate_hz,
            timing: hb.timing,
            detail: hb.detail,
        });
    }
}

/// The applied traces by frame seq. Every robot state repeats the estimate in use, so a trace
/// is seen hundreds of times; the copy with the most stamps wins (Commanded comes a cycle
/// after ControlReceived at most).
#[derive(Default)]
struct AppliedLog {
    by_seq: HashMap<u64, Trace>,
}

impl AppliedLog {
    fn note(&mut self, t: &Trace) {
        if t.seq == 0 {
            return; // control is not servoing on anything (or does not stamp yet)
        }
        let stamped = |t: &Trace| t.stamps_ns.iter().filter(|&&s| s != 0).count();
        let slot = self.by_seq.entry(t.seq).or_insert(*t);
        if stamped(t) > stamped(slot) {
            *slot = *t;
        }
    }

    fn into_sorted(self) -> Vec<Trace> {
        let mut v: Vec<Trace> = self.by_seq.into_values().collect();
        v.sort_by_key(|t| t.seq);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::Stage;

    #[test]
    fn applied_log_keeps_one_trace_per_estimate_with_most_stamps() {
        let mut log = AppliedLog::default();
        let mut t = Trace::new(7);
        t.stamps_ns[Stage::Captured as usize] = 10;
        t.stamps_ns[Stage::ControlReceived as usize] = 50;
        log.note(&t);
        let mut full = t;
        full.stamps_ns[Stage::Commanded as usize] = 60;
        log.note(&full);
        log.note(&t); // an older copy must not replace the fuller one
        log.note(&Trace::default()); // all zero: nothing applied
        let v = log.into_sorted();
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].at(Stage::Commanded), Some(60));
    }
}
