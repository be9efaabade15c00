//! Twist commands laid out on their sender's clock: each holds from its stamp until the next
//! one's, for at most the command timeout. The arm integrates these spans, so a simulator
//! thread that the OS delays still moves the arm as the controller commanded it, as a real
//! servo running on its own hardware clock would, instead of losing the delayed time.

use nalgebra::Vector6;

/// The commands received, and how far the arm has been integrated (ns, the sender's clock:
/// ROS time, the system's real-time clock on this machine).
#[derive(Debug, Clone)]
pub struct Timeline {
    cursor_ns: u64,
    current: Option<(u64, Vector6<f64>)>,
    timeout_ns: u64,
}

/// One span to integrate: `twist` for `dt` seconds.
pub type Span = (Vector6<f64>, f64);

impl Timeline {
    pub fn new(now_ns: u64, timeout_ns: u64) -> Self {
        Timeline {
            cursor_ns: now_ns,
            current: None,
            timeout_ns,
        }
    }

    /// Forgets the commands (a reset: the arm starts from rest at `now_ns`).
    pub fn reset(&mut self, now_ns: u64) {
        self.cursor_ns = now_ns;
        self.current = None;
    }

    /// The spans that take the arm from where it was integrated to `now_ns` under the
    /// `commands` received since (stamp, twist; in the order sent). A command stamped before
    /// the cursor (it spent that long on the wire) holds from the cursor.
    pub fn advance(
        &mut self,
        commands: impl IntoIterator<Item = (u64, Vector6<f64>)>,
        now_ns: u64,
    ) -> Vec<Span> {
        let mut spans = Vec::new();
        for (stamp, twist) in commands {
            self.hold_until(stamp.min(now_ns), &mut spans);
            self.current = Some((stamp, twist));
        }
        self.hold_until(now_ns, &mut spans);
        spans
    }

    /// Integrates the current command from the cursor to `until` (zero past its timeout).
    fn hold_until(&mut self, until: u64, spans: &mut Vec<Span>) {
        if until <= self.cursor_ns {
            return;
        }
        let secs = |ns: u64| ns as f64 * 1e-9;
        let held_to = self.current.map_or(self.cursor_ns, |(stamp, _)| {
            stamp.saturating_add(self.timeout_ns)
        });
        let moving_to = held_to.clamp(self.cursor_ns, until);
        if let Some((_, twist)) = self.current
            && moving_to > self.cursor_ns
        {
            spans.push((twist, secs(moving_to - self.cursor_ns)));
        }
        if until > moving_to {
            spans.push((Vector6::zeros(), secs(until - moving_to)));
        }
        self.cursor_ns = until;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn v(x: f64) -> Vector6<f64> {
        Vector6::new(x, 0.0, 0.0, 0.0, 0.0, 0.0)
    }

    /// The distance along x the spans add up to (constant twist per span).
    fn travelled(spans: &[Span]) -> f64 {
        spans.iter().map(|(t, dt)| t[0] * dt).sum()
    }

    #[test]
    fn commands_received_late_and_together_hold_for_their_own_spans() {
        let mut t = Timeline::new(1000 * MS, 100 * MS);
        // The thread slept 30 ms; three commands 10 ms apart came meanwhile.
        let spans = t.advance(
            [
                (1000 * MS, v(1.0)),
                (1010 * MS, v(2.0)),
                (1020 * MS, v(3.0)),
            ],
            1030 * MS,
        );
        assert!(
            (travelled(&spans) - (0.01 + 0.02 + 0.03)).abs() < 1e-12,
            "{spans:?}"
        );
    }

    #[test]
    fn a_command_holds_until_its_timeout_then_the_arm_rests() {
        let mut t = Timeline::new(0, 100 * MS);
        let spans = t.advance([(0, v(1.0))], 250 * MS);
        assert!((travelled(&spans) - 0.1).abs() < 1e-12);
        assert_eq!(spans.last().unwrap().0, Vector6::zeros());
        assert!(
            t.advance([], 300 * MS)
                .iter()
                .all(|(tw, _)| *tw == Vector6::zeros())
        );
    }

    #[test]
    fn a_command_stamped_before_the_cursor_holds_from_the_cursor() {
        let mut t = Timeline::new(0, 100 * MS);
        t.advance([(0, v(1.0))], 10 * MS);
        // Stamped at 8 ms, it arrives after the arm was integrated to 10 ms.
        let spans = t.advance([(8 * MS, v(2.0))], 20 * MS);
        assert!((travelled(&spans) - 0.02).abs() < 1e-12, "{spans:?}");
        t.reset(20 * MS);
        assert!(
            t.advance([], 30 * MS)
                .iter()
                .all(|(tw, _)| *tw == Vector6::zeros())
        );
    }
}
