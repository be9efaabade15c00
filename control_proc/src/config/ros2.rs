//! The `[control.ros2]` table: the `ros2` backend's topics, frames, QoS and limits.

use super::ConfigError;
use serde::Deserialize;
use std::path::Path;

/// Where the `ros2` backend reads the tool's pose from (`[control.ros2] pose_source`).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// `geometry_msgs/msg/PoseStamped` on `pose_topic`, in `base_frame`.
    #[default]
    PoseStamped,
    /// The `/tf` tree (`tf2_msgs/msg/TFMessage` on `tf_topic`, and its static part on
    /// `tf_static_topic`): `base_frame` to `tool_frame`, through any chain of links.
    Tf,
}

/// The `ros2` robot backend (`[control.ros2]`): the arm behind an end-effector twist
/// interface (MoveIt Servo, or a vendor driver) on ROS 2, spoken in pure Rust.
///
/// ```toml
/// [control.ros2]
/// twist_topic = "/dinobot/twist"       # geometry_msgs/TwistStamped out, every cycle
/// tool_frame = "tool0"                 # the twist's header.frame_id: twists are in the tool frame
/// base_frame = "base_link"             # the world: poses are of the tool in this frame
/// pose_source = "pose_stamped"         # or "tf" (base_frame to tool_frame on /tf and /tf_static)
/// pose_topic = "/dinobot/tool_pose"    # geometry_msgs/PoseStamped in, pose_source = "pose_stamped"
/// tf_topic = "/tf"                     # tf2_msgs/TFMessage in, pose_source = "tf"
/// tf_static_topic = "/tf_static"
/// pose_timeout_ms = 50                 # an older pose (by its stamp) or none: zero twist, Degraded
/// gripper_command_topic = "/dinobot/gripper/command"   # std_msgs/Float64 out, 0 open..1 closed
/// gripper_state_topic = "/dinobot/gripper/state"       # std_msgs/Float64 in ("" = the command)
/// arm_reset_topic = ""                 # simulators only: ResetArm publishes the pose here
/// camera_frame = ""                    # set: the hand-eye calibration is tool_frame to this
///                                      # frame on /tf_static (or /tf), read at start-up
/// twist_qos = { reliability = "reliable", depth = 10 }   # MoveIt Servo's input profile
/// pose_qos = { reliability = "best_effort", depth = 5 }  # matches any writer
/// gripper_qos = { reliability = "reliable", depth = 10 }
/// ```
///
/// The DDS participant's domain and network are the shared `[ros2]` table (`ros2_io`).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// Where twists go.
    pub twist_topic: String,
    /// The frame twists are expressed in, and the pose's child frame.
    pub tool_frame: String,
    /// The frame poses are in (the world of the controller).
    pub base_frame: String,
    /// PoseStamped or tf.
    pub pose_source: PoseSource,
    /// The PoseStamped topic.
    pub pose_topic: String,
    /// The tf topic.
    pub tf_topic: String,
    /// The static tf topic.
    pub tf_static_topic: String,
    /// A pose older than this (by its header stamp, or not received for this long) stops
    /// the arm, ms; at most `control.watchdog_ms`.
    pub pose_timeout_ms: u64,
    /// Gripper command topic.
    pub gripper_command_topic: String,
    /// Gripper state topic; empty: the gripper is taken to be where it was commanded.
    pub gripper_state_topic: String,
    /// Simulators only: `ResetArm` publishes its pose (PoseStamped, base frame) here;
    /// empty: refused, as a real arm cannot teleport.
    pub arm_reset_topic: String,
    /// The camera's frame: when set, the hand-eye calibration is the transform from
    /// `tool_frame` to it on the tf tree (`tf_static_topic`, or `tf_topic`), waited for at
    /// start-up and checked to be a rotation; instead of `[control] ee_from_camera`.
    pub camera_frame: String,
    /// QoS of the twist topic.
    pub twist_qos: ros2_io::Qos,
    /// QoS of the pose (or tf) and gripper-state subscriptions.
    pub pose_qos: ros2_io::Qos,
    /// QoS of the gripper command and arm reset.
    pub gripper_qos: ros2_io::Qos,
}

