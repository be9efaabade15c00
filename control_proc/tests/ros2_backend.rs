//! The `ros2` robot backend between real processes over real DDS: control_proc drives an arm
//! peer (this test binary rerun as a simulated arm on ROS 2: twists in, tool poses out, as a
//! MoveIt Servo driver would be) while the test watches the twists on the wire. Killing the
//! peer with SIGKILL mid-motion must bring zero twist within one watchdog period and a
//! `Degraded` heartbeat naming the pose topic; a new peer must be driven again, the job
//! unchanged. Everything runs in a private network namespace holding only `lo`
//! (`ros2_io::netns`).

mod common;

use control_proc::Robot;
use ros2_io::msg::builtin_interfaces::Time;
use ros2_io::msg::geometry_msgs::{Pose, PoseStamped, TwistStamped};
use ros2_io::msg::std_msgs::{Float64, Header};
use ros2_io::{Qos, Wire, WireConfig, topics};
use shm_types::topics::{Commands, Heartbeats, RobotStates, TwistCommands};
use shm_types::{
    Bus, CommandKind, ControlMode, Heartbeat, ProcessState, RobotState, SupervisorCommand,
    TwistCommand, monotonic_ns,
};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

const PEER: &str = "DINOBOT_ROS2_ARM_PEER";
const WATCHDOG_MS: u64 = 100;

/// The peer: the repository scene's simulated arm on ROS 2, stepped at 250 Hz by the
/// newest twist (held at most 100 ms, as a servo driver's own timeout), its tool pose
/// published every step.
fn run_arm_peer() {
    let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/tabletop.toml");
    let text = std::fs::read_to_string(scene).unwrap();
    let mut arm = control_proc::config::parse_arm(std::path::Path::new(scene), &text)
        .unwrap()
        .sim_arm();
    let mut wire = Wire::open(&WireConfig::default(), "arm_peer").unwrap();
    let twists = wire
        .subscription::<TwistStamped>(topics::TWIST_COMMAND, &Qos::reliable())
        .unwrap();
    let gripper_cmd = wire
        .subscription::<Float64>(topics::GRIPPER_COMMAND, &Qos::reliable())
        .unwrap();
    let poses = wire
        .publisher::<PoseStamped>(topics::TOOL_POSE, &Qos::sensor_data())
        .unwrap();
    let gripper_state = wire
        .publisher::<Float64>(topics::GRIPPER_STATE, &Qos::sensor_data())
        .unwrap();
    let (mut twist, mut twist_at, mut gripper) = ([0.0; 6], Instant::now(), 0.0f32);
    let dt = 0.004;
    loop {
        for t in twists.take_all().unwrap() {
            assert_eq!(t.message.header.frame_id, topics::TOOL_FRAME);
            twist = t.message.twist.to_array();
            twist_at = Instant::now();
        }
        for g in gripper_cmd.take_all().unwrap() {
            gripper = g.message.data as f32;
        }
        if twist_at.elapsed() > Duration::from_millis(100) {
            twist = [0.0; 6];
        }
        arm.command(&nalgebra::Vector6::from(twist), gripper, dt)
            .unwrap();
        let p = arm.pose();
        let (t, q) = (p.translation.vector, p.rotation.coords);
        poses
            .publish(PoseStamped {
                header: Header::new(Time::now(), topics::BASE_FRAME),
                pose: Pose::new([t.x, t.y, t.z], [q.x, q.y, q.z, q.w]),
            })
            .unwrap();
        gripper_state
            .publish(Float64 {
                data: f64::from(arm.gripper()),
            })
            .unwrap();
        std::thread::sleep(Duration::from_secs_f64(dt));
    }
}

/// A process killed when the test ends, however it ends.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start_peer() -> Guard {
    let exe = std::env::current_exe().unwrap();
    Guard(
        Command::new(exe)
            .args(["--exact", "a_killed_robot_peer_stops_the_arm_within_a_watchdog_period_and_a_new_one_is_driven", "--nocapture"])
            .env(PEER, "arm")
            .spawn()
            .unwrap(),
    )
}

/// What the test sees of the pipeline and the wire.
struct Watch {
    states: iceoryx2::port::subscriber::Subscriber<shm_types::bus::Ipc, RobotState, ()>,
    beats: iceoryx2::port::subscriber::Subscriber<shm_types::bus::Ipc, Heartbeat, ()>,
    jog: iceoryx2::port::publisher::Publisher<shm_types::bus::Ipc, TwistCommand, ()>,
    wire_twists: ros2_io::Subscription<TwistStamped>,
    seq: u64,
    state: Option<(RobotState, u64)>,
    beat: Option<Heartbeat>,
    /// Twists seen on the wire: (received at, monotonic ns; twist).
    seen: Vec<(u64, [f64; 6])>,
}

