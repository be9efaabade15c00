//! The `ros2` robot backend: an arm that takes end-effector twists over ROS 2 (MoveIt
//! Servo's `TwistStamped` input, or a vendor driver's), in pure Rust over `ros2_io`.
//!
//! Every DDS call happens on one helper thread ([`wire_thread`]); the loop thread only
//! moves plain values through the lock-free [`crate::handoff`] queues: its command goes out
//! as one value per cycle, and the poses and gripper states the helper decoded come back
//! the same way. So a cycle neither blocks on the wire nor allocates. A hand-eye
//! calibration on the tf tree (`camera_frame`) is read once, at start-up.
//!
//! A pose older than `pose_timeout_ms` by its stamp, or none, is a failed [`Robot::read`]:
//! the loop commands zero twist and beats `Degraded` with the error, which names the topic.
//!
//! The workspace box of `[arm]` is kept here, as the simulated arm keeps it itself: a real
//! arm knows nothing of it, so the velocity that would carry the tool's origin through a
//! face of the box within the cycle is taken out of each command ([`keep_inside`]).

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
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Values queued each way: enough for a helper preempted for a few dozen cycles.
const QUEUE: usize = 64;

/// How long `start` waits for the helper to open its participant and topics (and read the
/// hand-eye transform, which it waits 10 s for).
const START_TIMEOUT: Duration = Duration::from_secs(30);

/// From the loop to the DDS thread.
#[derive(Debug, Clone, Copy)]
enum ToWire {
    /// This cycle's command, stamped when the loop gave it (ROS time).
    Command {
        twist: [f64; 6],
        gripper: f32,
        stamp: Time,
        /// Its number ([`Robot::last_command`]).
        number: u64,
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
    /// Whether the last command was cut at the workspace box.
    clamped: bool,
    /// Commands given so far.
    commands: u64,
    /// What the DDS thread wrote last.
    sent: Arc<WireProgress>,
}

/// The last command the DDS thread wrote and when, for the profile's loop-to-wire span:
/// written by that thread, read by the loop without a lock.
#[derive(Debug, Default)]
pub(crate) struct WireProgress {
    number: AtomicU64,
    at_ns: AtomicU64,
}

impl WireProgress {
    /// Command `number` left now.
    pub(crate) fn sent(&self, number: u64) {
        // The time first: a reader that sees the number sees a time at least as late.
        self.at_ns.store(monotonic_ns(), Ordering::Release);
        self.number.store(number, Ordering::Release);
    }

