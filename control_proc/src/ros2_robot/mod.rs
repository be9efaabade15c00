//! The `ros2` robot backend: an arm that takes end-effector twists over ROS 2 (MoveIt
//! Servo's `TwistStamped` input, or a vendor driver's), in pure Rust over `ros2_io`.
//!
//! Every DDS call happens on one helper thread ([`wire_thread`]); the loop thread only
//! moves plain values through the lock-free [`crate::handoff`] queues: its command goes out
//! as one value per cycle, and the poses, gripper states and hand-eye transforms the helper
//! decoded come back the same way. So a cycle neither blocks on the wire nor allocates.
//!
//! A pose older than `pose_timeout_ms` by its stamp, or none, is a failed [`Robot::read`]:
//! the loop commands zero twist and beats `Degraded` with the error, which names the topic.

mod tf_tree;
mod wire_thread;

pub use tf_tree::TfTree;

use crate::config::Ros2Config;
use crate::handoff::{self, Receiver, Sender, TrySendError};
use crate::robot::{Robot, RobotError, RobotReading};
use motion::Limits;
use nalgebra::{Isometry3, Vector6};
use ros2_io::msg::builtin_interfaces::Time;
use shm_types::monotonic_ns;
use std::thread::JoinHandle;
use std::time::Duration;

/// Values queued each way: enough for a helper preempted for a few dozen cycles.
const QUEUE: usize = 64;

/// How long `start` waits for the helper to open its participant and topics.
const START_TIMEOUT: Duration = Duration::from_secs(20);

/// From the loop to the DDS thread.
#[derive(Debug, Clone, Copy)]
enum ToWire {
    /// This cycle's command, stamped when the loop gave it (ROS time).
    Command {
        twist: [f64; 6],
        gripper: f32,
        stamp: Time,
    },
    /// Teleport a simulated arm (`arm_reset_topic`).
    Reset(Isometry3<f64>),
}

/// One measured tool pose, decoded on the DDS thread.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Measured {
    world_from_ee: Isometry3<f64>,
    ee_twist: Vector6<f64>,
    /// When it was measured (its stamp), CLOCK_MONOTONIC ns.
    measured_ns: u64,
}

/// From the DDS thread to the loop.
#[derive(Debug, Clone, Copy)]
enum FromWire {
    Pose(Measured),
    Gripper(f32),
}

/// The errors a cycle can report, written once at start-up (they name configured topics)
/// and leaked, so reporting one is a copy of a `&'static str`.
#[derive(Debug, Clone, Copy)]
struct Complaints {
    waiting: &'static str,
    stale: &'static str,
    helper_gone: &'static str,
}

impl Complaints {
    fn new(cfg: &Ros2Config) -> Self {
        let leak = |s: String| -> &'static str { Box::leak(s.into_boxed_str()) };
        let topic = cfg.pose_input();
        Self {
            waiting: leak(format!("no pose yet on {topic}")),
            stale: leak(format!(
                "pose on {topic} older than {} ms (robot lost?)",
                cfg.pose_timeout_ms
            )),
            helper_gone: leak(format!(
                "the ROS 2 thread stopped (twists on {})",
                cfg.twist_topic
            )),
        }
    }
}

/// The arm behind ROS 2 topics.
pub struct Ros2Robot {
    cfg: Ros2Config,
    wire: ros2_io::WireConfig,
    limits: Limits,
    ee_from_camera: Isometry3<f64>,
    complaints: Complaints,
    pose_timeout_ns: u64,
    to_wire: Option<Sender<ToWire>>,
    from_wire: Option<Receiver<FromWire>>,
    helper: Option<JoinHandle<()>>,
    latest: Option<Measured>,
    gripper_state: Option<f32>,
    gripper_command: f32,
}

impl Ros2Robot {
    /// A backend for `cfg` on the participant `wire`; `limits` and `ee_from_camera` are
    /// the arm's (the scene's `[arm]`, the hand-eye calibration). Nothing opens before
    /// [`Robot::start`].
    pub fn new(
        cfg: &Ros2Config,
        wire: &ros2_io::WireConfig,
        limits: Limits,
        ee_from_camera: Isometry3<f64>,
    ) -> Self {
        Self {
            cfg: cfg.clone(),
            wire: wire.clone(),
            limits,
            ee_from_camera,
            complaints: Complaints::new(cfg),
            pose_timeout_ns: cfg.pose_timeout_ms * 1_000_000,
            to_wire: None,
            from_wire: None,
            helper: None,
            latest: None,
            gripper_state: None,
            gripper_command: 0.0,
        }
    }

