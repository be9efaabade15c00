//! The camera side of DINOBot-rs: frame sources behind [`source::FrameSource`]: the simulator's
//! rendered wrist view ([`sim_source`], over the `sim` crate), recorded folders
//! ([`dir_source`], in `shm_types::rgbd`'s on-disk format) and ROS 2 image topics
//! ([`ros2_source`]: a RealSense through its ROS driver, or `sim_ros2`); and the arm's pose
//! history a live frame is labelled from at its capture stamp ([`arm_poses`]).

pub mod arm_poses;
pub mod config;
pub mod dir_source;
pub mod ros2_source;
pub mod sim_source;
pub mod source;

pub use source::{FrameSource, RobotView, SourceError};
