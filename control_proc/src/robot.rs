//! The robot backend interface the control loop drives. Every call is made from the loop
//! thread, once per cycle, and must neither block for long nor allocate.

use motion::Limits;
use nalgebra::{Isometry3, Vector6};

/// Why a backend call failed. Plain data, so the hot loop can carry it without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RobotError {
    /// The backend cannot do this (e.g. teleporting a real arm).
    #[error("the {backend} backend does not support {what}")]
    Unsupported {
        /// Backend name.
        backend: &'static str,
        /// The operation.
        what: &'static str,
    },
    /// An argument was rejected.
    #[error("rejected: {0}")]
    Rejected(&'static str),
    /// The robot did not answer.
    #[error("robot not responding: {0}")]
    Communication(&'static str),
}

/// One reading of the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotReading {
    /// World-from-end-effector pose.
    pub world_from_ee: Isometry3<f64>,
    /// Measured twist in the end-effector frame.
    pub ee_twist: Vector6<f64>,
    /// Gripper opening, 0 = open, 1 = closed.
    pub gripper: f32,
    /// Whether the last motion was stopped at the workspace boundary.
    pub workspace_clamped: bool,
    /// When the pose was measured, CLOCK_MONOTONIC ns, where the backend knows (a stamped
    /// message); `None`: as it is read.
    pub measured_ns: Option<u64>,
}

/// A robot arm with a gripper, commanded by end-effector twists.
pub trait Robot {
    /// Short backend name for logs ("sim", "ros2").
    fn backend(&self) -> &'static str;

    /// Called once before the first cycle (power up, connect, enable).
    fn start(&mut self) -> Result<(), RobotError>;

    /// The current state.
    fn read(&mut self) -> Result<RobotReading, RobotError>;

    /// Commands `twist` (ee frame) and `gripper` to hold for the next `dt` seconds.
    fn command(&mut self, twist: &Vector6<f64>, gripper: f32, dt: f64) -> Result<(), RobotError>;

    /// The hand-eye extrinsic.
    fn ee_from_camera(&self) -> Isometry3<f64>;

    /// For a backend that hands commands to a wire of its own: the number of the last
    /// command [`Robot::command`] took (counting from 1). None: commands reach the robot in
    /// the call.
    fn last_command(&self) -> Option<u64> {
        None
    }

    /// The number of the last command that left on the wire and when it did
    /// (CLOCK_MONOTONIC ns). None: no wire, or nothing sent yet.
    fn wire_sent(&self) -> Option<(u64, u64)> {
        None
    }

    /// Motion limits and workspace.
    fn limits(&self) -> Limits;

    /// Moves the arm to `pose` at once with zero velocity (simulators only).
    fn teleport(&mut self, _pose: &Isometry3<f64>) -> Result<(), RobotError> {
        Err(RobotError::Unsupported {
            backend: self.backend(),
            what: "teleporting",
        })
    }

    /// Called once after the last cycle, with the arm at rest (disable, disconnect).
    fn stop(&mut self);
}
