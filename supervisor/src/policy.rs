//! Whether, and after how long, a process that ended is started again.

use crate::config::{ProcessSpec, RestartPolicy};
use shm_types::ProcessState;
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// How a run of a process ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ending {
    /// Exit status 0.
    Clean,
    /// Non-zero exit or a signal; the text says which.
    Failed(String),
    /// No heartbeat within the timeout; it was killed. The text says which timeout.
    Hung(String),
    /// Asked to restart by an operator (`supervisor restart NAME`).
    Requested,
}

impl Ending {
    /// Whether this counts as a failure for the `on-failure` policy.
    pub fn is_failure(&self) -> bool {
        matches!(self, Ending::Failed(_) | Ending::Hung(_))
    }
}

/// What to do about an ended process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Decision {
    /// Start it again after `delay`; `attempt` counts restarts in the window, from 1.
    Restart {
        /// Wait before respawning.
        delay: Duration,
        /// Restarts within the window including this one.
        attempt: u32,
    },
    /// The policy says not to restart after this kind of ending.
    Leave,
    /// Too many restarts within the window.
    GiveUp {
        /// Restarts already made within the window.
        restarts: u32,
    },
}

/// Restart bookkeeping of one process: the policy plus recent restart times.
#[derive(Debug, Clone)]
pub struct RestartTracker {
    policy: RestartPolicy,
    max_restarts: u32,
    window: Duration,
    backoff: Duration,
    backoff_max: Duration,
    recent: VecDeque<Instant>,
    total: u32,
}

impl RestartTracker {
    /// Tracker with the settings of `spec`.
    pub fn new(spec: &ProcessSpec) -> Self {
        Self {
            policy: spec.restart,
            max_restarts: spec.max_restarts,
            window: Duration::from_millis(spec.restart_window_ms),
            backoff: Duration::from_millis(spec.backoff_ms),
            backoff_max: Duration::from_millis(spec.backoff_max_ms),
            recent: VecDeque::new(),
            total: 0,
        }
    }

    /// Restarts made since the supervisor started (for status).
    pub fn total(&self) -> u32 {
        self.total
    }

    /// Decides what follows `ending` at `now`, and records a restart if there is one.
    ///
    /// An operator's request always restarts at once and does not count against the limit:
    /// the limit is there to stop crash loops, not people.
    pub fn decide(&mut self, ending: &Ending, now: Instant) -> Decision {
        if *ending == Ending::Requested {
            self.total += 1;
            return Decision::Restart {
                delay: Duration::ZERO,
                attempt: 0,
            };
        }
        let wanted = match self.policy {
            RestartPolicy::Never => false,
            RestartPolicy::OnFailure => ending.is_failure(),
            RestartPolicy::Always => true,
        };
        if !wanted {
            return Decision::Leave;
        }
        while let Some(&t) = self.recent.front() {
            if now.saturating_duration_since(t) > self.window {
                self.recent.pop_front();
            } else {
                break;
            }
        }
        let made = self.recent.len() as u32;
        if made >= self.max_restarts {
            return Decision::GiveUp { restarts: made };
        }
        self.recent.push_back(now);
        self.total += 1;
        Decision::Restart {
            delay: self.delay(made),
            attempt: made + 1,
        }
    }

    /// `backoff * 2^n`, capped.
    fn delay(&self, n: u32) -> Duration {
        let factor = 1u32.checked_shl(n).unwrap_or(u32::MAX);
        self.backoff
            .checked_mul(factor)
            .unwrap_or(self.backoff_max)
            .min(self.backoff_max)
    }
}

