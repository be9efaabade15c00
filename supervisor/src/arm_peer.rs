//! A simulated arm on ROS 2, for the jitter bench's `ros2` phase: on its own thread of the
//! bench process, it takes the twists control_proc publishes and publishes the tool pose
//! (and gripper) the simulated arm reaches, at 250 Hz, on the topics of control's
//! `[control.ros2]`. So control's loop runs its `ros2` backend against a live peer in
//! another process, over real DDS on loopback.

use control_proc::config::{PoseSource, Ros2Config};
use control_proc::{ArmParams, Robot};
use ros2_io::msg::builtin_interfaces::Time;
use ros2_io::msg::geometry_msgs::{Pose, PoseStamped, TwistStamped};
use ros2_io::msg::std_msgs::{Float64, Header};
use ros2_io::{Wire, WireConfig, WireError};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Pose rate of the peer, as a robot driver's state topic.
const STEP: Duration = Duration::from_millis(4);

/// The running peer; dropping it stops it.
pub struct ArmPeer {
    stop: Arc<AtomicBool>,
    twists: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl ArmPeer {
    /// Starts the peer for `cfg` on `wire`, the arm `arm`; fails when its topics do not open.
    pub fn start(cfg: &Ros2Config, wire: &WireConfig, arm: &ArmParams) -> Result<Self, WireError> {
        if cfg.pose_source != PoseSource::PoseStamped {
            return Err(WireError::Topic {
                topic: cfg.tf_topic.clone(),
                reason: "the bench's arm peer publishes PoseStamped only: run it with \
                         control.ros2.pose_source = \"pose_stamped\""
                    .into(),
            });
        }
        let stop = Arc::new(AtomicBool::new(false));
        let twists = Arc::new(AtomicU64::new(0));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (cfg, wire, arm) = (cfg.clone(), wire.clone(), arm.clone());
        let (stop2, twists2) = (stop.clone(), twists.clone());
        let thread = std::thread::Builder::new()
            .name("arm-peer".into())
            .spawn(move || run(&cfg, &wire, &arm, &stop2, &twists2, ready_tx))
            .expect("spawning the arm peer thread");
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self {
                stop,
                twists,
                thread: Some(thread),
            }),
            Ok(Err(e)) => {
                let _ = thread.join();
                Err(e)
            }
            Err(_) => Err(WireError::Topic {
                topic: String::new(),
                reason: "the arm peer thread ended before opening its topics".into(),
            }),
        }
    }

    /// Twists received so far.
    pub fn twists_received(&self) -> u64 {
        self.twists.load(Ordering::Relaxed)
    }
}

impl Drop for ArmPeer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn run(
    cfg: &Ros2Config,
    wire_cfg: &WireConfig,
    arm: &ArmParams,
    stop: &AtomicBool,
    count: &AtomicU64,
    ready: std::sync::mpsc::Sender<Result<(), WireError>>,
) {
    let opened = (|| {
        let mut wire = Wire::open(wire_cfg, "bench_arm_peer")?;
        let twists = wire.subscription::<TwistStamped>(&cfg.twist_topic, &cfg.twist_qos)?;
        let gripper_cmd =
            wire.subscription::<Float64>(&cfg.gripper_command_topic, &cfg.gripper_qos)?;
        let poses = wire.publisher::<PoseStamped>(&cfg.pose_topic, &cfg.pose_qos)?;
        let gripper_state = (!cfg.gripper_state_topic.is_empty())
            .then(|| wire.publisher::<Float64>(&cfg.gripper_state_topic, &cfg.pose_qos))
            .transpose()?;
        Ok((wire, twists, gripper_cmd, poses, gripper_state))
    })();
    let (_wire, twists, gripper_cmd, poses, gripper_state) = match opened {
        Ok(o) => {
            let _ = ready.send(Ok(()));
            o
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let mut sim = arm.sim_arm();
    let (mut twist, mut twist_at, mut gripper) = ([0.0; 6], Instant::now(), 0.0f32);
    let mut next = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        for t in twists.take_all().unwrap_or_default() {
            twist = t.message.twist.to_array();
            twist_at = Instant::now();
            count.fetch_add(1, Ordering::Relaxed);
        }
        for g in gripper_cmd.take_all().unwrap_or_default() {
            gripper = g.message.data as f32;
        }
        // A servo driver's own timeout: no twist for 100 ms, no motion.
        if twist_at.elapsed() > Duration::from_millis(100) {
            twist = [0.0; 6];
        }
        let _ = sim.command(&nalgebra::Vector6::from(twist), gripper, STEP.as_secs_f64());
        let p = sim.pose();
        let (t, q) = (p.translation.vector, p.rotation.coords);
        let _ = poses.publish(PoseStamped {
            header: Header::new(Time::now(), cfg.base_frame.clone()),
            pose: Pose::new([t.x, t.y, t.z], [q.x, q.y, q.z, q.w]),
        });
        if let Some(g) = &gripper_state {
            let _ = g.publish(Float64 {
                data: f64::from(sim.gripper()),
            });
        }
        next += STEP;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}
