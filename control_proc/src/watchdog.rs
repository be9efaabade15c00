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
}

impl Watchdog {
    /// A watchdog that has seen nothing yet (stale until fed or armed).
    pub fn new(timeout_ns: u64) -> Self {
        Self {
            timeout_ns,
            last_ns: None,
            tripped: false,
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

    /// Records an input produced at `stamp_ns`.
    pub fn feed(&mut self, stamp_ns: u64) {
        self.last_ns = Some(self.last_ns.map_or(stamp_ns, |l| l.max(stamp_ns)));
    }

    /// Forgets everything (stale until fed).
    pub fn reset(&mut self) {
        self.last_ns = None;
        self.tripped = false;
    }

    /// Whether the input is fresh at `now_ns`; transitions are reported once.
    pub fn check(&mut self, now_ns: u64) -> Freshness {
        let fresh = self
            .last_ns
            .is_some_and(|l| now_ns.saturating_sub(l) <= self.timeout_ns);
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
