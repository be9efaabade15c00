//! Keeping time: sleeping to absolute deadlines on CLOCK_MONOTONIC (so the loop never drifts),
//! optionally waking a little early and spinning to the deadline, and recording how late each
//! cycle started into a preallocated histogram.
//!
//! Why the spin: on this project's machines (2-vCPU VMs) a timer wake-up lands 40-60 us after
//! its deadline at the median and 90-300 us at p99, most of it the hypervisor waking an idle
//! vCPU; spinning the last 200 us cuts the period error to under a microsecond for about 10 %
//! of one core at 500 Hz. Stalls of whole host ticks (about 4 ms, the vCPU not running at all)
//! are beyond any guest-side remedy.

use hdrhistogram::Histogram;
use shm_types::{LoopTiming, monotonic_ns};

/// When a cycle was due and when it started.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleStart {
    /// The ideal start, ns (CLOCK_MONOTONIC).
    pub ideal_ns: u64,
    /// The actual start, ns.
    pub actual_ns: u64,
    /// Cycles skipped because this one started more than a period late.
    pub skipped: u64,
}

impl CycleStart {
    /// Actual minus ideal start, ns (0 if early, which clock_nanosleep does not do).
    pub fn error_ns(&self) -> u64 {
        self.actual_ns.saturating_sub(self.ideal_ns)
    }
}

/// Wakes the loop at `start + k * period` for k = 1, 2, ...
#[derive(Debug, Clone)]
pub struct Metronome {
    period_ns: u64,
    next_ns: u64,
    spin_ns: u64,
}

