//! Waiting for periodic data with low wake-up latency: block until shortly before the next
//! arrival is due, then spin on a cheap readiness check, then block again.
//!
//! Waking a blocked receiver (iceoryx2's event service is a Unix datagram socket; a socket
//! read is the same kind of wake-up) costs tens of microseconds, most of a zero-copy frame's
//! latency. A consumer of a periodic stream (camera frames at 30 Hz) knows roughly when the
//! next sample is due: [`Waiter`] learns the period from the arrivals it is told about and
//! spins only in a short window around the due time, so it pays the wake-up only when a
//! sample is early or late (`WaitPolicy::LOW_LATENCY`: 6-12 % of a core at 30 Hz; streams
//! faster than about 40 Hz only block). Transport-agnostic: the caller
//! passes `ready` (e.g. `Subscriber::has_samples`) and `block` (e.g. `Listener::timed_wait`).

use crate::bus::Ipc;
use crate::time::monotonic_ns;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{FileDescriptorBased, IceoryxSend, ZeroCopySend};
use std::fmt::Debug;
use std::time::Duration;

/// Why waiting for samples failed.
#[derive(Debug, thiserror::Error)]
pub enum WaitError {
    /// The subscriber could not check its connections.
    #[error("checking the subscriber for samples failed: {0}")]
    Samples(String),
    /// The event listener failed.
    #[error("waiting on the event listener failed: {0}")]
    Listener(String),
    /// ppoll on the listener's descriptor failed.
    #[error("polling the event listener failed: {0}")]
    Poll(std::io::Error),
}

/// How a [`Waiter`] waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitPolicy {
    /// Block until the transport wakes us (no spinning).
    Block,
    /// Block until `guard` before the next arrival is due, then spin until it comes or
    /// `spin` has passed, then block. Without a known period, spin `spin` first. Streams
    /// faster than one sample per [`MIN_SPIN_PERIOD_FACTOR`] `x (guard + spin)` only block:
    /// their receiver is rarely idle long, and spinning on a small machine would take the
    /// core the sender needs.
    SpinThenBlock {
        /// Spin window opened this long before the due time.
        guard: Duration,
        /// Longest spin per wait.
        spin: Duration,
    },
}

impl WaitPolicy {
    /// The policy the benchmarks measure: the window opens 2 ms before the due time and
    /// spins at most 4 ms (6-12 % of a core at 30 Hz). The window is wide because on a
    /// loaded 2-core machine the early wake-up itself is delayed by the scheduler: with
    /// 0.5 ms only 12-21 % of frames were caught spinning at load 6-8, with 2 ms 65 % at
    /// load 4.4.
    pub const LOW_LATENCY: WaitPolicy = WaitPolicy::SpinThenBlock {
        guard: Duration::from_millis(2),
        spin: Duration::from_millis(4),
    };

    /// Its name in tables and JSON.
    pub fn name(&self) -> &'static str {
        match self {
            WaitPolicy::Block => "block",
            WaitPolicy::SpinThenBlock { .. } => "spin-then-block",
        }
    }
}

/// See [`WaitPolicy::SpinThenBlock`].
pub const MIN_SPIN_PERIOD_FACTOR: u64 = 4;

/// Inter-arrival gaps remembered for the period estimate.
const GAPS: usize = 8;

/// What to do next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    /// Block until this time (ns) unless woken earlier.
    BlockUntil(u64),
    /// Spin until this time (ns).
    SpinUntil(u64),
}

/// A waiter for one periodic stream (see the module doc).
#[derive(Debug, Clone)]
pub struct Waiter {
    policy: WaitPolicy,
    last_arrival_ns: Option<u64>,
    gaps: [u64; GAPS],
    /// Recent arrivals (the last `filled + 1`), for the schedule's phase.
    arrivals: [u64; GAPS + 1],
    next_arrival: usize,
    seen: usize,
    filled: usize,
    next_gap: usize,
    /// Spin time spent, ns (its CPU cost).
    pub spun_ns: u64,
    /// Waits that ended while spinning (the wake-up saved).
    pub caught_spinning: u64,
    /// Waits that ended otherwise (ready at once, or after blocking).
    pub caught_otherwise: u64,
}

impl Waiter {
    /// A waiter with no arrivals seen yet.
    pub fn new(policy: WaitPolicy) -> Self {
        Self {
            policy,
            last_arrival_ns: None,
            gaps: [0; GAPS],
            arrivals: [0; GAPS + 1],
            next_arrival: 0,
            seen: 0,
            filled: 0,
            next_gap: 0,
            spun_ns: 0,
            caught_spinning: 0,
            caught_otherwise: 0,
        }
    }