    fn take_from_wire(&mut self) -> Result<(), RobotError> {
        let Some(rx) = &self.from_wire else {
            return Err(RobotError::Communication(self.complaints.helper_gone));
        };
        for v in rx.try_iter() {
            match v {
                FromWire::Pose(m) => {
                    if self.latest.is_none_or(|l| m.measured_ns >= l.measured_ns) {
                        self.latest = Some(m);
                    }
                }
                FromWire::Gripper(g) => self.gripper_state = Some(g),
            }
        }
        if rx.disconnected() {
            return Err(RobotError::Communication(self.complaints.helper_gone));
        }
        Ok(())
    }

    fn send(&self, value: ToWire) -> Result<(), RobotError> {
        let Some(tx) = &self.to_wire else {
            return Err(RobotError::Communication(self.complaints.helper_gone));
        };
        match tx.try_send(value) {
            // A helper that fell behind publishes the newest command it finds: dropping
            // one of a full queue loses nothing a velocity interface keeps.
            Ok(()) | Err(TrySendError::Full(_)) => Ok(()),
            Err(TrySendError::Disconnected(_)) => {
                Err(RobotError::Communication(self.complaints.helper_gone))
            }
        }
    }
}

impl Robot for Ros2Robot {
    fn backend(&self) -> &'static str {
        "ros2"
    }

    fn start(&mut self) -> Result<(), RobotError> {
        let (to_wire, from_loop) = handoff::bounded(QUEUE);
        let (to_loop, from_wire) = handoff::bounded(QUEUE);
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (cfg, wire) = (self.cfg.clone(), self.wire.clone());
        let helper = std::thread::Builder::new()
            .name("ros2-wire".into())
            .spawn(move || wire_thread::run(&cfg, &wire, from_loop, to_loop, ready_tx))
            .map_err(|_| RobotError::Communication("cannot start the ROS 2 thread"))?;
        match ready_rx.recv_timeout(START_TIMEOUT) {
            Ok(Ok(())) => {}
            Ok(Err(why)) => {
                tracing::error!("ros2 backend: {why}");
                let _ = helper.join();
                return Err(RobotError::Communication(
                    "opening the ROS 2 participant or topics failed (see the log)",
                ));
            }
            Err(_) => {
                return Err(RobotError::Communication(
                    "the ROS 2 participant did not open within 20 s",
                ));
            }
        }
        self.to_wire = Some(to_wire);
        self.from_wire = Some(from_wire);
        self.helper = Some(helper);
        Ok(())
    }

    fn read(&mut self) -> Result<RobotReading, RobotError> {
        self.take_from_wire()?;
        let Some(m) = self.latest else {
            return Err(RobotError::Communication(self.complaints.waiting));
        };
        if monotonic_ns().saturating_sub(m.measured_ns) > self.pose_timeout_ns {
            return Err(RobotError::Communication(self.complaints.stale));
        }
        Ok(RobotReading {
            world_from_ee: m.world_from_ee,
            ee_twist: m.ee_twist,
            gripper: self.gripper_state.unwrap_or(self.gripper_command),
            workspace_clamped: false,
            measured_ns: Some(m.measured_ns),
        })
    }

    fn command(&mut self, twist: &Vector6<f64>, gripper: f32, _dt: f64) -> Result<(), RobotError> {
        self.gripper_command = gripper;
        let twist = [twist[0], twist[1], twist[2], twist[3], twist[4], twist[5]];
        // Stamped here, not when the wire thread gets to it: a delayed thread then still
        // sends each cycle's command with the moment it was meant for.
        let stamp = Time::now();
        self.send(ToWire::Command {
            twist,
            gripper,
            stamp,
        })
    }

    fn ee_from_camera(&self) -> Isometry3<f64> {
        self.ee_from_camera
    }

    fn limits(&self) -> Limits {
        self.limits
    }

    fn teleport(&mut self, pose: &Isometry3<f64>) -> Result<(), RobotError> {
        if self.cfg.arm_reset_topic.is_empty() {
            return Err(RobotError::Unsupported {
                backend: "ros2",
                what: "teleporting (set control.ros2.arm_reset_topic for a simulator)",
            });
        }
        // The arm's poses lag the reset by a message: the next few readings are still the
        // old pose, at rest, which an idle controller does nothing with.
        self.send(ToWire::Reset(*pose))
    }

    fn stop(&mut self) {
        // Dropping the sender ends the helper once it has published what is queued (the
        // loop's last commands: zero).
        self.to_wire = None;
        if let Some(h) = self.helper.take() {
            let _ = h.join();
        }
        self.from_wire = None;
    }
}

impl Drop for Ros2Robot {
    fn drop(&mut self) {
        self.stop();
    }
}