fn timespec(ns: u64) -> libc::timespec {
    libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    }
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns`.
pub fn sleep_until(deadline_ns: u64) {
    let ts = timespec(deadline_ns);
    loop {
        // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // EINTR: a signal woke us early; the deadline is absolute, so sleeping again is exact.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Busy-waits until CLOCK_MONOTONIC reaches `deadline_ns`; returns the time it saw then.
pub fn spin_until(deadline_ns: u64) -> u64 {
    loop {
        let now = monotonic_ns();
        if now >= deadline_ns {
            return now;
        }
        std::hint::spin_loop();
    }
}

impl Metronome {
    /// A metronome whose first tick is one period from now.
    pub fn new(period_ns: u64) -> Self {
        Self::starting_at(period_ns, monotonic_ns() + period_ns)
    }

    /// A metronome whose first tick is at `first_ns`.
    pub fn starting_at(period_ns: u64, first_ns: u64) -> Self {
        Self {
            period_ns: period_ns.max(1),
            next_ns: first_ns,
            spin_ns: 0,
        }
    }

    /// The same schedule, waking `spin_ns` before each deadline and spinning to it (at most
    /// half a period: the rest of the cycle must stay for the work and the other processes).
    pub fn with_spin(mut self, spin_ns: u64) -> Self {
        self.spin_ns = spin_ns.min(self.period_ns / 2);
        self
    }

    /// Spin before each deadline, ns.
    pub fn spin_ns(&self) -> u64 {
        self.spin_ns
    }

    /// The period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Sleeps (and spins, see [`Metronome::with_spin`]) to the next deadline and says how
    /// late the cycle started.
    pub fn wait(&mut self) -> CycleStart {
        if self.spin_ns > 0 {
            sleep_until(self.next_ns - self.spin_ns.min(self.next_ns));
            self.started(spin_until(self.next_ns))
        } else {
            sleep_until(self.next_ns);
            self.started(monotonic_ns())
        }
    }

    /// Books a cycle that started at `now_ns` against the schedule and advances it. A cycle
    /// more than a period late skips the ticks it missed, staying on the original grid.
    pub fn started(&mut self, now_ns: u64) -> CycleStart {
        let ideal = self.next_ns;
        let late = now_ns.saturating_sub(ideal);
        let skipped = late / self.period_ns;
        self.next_ns = ideal + (skipped + 1) * self.period_ns;
        CycleStart {
            ideal_ns: ideal,
            actual_ns: now_ns,
            skipped,
        }
    }
}

/// Period-error statistics of a loop. Recording never allocates: the histogram's range is
/// fixed at creation (1 ns .. 10 s, 3 significant digits) and larger values saturate.
#[derive(Debug, Clone)]
pub struct LoopStats {
    period_ns: u64,
    cycles: u64,
    missed: u64,
    histogram: Histogram<u64>,
}

/// Largest period error the histogram resolves; larger ones count as this.
pub const MAX_RECORDED_NS: u64 = 10_000_000_000;

impl LoopStats {
    /// Empty statistics for a loop of `period_ns`.
    pub fn new(period_ns: u64) -> Self {
        let mut histogram = Histogram::new_with_bounds(1, MAX_RECORDED_NS, 3)
            .expect("fixed, valid histogram bounds");
        histogram.auto(false);
        Self {
            period_ns,
            cycles: 0,
            missed: 0,
            histogram,
        }
    }

    /// Records one cycle's start.
    pub fn record(&mut self, start: &CycleStart) {
        self.cycles += 1;
        let error = start.error_ns();
        // Missed: the cycle started more than one full period after it was due.
        if error > self.period_ns {
            self.missed += 1;
        }
        self.histogram.saturating_record(error);
    }

    /// Cycles recorded.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// The figures for a heartbeat or a report.
    pub fn snapshot(&self) -> LoopTiming {
        let h = &self.histogram;
        let q = |quantile| {
            if h.is_empty() {
                0
            } else {
                h.value_at_quantile(quantile)
            }
        };
        LoopTiming {
            period_ns: self.period_ns,
            cycles: self.cycles,
            missed_deadlines: self.missed,
            jitter_p50_ns: q(0.5),
            jitter_p99_ns: q(0.99),
            jitter_max_ns: if h.is_empty() { 0 } else { h.max() },
        }
    }

    /// Period error at `quantile` (0..=1), ns.
    pub fn quantile(&self, quantile: f64) -> u64 {
        if self.histogram.is_empty() {
            0
        } else {
            self.histogram.value_at_quantile(quantile)
        }
    }

    /// Forgets everything recorded.
    pub fn reset(&mut self) {
        self.cycles = 0;
        self.missed = 0;
        self.histogram.reset();
    }
}

/// One line for logs: `p50 12.3 us, p99 45.6 us, max 78.9 us, 0 missed of 5000`.
pub fn describe(t: &LoopTiming) -> String {
    format!(
        "period error p50 {:.1} us, p99 {:.1} us, max {:.1} us; {} missed deadlines of {} cycles",
        t.jitter_p50_ns as f64 / 1e3,
        t.jitter_p99_ns as f64 / 1e3,
        t.jitter_max_ns as f64 / 1e3,
        t.missed_deadlines,
        t.cycles
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn start(error: u64) -> CycleStart {
        CycleStart {
            ideal_ns: 1_000,
            actual_ns: 1_000 + error,
            skipped: 0,
        }
    }

    #[test]
    fn percentiles_of_known_errors() {
        let mut s = LoopStats::new(2_000_000);
        // 1..=1000 us: p50 = 500 us, p99 = 990 us, max = 1000 us (3 significant digits).
        for us in 1..=1000u64 {
            s.record(&start(us * 1000));
        }
        s.record(&start(5_000_000));
        let t = s.snapshot();
        assert_eq!(t.cycles, 1001);
        assert_eq!(t.missed_deadlines, 1);
        let close = |got: u64, want: u64| (got as f64 - want as f64).abs() <= want as f64 * 1e-3;
        assert!(close(t.jitter_p50_ns, 501_000), "{}", t.jitter_p50_ns);
        assert!(close(t.jitter_p99_ns, 991_000), "{}", t.jitter_p99_ns);
        assert!(close(t.jitter_max_ns, 5_000_000), "{}", t.jitter_max_ns);
        s.reset();
        assert_eq!(s.snapshot().jitter_max_ns, 0);
    }

    #[test]
    fn huge_errors_saturate_instead_of_failing() {
        let mut s = LoopStats::new(1_000_000);
        s.record(&start(MAX_RECORDED_NS * 10));
        assert!(s.snapshot().jitter_max_ns >= MAX_RECORDED_NS / 2);
    }

    #[test]
    fn metronome_stays_on_its_grid() {
        let mut m = Metronome::starting_at(1_000, 10_000);
        let a = m.started(10_050);
        assert_eq!((a.ideal_ns, a.error_ns(), a.skipped), (10_000, 50, 0));
        // 2.5 periods late: two ticks skipped, the next one still on the grid.
        let b = m.started(13_500);
        assert_eq!((b.ideal_ns, b.skipped), (11_000, 2));
        let c = m.started(14_010);
        assert_eq!(c.ideal_ns, 14_000);
    }

    #[test]
    fn spinning_keeps_the_grid_and_never_starts_early() {
        let period = 1_000_000;
        let mut m = Metronome::new(period).with_spin(200_000);
        assert_eq!(m.spin_ns(), 200_000);
        let first = m.wait();
        let mut skipped = first.skipped;
        for _ in 0..20 {
            let c = m.wait();
            assert!(c.actual_ns >= c.ideal_ns, "started before the deadline");
            skipped += c.skipped;
        }
        let last = m.wait();
        assert_eq!(last.ideal_ns - first.ideal_ns, (21 + skipped) * period);
        // The spin never takes more than half a period.
        assert_eq!(
            Metronome::new(period).with_spin(period).spin_ns(),
            period / 2
        );
    }

    #[test]
    fn sleeps_to_absolute_deadlines() {
        let period = 1_000_000;
        let mut m = Metronome::new(period);
        let first = m.wait();
        let mut skipped = first.skipped;
        for _ in 0..20 {
            let c = m.wait();
            assert!(c.actual_ns >= c.ideal_ns, "woke before the deadline");
            skipped += c.skipped;
        }
        let last = m.wait();
        // On the grid whatever the load: only skipped ticks (a loaded machine) add periods.
        assert_eq!(last.ideal_ns - first.ideal_ns, (21 + skipped) * period);
    }
}