    fn read(&self) -> Option<(u64, u64)> {
        let number = self.number.load(Ordering::Acquire);
        let at_ns = self.at_ns.load(Ordering::Acquire);
        (number > 0).then_some((number, at_ns))
    }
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
            commands: 0,
            sent: Arc::default(),
            clamped: false,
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
        let sent = Arc::clone(&self.sent);
        let helper = std::thread::Builder::new()
            .name("ros2-wire".into())
            .spawn(move || wire_thread::run(&cfg, &wire, (from_loop, to_loop), &sent, ready_tx))
            .map_err(|_| RobotError::Communication("cannot start the ROS 2 thread"))?;
        match ready_rx.recv_timeout(START_TIMEOUT) {
            Ok(Ok(hand_eye)) => {
                if let Some(ee_from_camera) = hand_eye {
                    self.ee_from_camera = ee_from_camera;
                }
            }
            Ok(Err(why)) => {
                tracing::error!("ros2 backend: {why}");
                let _ = helper.join();
                return Err(RobotError::Communication(
                    "opening the ROS 2 participant or topics failed (see the log)",
                ));
            }
            Err(_) => {
                return Err(RobotError::Communication(
                    "the ROS 2 participant did not open within 30 s",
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
            workspace_clamped: self.clamped,
            measured_ns: Some(m.measured_ns),
        })
    }

    fn command(&mut self, twist: &Vector6<f64>, gripper: f32, dt: f64) -> Result<(), RobotError> {
        self.gripper_command = gripper;
        // Without a pose the loop only ever commands zero (it cannot read the robot).
        let (twist, clamped) = match &self.latest {
            Some(m) => keep_inside(&self.limits, &m.world_from_ee, twist, dt),
            None => (Vector6::zeros(), false),
        };
        self.clamped = clamped;
        let twist = [twist[0], twist[1], twist[2], twist[3], twist[4], twist[5]];
        // Stamped here, not when the wire thread gets to it: a delayed thread then still
        // sends each cycle's command with the moment it was meant for.
        let stamp = Time::now();
        self.commands += 1;
        self.send(ToWire::Command {
            twist,
            gripper,
            stamp,
            number: self.commands,
        })
    }

    fn last_command(&self) -> Option<u64> {
        Some(self.commands)
    }

    fn wire_sent(&self) -> Option<(u64, u64)> {
        self.sent.read()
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

/// `twist` (tool frame) without the world velocity that would carry the tool's origin from
/// `world_from_ee` through a face of the workspace box within `dt`: towards a face it may
/// close the gap, not cross it, and outside the box (a robot moved by hand) it may only come
/// back. Rotation moves no origin and is kept. Also whether anything was taken out.
pub fn keep_inside(
    limits: &Limits,
    world_from_ee: &Isometry3<f64>,
    twist: &Vector6<f64>,
    dt: f64,
) -> (Vector6<f64>, bool) {
    let (lin, ang) = motion::geometry::split(twist);
    let p = world_from_ee.translation.vector;
    let mut v = world_from_ee.rotation * lin;
    let mut clamped = false;
    let dt = dt.max(1e-6);
    for i in 0..3 {
        let up = ((limits.workspace_max[i] - p[i]) / dt).max(0.0);
        let down = ((limits.workspace_min[i] - p[i]) / dt).min(0.0);
        let kept = v[i].clamp(down, up);
        if kept != v[i] {
            v[i] = kept;
            clamped = true;
        }
    }
    if !clamped {
        return (*twist, false);
    }
    let lin = world_from_ee.rotation.inverse_transform_vector(&v);
    (Vector6::new(lin.x, lin.y, lin.z, ang.x, ang.y, ang.z), true)
}

impl Drop for Ros2Robot {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn limits() -> Limits {
        Limits {
            linear_speed: 0.25,
            angular_speed: 1.0,
            linear_accel: 1.0,
            angular_accel: 6.0,
            workspace_min: Vector3::new(-0.4, -0.3, 0.1),
            workspace_max: Vector3::new(0.4, 0.3, 0.6),
        }
    }

    /// The tool pointing down (half a turn about x: tool y and z are world -y and -z).
    fn tool_down_at(x: f64, y: f64, z: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        )
    }

    #[test]
    fn inside_the_box_a_twist_is_left_alone() {
        let t = Vector6::new(0.1, 0.05, -0.02, 0.0, 0.0, 0.3);
        assert_eq!(
            keep_inside(&limits(), &tool_down_at(0.0, 0.0, 0.4), &t, 0.002),
            (t, false)
        );
    }

    #[test]
    fn at_a_face_the_outward_velocity_goes_and_the_rest_stays() {
        // 1 mm under the floor's face: tool z up (world down) at 0.1 m/s would cross it
        // in the cycle; only the 1 mm may be closed, and x and the turn stay.
        let pose = tool_down_at(0.0, 0.0, 0.101);
        let t = Vector6::new(0.05, 0.0, 0.1, 0.0, 0.0, 0.3);
        let (kept, clamped) = keep_inside(&limits(), &pose, &t, 0.02);
        assert!(clamped);
        let world = pose.rotation * Vector3::new(kept[0], kept[1], kept[2]);
        assert!((world.z - -0.05).abs() < 1e-9, "{world}");
        assert!((world.x - 0.05).abs() < 1e-12 && kept[5] == 0.3);
        // Away from the face is free.
        let up = Vector6::new(0.0, 0.0, -0.1, 0.0, 0.0, 0.0);
        assert_eq!(keep_inside(&limits(), &pose, &up, 0.02), (up, false));
    }

    #[test]
    fn outside_the_box_only_the_way_back_is_allowed() {
        let pose = tool_down_at(0.45, 0.0, 0.4);
        let out = Vector6::new(0.05, 0.0, 0.0, 0.0, 0.0, 0.0);
        let (kept, clamped) = keep_inside(&limits(), &pose, &out, 0.002);
        assert!(clamped && kept[0] == 0.0, "{kept}");
        let back = Vector6::new(-0.05, 0.0, 0.0, 0.0, 0.0, 0.0);
        assert_eq!(keep_inside(&limits(), &pose, &back, 0.002), (back, false));
    }
}