impl Watch {
    /// Feeds the jog, takes what came, for `d`.
    fn run(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.seq += 1;
            let jog = [0.03, 0.0, 0.0, 0.0, 0.0, 0.0];
            self.jog
                .send_copy(TwistCommand::now(self.seq, jog, 0.0))
                .unwrap();
            while let Ok(Some(s)) = self.states.receive() {
                self.state = Some((*s.payload(), monotonic_ns()));
            }
            while let Ok(Some(s)) = self.beats.receive() {
                if s.payload().process.as_str() == "control" {
                    self.beat = Some(*s.payload());
                }
            }
            for t in self.wire_twists.take_all().unwrap() {
                assert_eq!(t.message.header.frame_id, topics::TOOL_FRAME);
                self.seen.push((monotonic_ns(), t.message.twist.to_array()));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Runs until `done` holds (checked every 50 ms), at most `limit`.
    fn until(&mut self, limit: Duration, mut done: impl FnMut(&Watch) -> bool) -> bool {
        let end = Instant::now() + limit;
        while Instant::now() < end {
            self.run(Duration::from_millis(50));
            if done(self) {
                return true;
            }
        }
        false
    }

    fn moving(&self) -> bool {
        self.state.is_some_and(|(s, at)| {
            s.mode == ControlMode::Velocity
                && s.ee_twist[0] > 0.02
                && monotonic_ns() - at < 50_000_000
        })
    }
}

#[test]
fn a_killed_robot_peer_stops_the_arm_within_a_watchdog_period_and_a_new_one_is_driven() {
    if std::env::var_os(PEER).is_some() {
        return run_arm_peer();
    }
    if ros2_io::netns::isolate(
        "a_killed_robot_peer_stops_the_arm_within_a_watchdog_period_and_a_new_one_is_driven",
    ) {
        return;
    }
    let mut peer = start_peer();
    let control = common::ControlProcess::start(
        "ros2",
        &format!(
            "watchdog_ms = {WATCHDOG_MS}\nbackend = \"ros2\"\n\n[control.ros2]\npose_timeout_ms = 50\n"
        ),
    );
    let bus = Bus::with_namespace("tester", &control.namespace, true).unwrap();
    let mut wire = Wire::open(&WireConfig::default(), "observer").unwrap();
    let mut watch = Watch {
        states: bus.subscriber::<RobotStates>().unwrap(),
        beats: bus.subscriber::<Heartbeats>().unwrap(),
        jog: bus.publisher::<TwistCommands>().unwrap(),
        wire_twists: wire
            .subscription::<TwistStamped>(topics::TWIST_COMMAND, &Qos::sensor_data())
            .unwrap(),
        seq: 0,
        state: None,
        beat: None,
        seen: Vec::new(),
    };
    let commands = bus.publisher::<Commands>().unwrap();

    // Poses cross the wire: control publishes robot states from them.
    assert!(
        watch.until(Duration::from_secs(30), |w| w.state.is_some()),
        "no robot state from the ros2 backend in 30 s; heartbeat: {:?}",
        watch.beat.map(|b| b.detail)
    );
    commands
        .send_copy(SupervisorCommand::new("control", CommandKind::VelocityMode))
        .unwrap();
    assert!(
        watch.until(Duration::from_secs(10), Watch::moving),
        "the arm did not follow the jog: {:?}",
        watch.state.map(|(s, _)| (s.mode, s.ee_twist))
    );
    let (before, _) = watch.state.unwrap();
    watch.run(Duration::from_millis(500));
    let (after, _) = watch.state.unwrap();
    let moved = after.world_from_ee.translation[0] - before.world_from_ee.translation[0];
    // 0.03 m/s along the tool's x (the tool points down, rolled half a turn about x: the
    // same as the base's x) for at least half a second.
    assert!(moved > 0.01, "the peer's arm moved {moved} m");
    let job = after.job_id;
    assert!(
        watch.seen.iter().rev().take(10).all(|(_, t)| t[0] > 0.02),
        "{:?}",
        &watch.seen[watch.seen.len().saturating_sub(10)..]
    );

    // SIGKILL mid-motion.
    let killed_at = monotonic_ns();
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(peer.0.id() as i32, libc::SIGKILL) };
    let _ = peer.0.wait();
    watch.run(Duration::from_millis(1000));
    let first_zero = watch
        .seen
        .iter()
        .find(|(at, t)| *at > killed_at && t.iter().all(|v| *v == 0.0))
        .map(|(at, _)| (at - killed_at) as f64 * 1e-6)
        .expect("no zero twist after the kill");
    println!("zero twist on the wire {first_zero:.1} ms after SIGKILL of the robot peer");
    assert!(first_zero <= WATCHDOG_MS as f64, "{first_zero} ms");
    let late: Vec<_> = watch
        .seen
        .iter()
        .filter(|(at, _)| *at > killed_at + WATCHDOG_MS * 1_000_000)
        .collect();
    assert!(
        !late.is_empty() && late.iter().all(|(_, t)| t.iter().all(|v| *v == 0.0)),
        "twists after the watchdog period must all be zero"
    );
    let beat = watch.beat.unwrap();
    assert_eq!(
        beat.state,
        ProcessState::Degraded,
        "{}",
        beat.detail.as_str()
    );
    assert!(
        beat.detail.as_str().contains(topics::TOOL_POSE),
        "{}",
        beat.detail.as_str()
    );

    // A new peer: driven again, the same job.
    let restarted_at = Instant::now();
    let _peer = start_peer();
    assert!(
        watch.until(Duration::from_secs(30), Watch::moving),
        "not driven again after the peer came back: {:?}",
        watch.beat.map(|b| b.detail)
    );
    println!(
        "moving again {:.1} s after the new peer started (DDS discovery included)",
        restarted_at.elapsed().as_secs_f64()
    );
    watch.run(Duration::from_millis(300));
    let (state, _) = watch.state.unwrap();
    assert_eq!(state.job_id, job);
    let beat = watch.beat.unwrap();
    assert_eq!(
        beat.state,
        ProcessState::Running,
        "{}",
        beat.detail.as_str()
    );
    assert!(watch.seen.last().unwrap().1[0] > 0.02);
}
