//! `std_msgs`: the header every stamped message starts with, and the plain number the
//! gripper speaks.

use super::builtin_interfaces::Time;
use serde::{Deserialize, Serialize};

/// `std_msgs/msg/Header`: when the data was captured and in which frame it is expressed.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `std_msgs/msg/Float64`. The gripper's command and state topics carry one: the closing
/// fraction, 0 open to 1 closed (the project's `gripper` convention).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Float64 {
    pub data: f64,
}

super::ros_message!("std_msgs": Header, Float64);

impl Header {
    pub fn new(stamp: Time, frame_id: impl Into<String>) -> Self {
        Header {
            stamp,
            frame_id: frame_id.into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::cdr;

    #[test]
    fn a_header_is_its_stamp_then_a_counted_nul_terminated_frame_name() {
        let bytes = cdr::round_trip(&Header::new(Time { sec: 1, nanosec: 2 }, "ab"));
        assert_eq!(
            bytes,
            [
                0, 1, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 3, 0, 0, 0, b'a', b'b', 0
            ]
        );
    }

    #[test]
    fn a_float64_round_trips_aligned_to_eight() {
        let bytes = cdr::round_trip(&Float64 { data: 0.75 });
        assert_eq!(&bytes[4..], 0.75f64.to_le_bytes());
    }
}
