//! The real-time control process of DINOBot-rs: a fixed-rate loop that reads the robot,
//! decides one end-effector twist (go-to-pose, velocity following, visual servoing, replay),
//! limits it and sends it, with a watchdog that stops the arm whenever an input goes stale.
//!
//! The reusable parts live here so benchmarks can run the same controller against the
//! simulated arm in-process: [`robot::Robot`] and [`sim::SimArm`], [`controller::Controller`],
//! [`laws`], [`watchdog`], [`timing`] and [`trajectory::Trajectory`]. [`process`] wires them to
//! shared memory; [`block_pool`] keeps the loop off the system allocator and [`handoff`] and
//! [`stop_signal`] off locks.

pub mod bench;
pub mod block_pool;
pub mod config;
pub mod controller;
pub mod events;
pub mod geometry;
pub mod handoff;
pub mod laws;
pub mod limits;
pub mod process;
pub mod realtime;
pub mod replay;
pub mod robot;
pub mod sim;
pub mod stop_signal;
pub mod timing;
pub mod trajectory;
pub mod watchdog;

pub use config::{ArmParams, ControlConfig, Limits, Settings};
pub use controller::{Controller, JobStatus, Output};
pub use robot::{Robot, RobotError, RobotReading};
pub use sim::SimArm;
pub use trajectory::{Trajectory, TrajectorySample};
