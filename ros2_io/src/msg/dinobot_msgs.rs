//! `dinobot_msgs`: the project's own messages, spoken only between the pipeline and the
//! simulator on ROS 2 (`sim_ros2`): what a real robot cell has no topic for (moving an object
//! on the table, teleporting the arm). A real robot never sees them.

use super::geometry_msgs::Pose;
use serde::{Deserialize, Serialize};

/// `dinobot_msgs/msg/SimObjectPose`: place object `index` of the simulated scene at `pose`
/// (world frame; the simulator keeps the object on the table and takes only x, y and yaw).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SimObjectPose {
    pub index: u32,
    pub pose: Pose,
}

super::ros_message!("dinobot_msgs": SimObjectPose);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::cdr;

    #[test]
    fn an_object_pose_is_its_index_then_the_pose_aligned_to_eight() {
        let m = SimObjectPose {
            index: 3,
            pose: Pose::new([0.5, 0.1, 0.0], [0.0, 0.0, 0.0, 1.0]),
        };
        let bytes = cdr::round_trip(&m);
        assert_eq!(bytes.len(), 4 + 8 + 7 * 8);
        assert_eq!(&bytes[4..8], 3u32.to_le_bytes());
    }
}
