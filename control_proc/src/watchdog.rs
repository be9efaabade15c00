//! Staleness detection for the loop's inputs: an input that has not been refreshed within its
//! timeout makes the controller command zero velocity.

/// What a check found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Freshness {
    /// Refreshed within the timeout.
    Fresh,
    /// Stale, and this is the first check to see it (log it once).
    Tripped,
    /// Still stale.
    Stale,
    /// Fresh again after being stale.
    Recovered,
}

impl Freshness {
    /// Whether the input may be used.
    pub fn usable(self) -> bool {
        matches!(self, Freshness::Fresh | Freshness::Recovered)
    }
}

/// Watches one input stream's age.
#[derive(Debug, Clone, Copy)]
pub struct Watchdog {
    timeout_ns: u64,
    last_ns: Option<u64>,
    tripped: bool,
    /// Fresh until then without an input (see [`Watchdog::arm_until_first`]).
    grace_until_ns: Option<u64>,
}

impl Watchdog {
    /// A watchdog that has seen nothing yet (stale until fed or armed).
    pub fn new(timeout_ns: u64) -> Self {
        Self {
            timeout_ns,
            last_ns: None,
            tripped: false,
            grace_until_ns: None,
        }
    }

    /// The timeout.
    pub fn timeout_ns(&self) -> u64 {
        self.timeout_ns
    }

    /// Gives the input one timeout of grace from `now_ns` (when a mode that needs it starts).
    pub fn arm(&mut self, now_ns: u64) {
        self.last_ns = Some(now_ns);
        self.tripped = false;
    }

    /// Gives the input `grace_ns` from `now_ns` to arrive the first time (an input whose
    /// first sample takes longer to make than the later ones); the first [`Watchdog::feed`]
    /// ends the grace, and from then on the timeout applies.
    pub fn arm_until_first(&mut self, now_ns: u64, grace_ns: u64) {
        self.arm(now_ns);
        self.grace_until_ns = Some(now_ns.saturating_add(grace_ns));
    }

    /// Records an input produced at `stamp_ns`.
    pub fn feed(&mut self, stamp_ns: u64) {
        self.grace_until_ns = None;
        self.last_ns = Some(self.last_ns.map_or(stamp_ns, |l| l.max(stamp_ns)));
    }

    /// Forgets everything (stale until fed).
    pub fn reset(&mut self) {
        self.last_ns = None;
        self.tripped = false;
        self.grace_until_ns = None;
    }

    /// Whether the input is fresh at `now_ns`; transitions are reported once.
    pub fn check(&mut self, now_ns: u64) -> Freshness {
        let fresh = self
            .last_ns
            .is_some_and(|l| now_ns.saturating_sub(l) <= self.timeout_ns)
            || self.grace_until_ns.is_some_and(|g| now_ns <= g);
        match (fresh, self.tripped) {
            (true, false) => Freshness::Fresh,
            (true, true) => {
                self.tripped = false;
                Freshness::Recovered
            }
            (false, false) => {
                self.tripped = true;
                Freshness::Tripped
            }
            (false, true) => Freshness::Stale,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_input_has_its_grace_and_later_ones_the_timeout() {
        let mut w = Watchdog::new(100);
        w.arm_until_first(0, 1000);
        assert_eq!(w.check(999), Freshness::Fresh);
        assert_eq!(w.check(1001), Freshness::Tripped);
        // Fed during the grace: the timeout applies from that input on.
        w.arm_until_first(2000, 1000);
        w.feed(2300);
        assert_eq!(w.check(2400), Freshness::Fresh);
        assert_eq!(w.check(2401), Freshness::Tripped);
        // A reset forgets the grace.
        w.arm_until_first(3000, 1000);
        w.reset();
        assert_eq!(w.check(3001), Freshness::Tripped);
    }

    #[test]
    fn trips_once_then_recovers() {
        let mut w = Watchdog::new(100);
        assert_eq!(w.check(0), Freshness::Tripped);
        w.feed(10);
        assert_eq!(w.check(50), Freshness::Recovered);
        assert_eq!(w.check(110), Freshness::Fresh);
        assert_eq!(w.check(111), Freshness::Tripped);
        assert_eq!(w.check(500), Freshness::Stale);
        // An old sample arriving late does not refresh it.
        w.feed(5);
        assert_eq!(w.check(501), Freshness::Stale);
        w.arm(600);
        assert_eq!(w.check(650), Freshness::Fresh);
    }
}
