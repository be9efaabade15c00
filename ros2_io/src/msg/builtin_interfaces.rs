//! `builtin_interfaces`: the wire's time stamp.

use serde::{Deserialize, Serialize};
use std::time::Duration;

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds, on the clock of the node that
/// stamped it (ROS time: the system's real-time clock unless the node runs on a simulated one).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

super::ros_message!("builtin_interfaces": Time);

impl Time {
    /// From nanoseconds since the clock's epoch (saturating at the wire's i32 seconds).
    pub fn from_nanos(nanos: u64) -> Self {
        let sec = (nanos / 1_000_000_000).min(i32::MAX as u64) as i32;
        Time {
            sec,
            nanosec: (nanos % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the epoch; a stamp before the epoch reads 0.
    pub fn as_nanos(self) -> u64 {
        if self.sec < 0 {
            return 0;
        }
        self.sec as u64 * 1_000_000_000 + u64::from(self.nanosec)
    }

    /// The system's real-time clock now, as ROS nodes stamp by default.
    pub fn now() -> Self {
        let since_epoch = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or(Duration::ZERO);
        Time::from_nanos(since_epoch.as_nanos() as u64)
    }

    /// How far apart two stamps are, whichever comes first.
    pub fn distance(self, other: Time) -> Duration {
        Duration::from_nanos(self.as_nanos().abs_diff(other.as_nanos()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::cdr;

    #[test]
    fn time_is_two_little_endian_words_after_the_encapsulation_header() {
        let bytes = cdr::round_trip(&Time {
            sec: 0x0102_0304,
            nanosec: 5,
        });
        // The encapsulation header says CDR little-endian (0x0001), options 0.
        assert_eq!(bytes, [0, 1, 0, 0, 4, 3, 2, 1, 5, 0, 0, 0]);
    }

    #[test]
    fn nanoseconds_survive_the_split_into_seconds() {
        let t = Time::from_nanos(1_766_300_000_123_456_789);
        assert_eq!(t.as_nanos(), 1_766_300_000_123_456_789);
        assert_eq!(t.nanosec, 123_456_789);
        assert_eq!(
            Time { sec: 3, nanosec: 0 }
                .distance(Time::from_nanos(2_500_000_000))
                .as_millis(),
            500
        );
    }
}
