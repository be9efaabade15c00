//! Building a process's [`Heartbeat`]: name, pid and sequence number once, the state, rate and
//! detail line per beat. Allocation-free, so the real-time control loop uses it too.

use shm_types::{FixedStr, Heartbeat, LoopTiming, ProcessState, Stage, Trace};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// How often processes beat: well inside every heartbeat timeout of `dinobot.toml`.
pub const PERIOD: Duration = Duration::from_millis(100);

/// Makes the heartbeats of one process.
#[derive(Debug, Clone)]
pub struct HeartbeatBuilder {
    process: FixedStr<32>,
    pid: u32,
    seq: u64,
}

impl HeartbeatBuilder {
    /// Heartbeats of the process called `name` (this OS process).
    pub fn new(name: &str) -> Self {
        Self {
            process: FixedStr::new(name),
            pid: std::process::id(),
            seq: 0,
        }
    }

    /// The next heartbeat, stamped `Published` now; `timing` is the control loop's
    /// (`LoopTiming::default()` elsewhere).
    pub fn beat(
        &mut self,
        state: ProcessState,
        rate_hz: f32,
        timing: LoopTiming,
        detail: &str,
    ) -> Heartbeat {
        self.seq += 1;
        let mut trace = Trace::new(self.seq);
        trace.stamp(Stage::Published);
        Heartbeat {
            trace,
            process: self.process,
            pid: self.pid,
            state,
            rate_hz,
            timing,
            detail: FixedStr::new(detail),
        }
    }
}

/// Events in the last second: a heartbeat's `rate_hz` for a process whose output is not
/// periodic (frames sent, frames perceived).
#[derive(Debug, Clone, Default)]
pub struct Rate {
    at: VecDeque<Instant>,
}

impl Rate {
    /// Records an event now.
    pub fn tick(&mut self) {
        let now = Instant::now();
        self.at.push_back(now);
        self.forget_before(now);
    }

    /// Events within the last second.
    pub fn hz(&mut self) -> f32 {
        self.forget_before(Instant::now());
        self.at.len() as f32
    }

    fn forget_before(&mut self, now: Instant) {
        while self
            .at
            .front()
            .is_some_and(|t| now.duration_since(*t) > Duration::from_secs(1))
        {
            self.at.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beats_carry_name_pid_and_a_rising_sequence() {
        let mut b = HeartbeatBuilder::new("camera");
        let one = b.beat(
            ProcessState::Starting,
            0.0,
            LoopTiming::default(),
            "loading",
        );
        let two = b.beat(ProcessState::Running, 30.0, LoopTiming::default(), "ok");
        assert_eq!(one.process.as_str(), "camera");
        assert_eq!(one.pid, std::process::id());
        assert_eq!((one.trace.seq, two.trace.seq), (1, 2));
        assert_eq!(one.detail.as_str(), "loading");
        assert!(two.trace.at(Stage::Published).is_some());
    }

    #[test]
    fn a_rate_counts_the_last_second() {
        let mut r = Rate::default();
        assert_eq!(r.hz(), 0.0);
        r.tick();
        r.tick();
        assert_eq!(r.hz(), 2.0);
    }
}