    /// The policy.
    pub fn policy(&self) -> WaitPolicy {
        self.policy
    }

    /// Books an arrival at `now_ns` (call it for each sample taken, so the period is learnt).
    pub fn arrived(&mut self, now_ns: u64) {
        if let Some(last) = self.last_arrival_ns
            && now_ns > last
        {
            self.gaps[self.next_gap] = now_ns - last;
            self.next_gap = (self.next_gap + 1) % GAPS;
            self.filled = (self.filled + 1).min(GAPS);
        }
        self.last_arrival_ns = Some(now_ns);
        self.arrivals[self.next_arrival] = now_ns;
        self.next_arrival = (self.next_arrival + 1) % self.arrivals.len();
        self.seen = (self.seen + 1).min(self.arrivals.len());
    }

    /// When the next sample is due: arrivals are a regular schedule plus delays (the
    /// sender's and our own wake-ups), so the least delayed recent arrival, carried forward
    /// by whole periods, marks the schedule; a late last arrival does not push it back.
    pub fn next_due_ns(&self) -> Option<u64> {
        let (last, period) = (self.last_arrival_ns?, self.period_ns()?.max(1));
        let due = self.arrivals[..self.seen]
            .iter()
            .map(|&a| {
                let periods = ((last - a) as f64 / period as f64).round() as u64 + 1;
                a + periods * period
            })
            .min()
            .unwrap_or(last + period);
        // Never before the last arrival: a schedule that drifted early is no schedule.
        Some(due.max(last + 1))
    }

    /// The period estimate: the median of the recent gaps (a dropped or stalled sample does
    /// not move it).
    pub fn period_ns(&self) -> Option<u64> {
        if self.filled == 0 {
            return None;
        }
        let mut g = self.gaps[..self.filled].to_vec();
        g.sort_unstable();
        Some(g[g.len() / 2])
    }

    /// The next step at `now`, before `deadline` (ns).
    fn step(&self, now: u64, deadline: u64, spin_started: Option<u64>) -> Step {
        let WaitPolicy::SpinThenBlock { guard, spin } = self.policy else {
            return Step::BlockUntil(deadline);
        };
        let (guard, spin) = (guard.as_nanos() as u64, spin.as_nanos() as u64);
        if let Some(started) = spin_started {
            // One spin window per wait: after it, only the transport's wake-up is left.
            let end = started + spin;
            return if now < end {
                Step::SpinUntil(end.min(deadline))
            } else {
                Step::BlockUntil(deadline)
            };
        }
        let wake = match (self.next_due_ns(), self.period_ns()) {
            (_, Some(period)) if period < MIN_SPIN_PERIOD_FACTOR * (guard + spin) => {
                return Step::BlockUntil(deadline);
            }
            (Some(due), _) => due.saturating_sub(guard),
            _ => now,
        };
        if now < wake {
            Step::BlockUntil(wake.min(deadline))
        } else {
            Step::SpinUntil((now + spin).min(deadline))
        }
    }

    /// Waits until `ready()` says true (returns true) or `timeout` passes (false). `block(d)`
    /// must return when woken by the transport or after `d`, whichever is first; spurious
    /// or stale wake-ups are fine (readiness is re-checked).
    pub fn wait<E>(
        &mut self,
        timeout: Duration,
        mut ready: impl FnMut() -> Result<bool, E>,
        mut block: impl FnMut(Duration) -> Result<(), E>,
    ) -> Result<bool, E> {
        let start = monotonic_ns();
        let deadline = start + timeout.as_nanos() as u64;
        let mut spin_from = None;
        let mut spin_over = false;
        loop {
            let spun = |waiter: &mut Self, from: Option<u64>, over: bool| {
                if let (Some(s), false) = (from, over) {
                    waiter.spun_ns += monotonic_ns().saturating_sub(s);
                }
            };
            if ready()? {
                spun(self, spin_from, spin_over);
                if spin_from.is_some() && !spin_over {
                    self.caught_spinning += 1;
                } else {
                    self.caught_otherwise += 1;
                }
                return Ok(true);
            }
            let now = monotonic_ns();
            if now >= deadline {
                spun(self, spin_from, spin_over);
                return Ok(false);
            }
            match self.step(now, deadline, spin_from) {
                Step::BlockUntil(until) => {
                    // After a spin window only the transport's wake-up is left.
                    spun(self, spin_from, spin_over);
                    spin_over |= spin_from.is_some();
                    block(Duration::from_nanos(until.saturating_sub(now).max(1)))?;
                }
                Step::SpinUntil(_) => {
                    spin_from.get_or_insert(now);
                    std::hint::spin_loop();
                }
            }
        }
    }
}

