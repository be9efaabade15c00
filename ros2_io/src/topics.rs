//! The default topic names both ends of the project's ROS 2 wire use (every one can be
//! changed in the config of the process that opens it). Camera topics are the RealSense ROS
//! driver's (`realsense2_camera` with `align_depth.enable:=true`, in namespace `/camera`);
//! the arm's are the project's own, named so that a MoveIt Servo launch can remap to them.

/// `sensor_msgs/Image`, `rgb8` or `bgr8`: the wrist camera's colour image.
pub const COLOR_IMAGE: &str = "/camera/color/image_raw";
/// `sensor_msgs/Image`, `16UC1` (mm) or `32FC1` (m): depth registered to the colour image.
pub const ALIGNED_DEPTH_IMAGE: &str = "/camera/aligned_depth_to_color/image_raw";
/// `sensor_msgs/CameraInfo` of the colour image (the aligned depth shares it).
pub const COLOR_CAMERA_INFO: &str = "/camera/color/camera_info";

/// `geometry_msgs/TwistStamped`: the end-effector twist command, in the tool frame
/// (`header.frame_id` = [`TOOL_FRAME`]), as MoveIt Servo takes it.
pub const TWIST_COMMAND: &str = "/dinobot/twist";
/// `geometry_msgs/PoseStamped`: the tool's pose in the robot's base frame, stamped at the
/// moment it was measured.
pub const TOOL_POSE: &str = "/dinobot/tool_pose";
/// `tf2_msgs/TFMessage`: the transform tree (the simulator publishes base to tool on it).
pub const TF: &str = "/tf";
/// `std_msgs/Float64`: the gripper command, 0 open to 1 closed.
pub const GRIPPER_COMMAND: &str = "/dinobot/gripper/command";
/// `std_msgs/Float64`: the gripper's measured closing, 0 open to 1 closed.
pub const GRIPPER_STATE: &str = "/dinobot/gripper/state";

/// Simulator only, `dinobot_msgs/SimObjectPose`: move an object of the simulated scene.
pub const SIM_OBJECT_POSE: &str = "/dinobot/sim/object_pose";
/// Simulator only, `geometry_msgs/PoseStamped`: teleport the simulated arm's tool to this
/// pose (base frame) and stop it there (what `ResetArm` does to the direct simulator).
pub const SIM_ARM_RESET: &str = "/dinobot/sim/arm_reset";

/// The frame names the simulator stamps (the RealSense driver's optical frame name).
pub const BASE_FRAME: &str = "base_link";
pub const TOOL_FRAME: &str = "tool0";
pub const CAMERA_FRAME: &str = "camera_color_optical_frame";

/// A topic name as DDS carries it: ROS 2 prefixes `rt` to the absolute name.
pub fn dds_topic_name(ros_name: &str) -> String {
    format!("rt/{}", ros_name.trim_start_matches('/'))
}

#[cfg(test)]
mod tests {
    #[test]
    fn dds_names_prefix_rt_to_the_absolute_name() {
        assert_eq!(
            super::dds_topic_name(super::COLOR_IMAGE),
            "rt/camera/color/image_raw"
        );
        assert_eq!(super::dds_topic_name("/tf"), "rt/tf");
    }
}
