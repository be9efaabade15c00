//! End-effector motion as the controller, the simulated arm and the demo memory all see it:
//! [`geometry`] (the SE(3) exponential, pose errors, yaw), [`limits`] (an arm's limits and the
//! twist limiter both sides apply), [`pose_history`] (the arm's recent poses by time, looked
//! up at a frame's capture stamp) and [`trajectory`] (a demo's recorded twists and gripper,
//! and their file format).

pub mod geometry;
pub mod limits;
pub mod pose_history;
pub mod trajectory;

pub use limits::{Limits, TwistLimiter};
pub use pose_history::{PoseHistory, Stamped};
pub use trajectory::{Trajectory, TrajectorySample};
