//! `tf2_msgs`: the `/tf` tree's message.

use super::geometry_msgs::TransformStamped;
use serde::{Deserialize, Serialize};

/// `tf2_msgs/msg/TFMessage`: any number of transforms, each with its own header.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TFMessage {
    pub transforms: Vec<TransformStamped>,
}

super::ros_message!("tf2_msgs": TFMessage);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{
        builtin_interfaces::Time,
        cdr,
        geometry_msgs::{Pose, Transform},
        std_msgs::Header,
    };

    #[test]
    fn a_tf_message_counts_its_transforms() {
        let one = TransformStamped {
            header: Header::new(Time { sec: 1, nanosec: 0 }, "base"),
            child_frame_id: "tool0".into(),
            transform: Transform::from(Pose::new([0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 1.0])),
        };
        let bytes = cdr::round_trip(&TFMessage {
            transforms: vec![one.clone(), one],
        });
        assert_eq!(&bytes[4..8], 2u32.to_le_bytes());
        cdr::round_trip(&TFMessage::default());
    }
}