/// Why a running process counts as hung, or `None` while it is not. `since_spawn` is how long
/// ago it was started; `last_beat` its last heartbeat's state and age.
///
/// - Before its first heartbeat it has `startup_timeout` to send one.
/// - While its last heartbeat says `Starting` (fetching or loading a model), silence is
///   allowed up to `startup_timeout` after the spawn: the start-up grace. Beyond it, a
///   process still starting must beat like any other.
/// - Otherwise `heartbeat_timeout` of silence is a hang.
///
/// Exactly at a timeout is not yet a hang.
pub fn hang(
    since_spawn: Duration,
    last_beat: Option<(ProcessState, Duration)>,
    heartbeat_timeout: Duration,
    startup_timeout: Duration,
) -> Option<String> {
    let ms = |d: Duration| d.as_millis();
    match last_beat {
        None if since_spawn > startup_timeout => Some(format!(
            "no first heartbeat within startup_timeout_ms = {}",
            ms(startup_timeout)
        )),
        None => None,
        Some((ProcessState::Starting, _)) if since_spawn <= startup_timeout => None,
        Some((state, silence)) if silence > heartbeat_timeout => Some(format!(
            "no heartbeat for {} ms (timeout {} ms){}",
            ms(silence),
            ms(heartbeat_timeout),
            if state == ProcessState::Starting {
                format!(
                    ", still starting after startup_timeout_ms = {}",
                    ms(startup_timeout)
                )
            } else {
                String::new()
            }
        )),
        Some(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use std::path::Path;

    fn tracker(extra: &str) -> RestartTracker {
        let text = format!(
            "[pipeline]\nhalt_target = \"\"\n[[process]]\nname = \"p\"\nexec = \"x\"\n{extra}\n"
        );
        RestartTracker::new(&Config::parse(&text, Path::new("p.toml")).unwrap().processes[0])
    }

    fn failed() -> Ending {
        Ending::Failed("exit code 1".into())
    }

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn backoff_doubles_up_to_the_cap() {
        let mut t = tracker("backoff_ms = 100\nbackoff_max_ms = 350\nmax_restarts = 10");
        let now = Instant::now();
        let delays: Vec<_> = (0..5)
            .map(|_| match t.decide(&failed(), now) {
                Decision::Restart { delay, .. } => delay,
                d => panic!("expected a restart, got {d:?}"),
            })
            .collect();
        assert_eq!(delays, [ms(100), ms(200), ms(350), ms(350), ms(350)]);
        assert_eq!(t.total(), 5);
    }

    #[test]
    fn gives_up_after_max_restarts_in_window_then_recovers() {
        let mut t = tracker("max_restarts = 2\nrestart_window_ms = 1000");
        let t0 = Instant::now();
        assert!(matches!(
            t.decide(&failed(), t0),
            Decision::Restart { attempt: 1, .. }
        ));
        assert!(matches!(
            t.decide(&failed(), t0 + ms(10)),
            Decision::Restart { attempt: 2, .. }
        ));
        assert_eq!(
            t.decide(&failed(), t0 + ms(20)),
            Decision::GiveUp { restarts: 2 }
        );
        // Once the old restarts leave the window, the backoff starts small again.
        assert_eq!(
            t.decide(&failed(), t0 + ms(1500)),
            Decision::Restart {
                delay: ms(200),
                attempt: 1
            }
        );
    }

    #[test]
    fn on_failure_leaves_clean_exits() {
        let mut t = tracker("restart = \"on-failure\"");
        assert_eq!(t.decide(&Ending::Clean, Instant::now()), Decision::Leave);
        assert!(matches!(
            t.decide(&Ending::Hung("silent".into()), Instant::now()),
            Decision::Restart { .. }
        ));
    }

    #[test]
    fn always_restarts_clean_exits_and_never_restarts_nothing() {
        let mut a = tracker("restart = \"always\"");
        assert!(matches!(
            a.decide(&Ending::Clean, Instant::now()),
            Decision::Restart { .. }
        ));
        let mut n = tracker("restart = \"never\"");
        assert_eq!(n.decide(&failed(), Instant::now()), Decision::Leave);
        assert_eq!(
            n.decide(&Ending::Hung("silent".into()), Instant::now()),
            Decision::Leave
        );
    }

    #[test]
    fn requested_restart_is_immediate_and_not_limited() {
        let mut t = tracker("restart = \"never\"\nmax_restarts = 0");
        for _ in 0..3 {
            assert_eq!(
                t.decide(&Ending::Requested, Instant::now()),
                Decision::Restart {
                    delay: Duration::ZERO,
                    attempt: 0
                }
            );
        }
        assert_eq!(t.total(), 3);
    }

    #[test]
    fn zero_max_restarts_gives_up_at_once() {
        let mut t = tracker("max_restarts = 0");
        assert_eq!(
            t.decide(&failed(), Instant::now()),
            Decision::GiveUp { restarts: 0 }
        );
    }

    #[test]
    fn a_silent_process_is_hung_only_past_its_timeout() {
        let (hb, up) = (ms(1000), ms(10_000));
        let running = |silence| Some((ProcessState::Running, ms(silence)));
        assert_eq!(
            hang(ms(60_000), running(1000), hb, up),
            None,
            "exactly at the timeout"
        );
        let why = hang(ms(60_000), running(1001), hb, up).unwrap();
        assert!(
            why.contains("no heartbeat for 1001 ms (timeout 1000 ms)"),
            "{why}"
        );
        assert_eq!(
            hang(ms(10_000), None, hb, up),
            None,
            "exactly at the startup timeout"
        );
        let why = hang(ms(10_001), None, hb, up).unwrap();
        assert!(why.contains("startup_timeout_ms = 10000"), "{why}");
    }

    #[test]
    fn a_process_still_starting_has_the_startup_grace_then_must_beat() {
        let (hb, up) = (ms(3000), ms(120_000));
        // The first run's perception fetching the model: silent for longer than its
        // heartbeat timeout, but within the start-up window.
        let starting = |silence| Some((ProcessState::Starting, ms(silence)));
        assert_eq!(hang(ms(9000), starting(3017), hb, up), None);
        assert_eq!(hang(ms(120_000), starting(100_000), hb, up), None);
        let why = hang(ms(120_001), starting(3001), hb, up).unwrap();
        assert!(why.contains("still starting"), "{why}");
        assert_eq!(
            hang(ms(300_000), starting(100), hb, up),
            None,
            "still beating"
        );
        // Once it reported Running, the heartbeat timeout applies at once.
        let running = Some((ProcessState::Running, ms(3017)));
        assert!(hang(ms(9000), running, hb, up).is_some());
    }
}
