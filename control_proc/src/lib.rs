//! The real-time control process of DINOBot-rs: a fixed-rate loop that reads the robot,
//! decides one end-effector twist (go-to-pose, velocity following, visual servoing, replay),
//! limits it and sends it, with a watchdog that stops the arm whenever an input goes stale.
//!
//! The reusable parts live here so benchmarks can run the same controller against the
//! simulated arm in-process: [`robot::Robot`] (the simulator's arm behind it in
//! [`sim_robot`], an arm on ROS 2 in [`ros2_robot`]), [`controller::Controller`],
//! [`laws`], [`watchdog`] and [`timing`]; the motion maths and trajectories are the `motion`
//! crate's. [`process`] wires them to
//! shared memory; [`block_pool`] keeps the loop off the system allocator and [`handoff`] and
//! [`stop_signal`] off locks.

pub mod bench;
pub mod block_pool;
pub mod config;
pub mod controller;
pub mod events;
pub mod handoff;
pub mod laws;
pub mod process;
pub mod realtime;
pub mod replay;
pub mod robot;
pub mod ros2_robot;
pub mod sim_robot;
pub mod stop_signal;
pub mod timing;
pub mod watchdog;

pub use config::{ArmParams, ControlConfig, Settings};
pub use controller::{Controller, JobStatus, Output};
pub use robot::{Robot, RobotError, RobotReading};
