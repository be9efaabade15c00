//! The `ros2` backend's helper thread: it owns the DDS participant, publishes the loop's
//! newest command, and decodes poses and gripper states for the loop. It runs on the normal
//! scheduler and may allocate and block; the loop never waits for it.

use super::tf_tree::TfTree;
use super::{FromWire, Measured, ToWire, WireProgress};
use crate::config::{PoseSource, Ros2Config};
use crate::handoff::{Receiver, Sender};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector6};
use ros2_io::msg::builtin_interfaces::Time;
use ros2_io::msg::geometry_msgs::{Pose, PoseStamped, Twist, TwistStamped};
use ros2_io::msg::std_msgs::{Float64, Header};
use ros2_io::msg::tf2_msgs::TFMessage;
use ros2_io::{Publisher, Qos, Subscription, Wire, WireConfig, WireError};
use shm_types::monotonic_ns;
use std::collections::VecDeque;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// How often the subscriptions are looked at when no command wakes the thread (a command
/// comes every control cycle, so this matters only while the loop is held up).
const POLL: Duration = Duration::from_millis(1);

/// The gripper command is sent when it changes, and at least this often.
const GRIPPER_REFRESH: Duration = Duration::from_millis(100);

/// The span of poses the measured twist is averaged over.
const TWIST_BASELINE: Duration = Duration::from_millis(20);

/// One complaint about the wire (a dead peer fails every publish) per this long.
const WARN_EVERY: Duration = Duration::from_secs(5);

/// Where poses come from; built once, so the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
enum PoseInput {
    Stamped(Subscription<PoseStamped>),
    Tf {
        dynamic: Subscription<TFMessage>,
        fixed: Subscription<TFMessage>,
        tree: TfTree,
    },
}

/// The open topics.
struct Io {
    cfg: Ros2Config,
    wire: Wire,
    twist: Publisher<TwistStamped>,
    gripper: Publisher<Float64>,
    reset: Option<Publisher<PoseStamped>>,
    pose: PoseInput,
    gripper_state: Option<Subscription<Float64>>,
    last_gripper: Option<(f32, Instant)>,
    /// Recent poses and when they were measured, oldest first, for the twist estimate.
    recent: VecDeque<(Isometry3<f64>, u64)>,
    warned: Option<Instant>,
}

/// How long start-up waits for the hand-eye transform on the tf tree.
const HAND_EYE_WAIT: Duration = Duration::from_secs(10);

/// Runs until the loop's sender is gone; says on `ready` whether the topics opened, with
/// the hand-eye calibration when it comes from the tf tree (`camera_frame`).
pub(super) fn run(
    cfg: &Ros2Config,
    wire: &WireConfig,
    (from_loop, to_loop): (Receiver<ToWire>, Sender<FromWire>),
    progress: &WireProgress,
    ready: mpsc::Sender<Result<Option<Isometry3<f64>>, String>>,
) {
    let opened = Io::open(cfg, wire).map_err(|e| e.to_string());
    let opened = opened.and_then(|mut io| {
        let hand_eye = if cfg.camera_frame.is_empty() {
            None
        } else {
            Some(read_hand_eye(&mut io.wire, cfg)?)
        };
        Ok((io, hand_eye))
    });
    let mut io = match opened {
        Ok((io, hand_eye)) => {
            let _ = ready.send(Ok(hand_eye));
            io
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    tracing::info!(
        "ros2 backend: twists on {} in `{}`, tool pose from {} in `{}`, gripper on {}",
        cfg.twist_topic,
        cfg.tool_frame,
        cfg.pose_input(),
        cfg.base_frame,
        cfg.gripper_command_topic
    );
    loop {
        let mut sent = false;
        let first = from_loop.recv_timeout(POLL);
        // Every cycle's command goes out, in order, with its own stamp: a thread woken late
        // sends the ones it missed rather than the newest alone, so an arm that integrates
        // the commands over their stamps (sim_ros2) replays a demo as it was streamed.
        for v in first.into_iter().chain(from_loop.try_iter()) {
            match v {
                ToWire::Command {
                    twist,
                    gripper,
                    stamp,
                    number,
                } => {
                    io.send_command(twist, gripper, stamp);
                    progress.sent(number);
                    sent = true;
                }
                ToWire::Reset(pose) => io.reset(&pose),
            }
        }
        if !sent && from_loop.disconnected() {
            return;
        }
        io.poll(&to_loop);
    }
}

fn stamp_now() -> Time {
    Time::now()
}

/// `stamp` (ROS time, the system's real-time clock) on CLOCK_MONOTONIC, given both clocks
/// read now; an unstamped message counts as measured on receipt, and a stamp from the
/// future (clocks apart) too.
fn monotonic_from_stamp(stamp: Time, real_now: Time, mono_now: u64) -> u64 {
    let stamp_ns = stamp.as_nanos();
    if stamp_ns == 0 {
        return mono_now;
    }
    let age = real_now.as_nanos().saturating_sub(stamp_ns);
    mono_now.saturating_sub(age)
}

/// A wire pose as an isometry, refused unless finite with a unit quaternion (to 1e-3:
/// senders round their floats).
fn isometry(p: &Pose) -> Option<Isometry3<f64>> {
    let (t, q) = (p.position, p.orientation);
    let values = [t.x, t.y, t.z, q.x, q.y, q.z, q.w];
    let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
    if !values.iter().all(|v| v.is_finite()) || (norm - 1.0).abs() > 1e-3 {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(t.x, t.y, t.z),
        UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z)),
    ))
}

