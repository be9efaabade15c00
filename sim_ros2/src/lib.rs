//! The simulator on ROS 2: the project's simulated arm and wrist camera behind the same ROS 2
//! topics a real cell speaks (a MoveIt Servo twist input, the tool pose and `/tf`, a gripper,
//! a RealSense driver's colour, aligned depth and camera info), so the pipeline runs with
//! `camera.source = "ros2"` and `control.backend = "ros2"` against it as against a robot.
//!
//! Two threads: the arm integrates the newest twist at its own rate and publishes its pose;
//! the camera renders the scene from the arm's pose at its rate and publishes the images,
//! stamped with the moment the arm was there. Two simulator-only topics
//! (`ros2_io::topics::SIM_OBJECT_POSE`, `SIM_ARM_RESET`) stand in for the direct simulator's
//! `SetObjectPose` and `ResetArm`.

pub mod arm;
pub mod camera;
pub mod config;
pub mod convert;
pub mod timeline;