impl Waiter {
    /// Waits until `subscriber` holds a sample (true) or `timeout` passes (false), woken by
    /// `listener`, the same topic's event service (see `Bus::listener`). Call
    /// [`Waiter::arrived`] for each sample then taken. A signal cuts the wait short, as a
    /// spurious wake-up would (the caller's loop decides what a signal means).
    pub fn wait_for_samples<T: IceoryxSend + Debug + ?Sized, H: Debug + ZeroCopySend>(
        &mut self,
        subscriber: &Subscriber<Ipc, T, H>,
        listener: &Listener<Ipc>,
        timeout: Duration,
    ) -> Result<bool, WaitError> {
        let precise = self.policy != WaitPolicy::Block;
        self.wait(
            timeout,
            || {
                subscriber
                    .has_samples()
                    .map_err(|e| WaitError::Samples(format!("{e:?}")))
            },
            |d| {
                if precise {
                    block_precisely(listener, d)
                } else {
                    block_in_listener(listener, d)
                }
            },
        )
    }
}

/// Blocks in the listener (a socket read): the cheapest wake-up, but its timeout is a socket
/// option counted in kernel ticks (4 ms here), too coarse to wake just before a sample is due.
fn block_in_listener(listener: &Listener<Ipc>, d: Duration) -> Result<(), WaitError> {
    match listener.timed_wait(|_| {}, d) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(WaitError::Listener(format!("{e:?}"))),
    }
}