fn wire_pose(pose: &Isometry3<f64>) -> Pose {
    let t = pose.translation.vector;
    let q = pose.rotation.coords;
    Pose::new([t.x, t.y, t.z], [q.x, q.y, q.z, q.w])
}

impl Io {
    fn open(cfg: &Ros2Config, wire_cfg: &WireConfig) -> Result<Self, WireError> {
        let mut wire = Wire::open(wire_cfg, "control")?;
        let twist = wire.publisher(&cfg.twist_topic, &cfg.twist_qos)?;
        let gripper = wire.publisher(&cfg.gripper_command_topic, &cfg.gripper_qos)?;
        let reset = (!cfg.arm_reset_topic.is_empty())
            .then(|| wire.publisher(&cfg.arm_reset_topic, &cfg.gripper_qos))
            .transpose()?;
        let pose = match cfg.pose_source {
            PoseSource::PoseStamped => {
                PoseInput::Stamped(wire.subscription(&cfg.pose_topic, &cfg.pose_qos)?)
            }
            PoseSource::Tf => PoseInput::Tf {
                dynamic: wire.subscription(&cfg.tf_topic, &cfg.pose_qos)?,
                fixed: wire.subscription(&cfg.tf_static_topic, &Qos::latched())?,
                tree: TfTree::default(),
            },
        };
        let gripper_state = (!cfg.gripper_state_topic.is_empty())
            .then(|| wire.subscription(&cfg.gripper_state_topic, &cfg.pose_qos))
            .transpose()?;
        Ok(Self {
            cfg: cfg.clone(),
            wire,
            twist,
            gripper,
            reset,
            pose,
            gripper_state,
            last_gripper: None,
            recent: VecDeque::with_capacity(64),
            warned: None,
        })
    }

    /// Logs `what` at most every few seconds (a dead peer makes every publish fail).
    fn warn(&mut self, what: impl std::fmt::Display) {
        if self.warned.is_none_or(|w| w.elapsed() > WARN_EVERY) {
            tracing::warn!("ros2 backend: {what}");
            self.warned = Some(Instant::now());
        }
    }

    fn send_command(&mut self, twist: [f64; 6], gripper: f32, stamp: Time) {
        let message = TwistStamped {
            header: Header::new(stamp, self.cfg.tool_frame.clone()),
            twist: Twist::from_array(twist),
        };
        if let Err(e) = self.twist.publish(message) {
            self.warn(e);
        }
        let due = self
            .last_gripper
            .is_none_or(|(g, at)| g != gripper || at.elapsed() >= GRIPPER_REFRESH);
        if due {
            self.last_gripper = Some((gripper, Instant::now()));
            if let Err(e) = self.gripper.publish(Float64 {
                data: f64::from(gripper),
            }) {
                self.warn(e);
            }
        }
    }

    fn reset(&mut self, pose: &Isometry3<f64>) {
        let Some(publisher) = &self.reset else {
            return;
        };
        let message = PoseStamped {
            header: Header::new(stamp_now(), self.cfg.base_frame.clone()),
            pose: wire_pose(pose),
        };
        if let Err(e) = publisher.publish(message) {
            self.warn(e);
        }
        // The twist estimate must not span the jump.
        self.recent.clear();
    }