impl Default for Ros2Config {
    fn default() -> Self {
        use ros2_io::topics;
        Self {
            twist_topic: topics::TWIST_COMMAND.into(),
            tool_frame: topics::TOOL_FRAME.into(),
            base_frame: topics::BASE_FRAME.into(),
            pose_source: PoseSource::PoseStamped,
            pose_topic: topics::TOOL_POSE.into(),
            tf_topic: topics::TF.into(),
            tf_static_topic: "/tf_static".into(),
            pose_timeout_ms: 50,
            gripper_command_topic: topics::GRIPPER_COMMAND.into(),
            gripper_state_topic: topics::GRIPPER_STATE.into(),
            arm_reset_topic: String::new(),
            camera_frame: String::new(),
            twist_qos: ros2_io::Qos::reliable(),
            pose_qos: ros2_io::Qos::sensor_data(),
            gripper_qos: ros2_io::Qos::reliable(),
        }
    }
}

impl Ros2Config {
    /// The topic the pose comes on.
    pub fn pose_input(&self) -> &str {
        match self.pose_source {
            PoseSource::PoseStamped => &self.pose_topic,
            PoseSource::Tf => &self.tf_topic,
        }
    }

    /// Checks names and limits; `watchdog_ms` bounds the pose timeout.
    pub fn validate(&self, path: &Path, watchdog_ms: u64) -> Result<(), ConfigError> {
        let invalid = |field: &str, message: String| ConfigError::invalid(path, field, message);
        let mut topics = vec![
            ("control.ros2.twist_topic", &self.twist_topic),
            (
                "control.ros2.gripper_command_topic",
                &self.gripper_command_topic,
            ),
        ];
        match self.pose_source {
            PoseSource::PoseStamped => topics.push(("control.ros2.pose_topic", &self.pose_topic)),
            PoseSource::Tf => {
                topics.push(("control.ros2.tf_topic", &self.tf_topic));
                topics.push(("control.ros2.tf_static_topic", &self.tf_static_topic));
            }
        }
        for (field, t) in [
            (
                "control.ros2.gripper_state_topic",
                &self.gripper_state_topic,
            ),
            ("control.ros2.arm_reset_topic", &self.arm_reset_topic),
        ] {
            if !t.is_empty() {
                topics.push((field, t));
            }
        }
        for (field, topic) in topics {
            if !topic.starts_with('/') || topic.contains(char::is_whitespace) {
                return Err(invalid(
                    field,
                    format!("`{topic}` is not an absolute ROS 2 topic name (`/name/...`)"),
                ));
            }
        }
        for (field, frame) in [
            ("control.ros2.tool_frame", &self.tool_frame),
            ("control.ros2.base_frame", &self.base_frame),
        ] {
            if frame.is_empty() {
                return Err(invalid(field, "must name a frame".into()));
            }
        }
        if self.camera_frame == self.tool_frame {
            return Err(invalid(
                "control.ros2.camera_frame",
                "must differ from tool_frame".into(),
            ));
        }
        if self.tool_frame == self.base_frame {
            return Err(invalid(
                "control.ros2.tool_frame",
                "must differ from base_frame".into(),
            ));
        }
        if self.pose_timeout_ms == 0 || self.pose_timeout_ms > watchdog_ms {
            return Err(invalid(
                "control.ros2.pose_timeout_ms",
                format!(
                    "must be 1..=control.watchdog_ms ({watchdog_ms}), got {}: a lost robot \
                     must stop the arm within one watchdog period",
                    self.pose_timeout_ms
                ),
            ));
        }
        for (field, q) in [
            ("control.ros2.twist_qos", &self.twist_qos),
            ("control.ros2.pose_qos", &self.pose_qos),
            ("control.ros2.gripper_qos", &self.gripper_qos),
        ] {
            q.check().map_err(|e| invalid(field, e))?;
        }
        Ok(())
    }
}