/// Blocks in ppoll on the listener's descriptor, whose timeout is precise, then takes the
/// notifications (or the descriptor stays readable).
fn block_precisely(listener: &Listener<Ipc>, d: Duration) -> Result<(), WaitError> {
    // SAFETY: the descriptor lives as long as `listener`; it is only polled.
    let fd = unsafe { listener.file_descriptor().native_handle() };
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ns = d.as_nanos().min(i64::MAX as u128) as i64;
    let ts = libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: one valid pollfd and a valid timespec for the duration of the call.
    let n = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    if n < 0 {
        let e = std::io::Error::last_os_error();
        return if e.kind() == std::io::ErrorKind::Interrupted {
            Ok(())
        } else {
            Err(WaitError::Poll(e))
        };
    }
    if n > 0 {
        match listener.try_wait(|_| {}) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
            Err(e) => return Err(WaitError::Listener(format!("{e:?}"))),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    const POLICY: WaitPolicy = WaitPolicy::SpinThenBlock {
        guard: Duration::from_micros(500),
        spin: Duration::from_millis(2),
    };

    /// A sample sent `after` by another process-like party (its own node, its own thread).
    fn send_heartbeat_later(ns: String, after: Duration) -> std::thread::JoinHandle<()> {
        std::thread::spawn(move || {
            let bus = crate::Bus::with_namespace("wait_sender", &ns, false).unwrap();
            let publisher = bus.publisher::<crate::topics::Heartbeats>().unwrap();
            let notifier = bus.notifier::<crate::topics::Heartbeats>().unwrap();
            std::thread::sleep(after);
            publisher.send_copy(crate::Heartbeat::default()).unwrap();
            notifier.notify().unwrap();
            // Stay until the receiver has seen it (the sample lives in the sender's memory).
            std::thread::sleep(Duration::from_millis(300));
        })
    }

    #[test]
    fn waits_for_samples_on_a_real_bus_with_either_policy() {
        let ns = format!("wait_test_{}", std::process::id());
        let bus = crate::Bus::with_namespace("wait_receiver", &ns, false).unwrap();
        let subscriber = bus.subscriber::<crate::topics::Heartbeats>().unwrap();
        let listener = bus.listener::<crate::topics::Heartbeats>().unwrap();
        for policy in [WaitPolicy::Block, POLICY] {
            let mut w = Waiter::new(policy);
            let t0 = std::time::Instant::now();
            let got = w.wait_for_samples(&subscriber, &listener, Duration::from_millis(20));
            assert!(!got.unwrap(), "{policy:?}: nothing was sent");
            assert!(
                t0.elapsed() >= Duration::from_millis(20),
                "{policy:?}: timed out early"
            );

            let sender = send_heartbeat_later(ns.clone(), Duration::from_millis(30));
            let t0 = std::time::Instant::now();
            let got = w.wait_for_samples(&subscriber, &listener, Duration::from_secs(5));
            assert!(got.unwrap(), "{policy:?}: the sample came");
            assert!(
                t0.elapsed() < Duration::from_secs(2),
                "{policy:?}: woken by it"
            );
            assert!(subscriber.receive().unwrap().is_some());
            sender.join().unwrap();
        }
        drop((subscriber, listener, bus));
        crate::bus::remove_namespace_files(&ns);
    }

    #[test]
    fn period_is_the_median_gap_and_ignores_one_stall() {
        let mut w = Waiter::new(POLICY);
        assert_eq!(w.period_ns(), None);
        for t in [0, 10, 20, 30, 100, 110] {
            w.arrived(t * 1_000_000);
        }
        assert_eq!(w.period_ns(), Some(10_000_000));
    }

    #[test]
    fn a_late_arrival_does_not_push_the_schedule_back() {
        let mut w = Waiter::new(POLICY);
        // 10 ms schedule; the sample at 50 ms came 3 ms late.
        for t in [0, 10, 20, 30, 40, 53] {
            w.arrived(t * 1_000_000);
        }
        assert_eq!(w.next_due_ns(), Some(60_000_000));
        // A dropped sample (none at 70 ms) keeps the phase.
        w.arrived(60_000_000);
        w.arrived(80_000_000);
        assert_eq!(w.period_ns(), Some(10_000_000));
        assert_eq!(w.next_due_ns(), Some(90_000_000));
    }

    #[test]
    fn blocks_until_the_guard_then_spins_then_blocks() {
        let mut w = Waiter::new(POLICY);
        w.arrived(0);
        w.arrived(10_000_000);
        let deadline = 100_000_000;
        // Well before the next sample (due at 20 ms): sleep until 0.5 ms before it.
        assert_eq!(
            w.step(12_000_000, deadline, None),
            Step::BlockUntil(19_500_000)
        );
        // In the window: spin for at most 2 ms from the start of spinning.
        assert_eq!(
            w.step(19_600_000, deadline, None),
            Step::SpinUntil(21_600_000)
        );
        assert_eq!(
            w.step(20_000_000, deadline, Some(19_600_000)),
            Step::SpinUntil(21_600_000)
        );
        // Late sample: the window is over, block until the deadline.
        assert_eq!(
            w.step(21_700_000, deadline, Some(19_600_000)),
            Step::BlockUntil(deadline)
        );
        // No period known yet: spin first (a brief spin before blocking).
        let fresh = Waiter::new(POLICY);
        assert_eq!(fresh.step(5, deadline, None), Step::SpinUntil(2_000_005));
        // A fast stream (1 ms period) only blocks.
        let mut fast = Waiter::new(POLICY);
        (0..4).for_each(|i| fast.arrived(i * 1_000_000));
        assert_eq!(
            fast.step(3_900_000, deadline, None),
            Step::BlockUntil(deadline)
        );
        // Blocking policy never spins.
        let block = Waiter::new(WaitPolicy::Block);
        assert_eq!(block.step(5, deadline, None), Step::BlockUntil(deadline));
    }

    #[test]
    fn wait_returns_on_readiness_and_times_out_without_it() {
        let mut w = Waiter::new(WaitPolicy::Block);
        let polls = Cell::new(0);
        let got = w.wait(
            Duration::from_secs(1),
            || {
                polls.set(polls.get() + 1);
                Ok::<_, ()>(polls.get() >= 3)
            },
            |_| Ok(()),
        );
        assert_eq!(got, Ok(true));
        assert_eq!(polls.get(), 3, "re-checks after each (spurious) wake-up");
        let mut spinning = Waiter::new(POLICY);
        let blocked = Cell::new(Duration::ZERO);
        // 20 ms: room for the spin window and then blocking, even when the test thread is
        // descheduled for a few milliseconds on a loaded machine (5 ms was not: blocked 2 ms
        // or less under a parallel bench run).
        let got = spinning.wait(
            Duration::from_millis(20),
            || Ok::<_, ()>(false),
            |d| {
                blocked.set(blocked.get() + d);
                std::thread::sleep(d);
                Ok(())
            },
        );
        assert_eq!(got, Ok(false));
        assert!(
            spinning.spun_ns >= 1_900_000 && spinning.spun_ns < 4_000_000,
            "one 2 ms spin window, then blocking: {}",
            spinning.spun_ns
        );
        assert!(blocked.get() > Duration::from_millis(10));
    }
}