    /// Takes every waiting pose and gripper state and hands them to the loop.
    fn poll(&mut self, to_loop: &Sender<FromWire>) {
        let mut measured: Vec<(Isometry3<f64>, Time)> = Vec::new();
        let mut bad = None;
        match &mut self.pose {
            PoseInput::Stamped(sub) => loop {
                match sub.take() {
                    Ok(Some(r)) => {
                        let m = r.message;
                        if m.header.frame_id != self.cfg.base_frame && !m.header.frame_id.is_empty()
                        {
                            bad = Some(format!(
                                "a pose on {} is in frame `{}`, not base_frame `{}`: ignored",
                                sub.topic(),
                                m.header.frame_id,
                                self.cfg.base_frame
                            ));
                            continue;
                        }
                        match isometry(&m.pose) {
                            Some(p) => measured.push((p, m.header.stamp)),
                            None => {
                                bad = Some(format!(
                                    "a pose on {} is not finite or its quaternion not unit: ignored",
                                    sub.topic()
                                ))
                            }
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        bad = Some(e.to_string());
                        break;
                    }
                }
            },
            PoseInput::Tf {
                dynamic,
                fixed,
                tree,
            } => {
                for (sub, is_static) in [(&*fixed, true), (&*dynamic, false)] {
                    loop {
                        match sub.take() {
                            Ok(Some(r)) => {
                                let found = take_tf(
                                    tree,
                                    &r.message,
                                    is_static,
                                    &self.cfg.base_frame,
                                    &self.cfg.tool_frame,
                                );
                                measured.extend(found);
                            }
                            Ok(None) => break,
                            Err(e) => {
                                bad = Some(e.to_string());
                                break;
                            }
                        }
                    }
                }
            }
        }
        if let Some(b) = bad {
            self.warn(b);
        }
        for (pose, stamp) in measured {
            let (real_now, mono_now) = (Time::now(), monotonic_ns());
            let at = monotonic_from_stamp(stamp, real_now, mono_now);
            let ee_twist = self.twist_estimate(&pose, at);
            let m = Measured {
                world_from_ee: pose,
                ee_twist,
                measured_ns: at,
            };
            if mono_now - at > self.cfg.pose_timeout_ms * 1_000_000 {
                let age_ms = (mono_now - at) as f64 * 1e-6;
                self.warn(format!(
                    "poses on {} arrive {age_ms:.0} ms old by their stamps (limit {} ms): \
                     a slow robot, or its clock apart from this one's",
                    self.cfg.pose_input(),
                    self.cfg.pose_timeout_ms
                ));
            }
            let _ = to_loop.try_send(FromWire::Pose(m));
        }
        if let Some(sub) = &self.gripper_state {
            while let Ok(Some(r)) = sub.take() {
                let g = r.message.data;
                if g.is_finite() {
                    let _ = to_loop.try_send(FromWire::Gripper(g.clamp(0.0, 1.0) as f32));
                }
            }
        }
    }

    /// The tool's twist in its own frame: the mean over the last [`TWIST_BASELINE`] of
    /// poses (from two poses a few milliseconds apart, the jitter of their stamps would be
    /// most of it, and the controller plans its braking from this twist).
    fn twist_estimate(&mut self, pose: &Isometry3<f64>, at_ns: u64) -> Vector6<f64> {
        if self.recent.back().is_some_and(|(_, t)| at_ns <= *t) {
            return Vector6::zeros();
        }
        let baseline = TWIST_BASELINE.as_nanos() as u64;
        while self.recent.len() > 1 && at_ns - self.recent[1].1 >= baseline {
            self.recent.pop_front();
        }
        let twist = match self.recent.front() {
            Some((old, old_ns)) if at_ns - old_ns < 500_000_000 => {
                let dt = (at_ns - old_ns) as f64 * 1e-9;
                let (lin, ang) = motion::geometry::pose_error(old, pose);
                let (lin, ang) = (lin / dt, ang / dt);
                Vector6::new(lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
            }
            _ => Vector6::zeros(),
        };
        self.recent.push_back((*pose, at_ns));
        twist
    }
}

/// `tool_frame` to `camera_frame` from the tf tree, waited for up to [`HAND_EYE_WAIT`]; a
/// transform whose quaternion is not of unit length (to 1e-6) is no rotation and refused.
fn read_hand_eye(wire: &mut Wire, cfg: &Ros2Config) -> Result<Isometry3<f64>, String> {
    let open = |wire: &mut Wire, topic: &str, qos: &Qos| {
        wire.subscription::<TFMessage>(topic, qos)
            .map_err(|e| e.to_string())
    };
    let fixed = open(wire, &cfg.tf_static_topic, &Qos::latched())?;
    let dynamic = open(wire, &cfg.tf_topic, &cfg.pose_qos)?;
    let (tool, camera) = (&cfg.tool_frame, &cfg.camera_frame);
    let mut tree = TfTree::default();
    let start = Instant::now();
    while start.elapsed() < HAND_EYE_WAIT {
        for (sub, is_static) in [(&fixed, true), (&dynamic, false)] {
            while let Ok(Some(r)) = sub.take() {
                for t in &r.message.transforms {
                    let q = t.transform.rotation;
                    let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
                    let hand_eye = t.header.frame_id == *tool && t.child_frame_id == *camera;
                    if hand_eye && (norm - 1.0).abs() > 1e-6 {
                        return Err(format!(
                            "the hand-eye transform {tool} -> {camera} on {} has a quaternion \
                             of length {norm}: not a rotation",
                            sub.topic()
                        ));
                    }
                    if let Some(p) = isometry(&Pose::from(t.transform)) {
                        let stamp = (!is_static).then(|| t.header.stamp.as_nanos());
                        tree.set(&t.header.frame_id, &t.child_frame_id, p, stamp);
                    }
                }
            }
        }
        if let Some((tool_from_camera, _)) = tree.lookup(tool, camera) {
            tracing::info!(
                "ros2 backend: hand-eye calibration {tool} -> {camera} from the tf tree: {tool_from_camera}"
            );
            return Ok(tool_from_camera);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Err(format!(
        "no transform {tool} -> {camera} on {} or {} within {HAND_EYE_WAIT:?} (control.ros2.camera_frame): \
         is the camera's static transform published?",
        cfg.tf_static_topic, cfg.tf_topic
    ))
}

/// Records a tf message's links; the tool's pose in the base frame when a moving link of
/// its chain came in it.
fn take_tf(
    tree: &mut TfTree,
    message: &TFMessage,
    is_static: bool,
    base: &str,
    tool: &str,
) -> Option<(Isometry3<f64>, Time)> {
    let mut touched = false;
    for t in &message.transforms {
        let Some(p) = isometry(&Pose::from(t.transform)) else {
            continue;
        };
        let stamp = (!is_static).then(|| t.header.stamp.as_nanos());
        tree.set(&t.header.frame_id, &t.child_frame_id, p, stamp);
        touched |= !is_static;
    }
    if !touched {
        return None;
    }
    let (pose, stamp) = tree.lookup(base, tool)?;
    // An all-static chain never moves: it is no measurement of the arm.
    let stamp = stamp?;
    Some((pose, Time::from_nanos(stamp)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ros2_io::msg::geometry_msgs::{Transform, TransformStamped};

    fn transform_of(pose: &Isometry3<f64>) -> Transform {
        Transform::from(wire_pose(pose))
    }

    #[test]
    fn a_stamp_becomes_the_monotonic_time_it_names() {
        let real_now = Time::from_nanos(1_700_000_000_000_000_000);
        let ten_ms_ago = Time::from_nanos(1_700_000_000_000_000_000 - 10_000_000);
        assert_eq!(
            monotonic_from_stamp(ten_ms_ago, real_now, 5_000_000_000),
            4_990_000_000
        );
        assert_eq!(
            monotonic_from_stamp(Time::default(), real_now, 77),
            77,
            "unstamped"
        );
        let future = Time::from_nanos(1_700_000_000_000_000_000 + 10_000_000);
        assert_eq!(
            monotonic_from_stamp(future, real_now, 77),
            77,
            "clocks apart"
        );
    }

    #[test]
    fn a_bad_wire_pose_is_refused() {
        assert!(isometry(&Pose::new([0.0, 0.0, 0.4], [0.0, 0.0, 0.0, 1.0])).is_some());
        assert!(isometry(&Pose::new([0.0, 0.0, f64::NAN], [0.0, 0.0, 0.0, 1.0])).is_none());
        assert!(isometry(&Pose::new([0.0, 0.0, 0.4], [0.0, 0.0, 0.0, 2.0])).is_none());
    }

    #[test]
    fn a_tf_message_moving_the_chain_yields_the_tool_pose() {
        let link = |parent: &str, child: &str, x: f64, stamp: u64| TransformStamped {
            header: Header::new(Time::from_nanos(stamp), parent),
            child_frame_id: child.into(),
            transform: transform_of(&Isometry3::translation(x, 0.0, 0.0)),
        };
        let mut tree = TfTree::default();
        let fixed = TFMessage {
            transforms: vec![link("flange", "tool0", 0.1, 0)],
        };
        assert!(take_tf(&mut tree, &fixed, true, "base_link", "tool0").is_none());
        let moving = TFMessage {
            transforms: vec![link("base_link", "flange", 0.3, 42)],
        };
        let (pose, stamp) = take_tf(&mut tree, &moving, false, "base_link", "tool0").unwrap();
        assert!((pose.translation.x - 0.4).abs() < 1e-12);
        assert_eq!(stamp.as_nanos(), 42);
    }
}
