//! The arm's thread: integrates the twist commands over the spans their stamps give them
//! (`timeline`), at its own rate, within the arm's limits, and publishes the tool pose, `/tf` and the gripper's state, stamped when measured.

use crate::config::SimRos2Config;
use crate::convert::{TwistFrame, pose_from_msg, pose_to_msg, tool_twist};
use crate::timeline::Timeline;
use nalgebra::{Isometry3, Vector6};
use ros2_io::msg::builtin_interfaces::Time;
use ros2_io::msg::geometry_msgs::{PoseStamped, Transform, TransformStamped, TwistStamped};
use ros2_io::msg::std_msgs::{Float64, Header};
use ros2_io::msg::tf2_msgs::TFMessage;
use ros2_io::{Publisher, Qos, Subscription, Wire, WireError, topics};
use sim::SimArm;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The arm as last measured, for the camera.
#[derive(Debug, Clone, Copy)]
pub struct ArmNow {
    pub world_from_tool: Isometry3<f64>,
    pub stamp: Time,
}

/// The arm's topics.
pub struct ArmPorts {
    twists: Subscription<TwistStamped>,
    gripper_commands: Subscription<Float64>,
    resets: Subscription<PoseStamped>,
    poses: Publisher<PoseStamped>,
    tf: Publisher<TFMessage>,
    gripper_states: Publisher<Float64>,
}

impl ArmPorts {
    /// Commands are taken best effort (any publisher matches), twists kept for 200 ms at
    /// 500 Hz (every one is integrated over its own span, however late this thread wakes);
    /// the arm's state is published reliable (any subscriber matches).
    pub fn open(wire: &mut Wire) -> Result<Self, WireError> {
        let take = Qos {
            depth: 10,
            ..Qos::sensor_data()
        };
        let twists = Qos {
            depth: 100,
            ..Qos::sensor_data()
        };
        Ok(ArmPorts {
            twists: wire.subscription(topics::TWIST_COMMAND, &twists)?,
            gripper_commands: wire.subscription(topics::GRIPPER_COMMAND, &take)?,
            resets: wire.subscription(
                topics::SIM_ARM_RESET,
                &Qos {
                    depth: 1,
                    ..Qos::sensor_data()
                },
            )?,
            poses: wire.publisher(topics::TOOL_POSE, &Qos::reliable())?,
            tf: wire.publisher(topics::TF, &Qos::reliable())?,
            gripper_states: wire.publisher(topics::GRIPPER_STATE, &Qos::reliable())?,
        })
    }
}

/// What the thread shares with the process.
pub struct ArmShared {
    pub now: Mutex<ArmNow>,
    pub cycles: AtomicU64,
    pub stop: AtomicBool,
}

/// Runs the arm until `shared.stop`.
pub fn run(mut arm: SimArm, ports: ArmPorts, config: SimRos2Config, shared: Arc<ArmShared>) {
    let period = Duration::from_secs_f64(1.0 / config.arm_rate_hz);
    let timeout_ns = config.command_timeout_ms * 1_000_000;
    let mut timeline = Timeline::new(Time::now().as_nanos(), timeout_ns);
    let mut gripper = 0.0f32;
    let mut unknown_frame_said = false;
    let mut next = Instant::now() + period;
    let mut cycle = 0u64;
    while !shared.stop.load(Ordering::SeqCst) {
        if let Some(reset) = take_latest(&ports.resets) {
            match pose_from_msg(&reset.pose).map(|p| arm.teleport(&p)) {
                Some(Ok(())) => tracing::info!("arm reset to {:?}", reset.pose.position),
                Some(Err(e)) => tracing::warn!("arm reset refused: {e}"),
                None => tracing::warn!("arm reset refused: the pose is not finite"),
            }
            timeline.reset(Time::now().as_nanos());
        }
        if let Some(g) = take_latest(&ports.gripper_commands)
            && g.data.is_finite()
        {
            gripper = g.data.clamp(0.0, 1.0) as f32;
        }
        let twists = take_all(&ports.twists);
        let commands = twists.iter().map(|t| {
            let twist = match TwistFrame::of(&t.header.frame_id) {
                Some(frame) => {
                    tool_twist(&t.twist, frame, &arm.pose()).unwrap_or_else(Vector6::zeros)
                }
                None => {
                    if !unknown_frame_said {
                        tracing::warn!(
                            "twist in frame `{}` ignored: {} takes `{}` (tool) or `{}` (base)",
                            t.header.frame_id,
                            topics::TWIST_COMMAND,
                            topics::TOOL_FRAME,
                            topics::BASE_FRAME
                        );
                        unknown_frame_said = true;
                    }
                    Vector6::zeros()
                }
            };
            (t.header.stamp.as_nanos(), twist)
        });
        let commands: Vec<_> = commands.collect();
        // Without a fresh command the timeline rests the arm, as MoveIt Servo does.
        for (twist, dt) in timeline.advance(commands, Time::now().as_nanos()) {
            arm.step(&twist, gripper, dt);
        }
        publish_state(
            &ports,
            &arm,
            cycle.is_multiple_of(u64::from(config.tf_every)),
            &shared,
        );
        cycle += 1;
        shared.cycles.store(cycle, Ordering::Relaxed);
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
        next = (next + period).max(Instant::now());
    }
}

fn take_all<M: ros2_io::msg::Message>(sub: &Subscription<M>) -> Vec<M> {
    match sub.take_all() {
        Ok(r) => r.into_iter().map(|r| r.message).collect(),
        Err(e) => {
            tracing::warn!("{e}");
            Vec::new()
        }
    }
}

fn take_latest<M: ros2_io::msg::Message>(sub: &Subscription<M>) -> Option<M> {
    match sub.take_latest() {
        Ok(r) => r.map(|r| r.message),
        Err(e) => {
            tracing::warn!("{e}");
            None
        }
    }
}

fn publish_state(ports: &ArmPorts, arm: &SimArm, with_tf: bool, shared: &ArmShared) {
    let stamp = Time::now();
    let pose = arm.pose();
    let header = Header::new(stamp, topics::BASE_FRAME);
    *shared
        .now
        .lock()
        .expect("the camera never panics holding it") = ArmNow {
        world_from_tool: pose,
        stamp,
    };
    let msg = pose_to_msg(&pose);
    let results = [
        ports.poses.publish(PoseStamped {
            header: header.clone(),
            pose: msg,
        }),
        ports.gripper_states.publish(Float64 {
            data: f64::from(arm.gripper()),
        }),
    ];
    let tf = with_tf.then(|| {
        ports.tf.publish(TFMessage {
            transforms: vec![TransformStamped {
                header,
                child_frame_id: topics::TOOL_FRAME.into(),
                transform: Transform::from(msg),
            }],
        })
    });
    for r in results.into_iter().chain(tf) {
        if let Err(e) = r {
            tracing::warn!("{e}");
        }
    }
}
