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
    Bus, CommandKind, ControlMode, Heartbeat, JobState, ProcessState, RobotState,
    SupervisorCommand, TwistCommand, monotonic_ns,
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

/// This binary rerun as the arm peer (`test`: the test it reruns, whose body then plays it).
fn start_peer(test: &str) -> Guard {
    let exe = std::env::current_exe().unwrap();
    Guard(
        Command::new(exe)
            .args(["--exact", test, "--nocapture"])
            .env(PEER, "arm")
            .spawn()
            .unwrap(),
    )
}

/// A servo the test plays perception for.
struct Servo {
    goal: u64,
    /// World-from-camera where the camera should end.
    target: nalgebra::Isometry3<f64>,
    estimates:
        iceoryx2::port::publisher::Publisher<shm_types::bus::Ipc, shm_types::AlignmentEstimate, ()>,
    seq: u64,
    last: Instant,
}

/// What the test sees of the pipeline and the wire.
struct Watch {
    states: iceoryx2::port::subscriber::Subscriber<shm_types::bus::Ipc, RobotState, ()>,
    beats: iceoryx2::port::subscriber::Subscriber<shm_types::bus::Ipc, Heartbeat, ()>,
    jog: iceoryx2::port::publisher::Publisher<shm_types::bus::Ipc, TwistCommand, ()>,
    wire_twists: ros2_io::Subscription<TwistStamped>,
    /// Feed the jog each tick.
    jogging: bool,
    /// Servo: publish a perfect estimate of this goal and world-from-camera target every
    /// 100 ms, from the newest fresh robot state (see [`Watch::estimate`]).
    servo: Option<Servo>,
    seq: u64,
    state: Option<(RobotState, u64)>,
    beat: Option<Heartbeat>,
    /// Twists seen on the wire: (received at, monotonic ns; twist).
    seen: Vec<(u64, [f64; 6])>,
    /// The observer's participant, kept open.
    _wire: Wire,
}

impl Watch {
    /// Feeds the jog (or the servo's estimates), takes what came, for `d`.
    fn run(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.seq += 1;
            if self.jogging {
                let jog = [0.03, 0.0, 0.0, 0.0, 0.0, 0.0];
                self.jog
                    .send_copy(TwistCommand::now(self.seq, jog, 0.0))
                    .unwrap();
            }
            self.estimate();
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

    /// What a perception that sees perfectly would say of the newest frame: the move from
    /// the camera pose at capture (the newest robot state, if under 50 ms old) to the
    /// target, stamped captured then; every 100 ms.
    fn estimate(&mut self) {
        let (Some(servo), Some((state, at))) = (&mut self.servo, self.state) else {
            return;
        };
        if monotonic_ns() - at > 50_000_000 || servo.last.elapsed() < Duration::from_millis(100) {
            return;
        }
        servo.last = Instant::now();
        servo.seq += 1;
        let camera = state.world_from_ee.to_isometry() * state.ee_from_camera.to_isometry();
        let mut trace = shm_types::Trace::new(servo.seq);
        trace.stamps_ns[shm_types::Stage::Captured as usize] =
            state.trace.at(shm_types::Stage::Captured).unwrap();
        trace.stamp(shm_types::Stage::ResultPublished);
        servo
            .estimates
            .send_copy(shm_types::AlignmentEstimate {
                trace,
                goal_id: servo.goal,
                status: shm_types::EstimateStatus::Valid,
                camera_delta: (camera.inverse() * servo.target).into(),
                world_from_camera: camera.into(),
                residual_m: 0.0005,
                confidence: 1.0,
                stage: 1,
                ..Default::default()
            })
            .unwrap();
    }

    fn moving(&self) -> bool {
        self.state.is_some_and(|(s, at)| {
            s.mode == ControlMode::Velocity
                && s.ee_twist[0] > 0.02
                && monotonic_ns() - at < 50_000_000
        })
    }
}

/// Kills `peer` with SIGKILL and watches for a second: the first zero twist on the wire
/// after the kill, in ms, checked to be within one watchdog period, every later twist zero,
/// and the heartbeat `Degraded` naming the pose topic.
fn kill_and_check_zero(watch: &mut Watch, peer: &mut Guard) -> f64 {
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
    first_zero
}

/// The pipeline side of a test: control_proc on the ros2 backend and what watches it.
fn start_control(label: &str) -> (common::ControlProcess, Bus, Watch) {
    let control = common::ControlProcess::start(
        label,
        &format!(
            "watchdog_ms = {WATCHDOG_MS}\nbackend = \"ros2\"\n\n[control.ros2]\npose_timeout_ms = 50\n"
        ),
    );
    let bus = Bus::with_namespace("tester", &control.namespace, true).unwrap();
    let mut wire = Wire::open(&WireConfig::default(), "observer").unwrap();
    let watch = Watch {
        states: bus.subscriber::<RobotStates>().unwrap(),
        beats: bus.subscriber::<Heartbeats>().unwrap(),
        jog: bus.publisher::<TwistCommands>().unwrap(),
        wire_twists: wire
            .subscription::<TwistStamped>(topics::TWIST_COMMAND, &Qos::sensor_data())
            .unwrap(),
        jogging: false,
        servo: None,
        seq: 0,
        state: None,
        beat: None,
        seen: Vec::new(),
        _wire: wire,
    };
    (control, bus, watch)
}

#[test]
fn a_robot_peer_killed_mid_servo_stops_the_arm_and_the_servo_ends_on_the_new_one() {
    if std::env::var_os(PEER).is_some() {
        return run_arm_peer();
    }
    if ros2_io::netns::isolate(
        "a_robot_peer_killed_mid_servo_stops_the_arm_and_the_servo_ends_on_the_new_one",
    ) {
        return;
    }
    let mut peer =
        start_peer("a_robot_peer_killed_mid_servo_stops_the_arm_and_the_servo_ends_on_the_new_one");
    let (_control, bus, mut watch) = start_control("ros2servo");
    let commands = bus.publisher::<Commands>().unwrap();
    assert!(
        watch.until(Duration::from_secs(30), |w| w.state.is_some()),
        "no robot state from the ros2 backend in 30 s"
    );
    // The camera should end 15 cm along the base's x from where it starts.
    let (start, _) = watch.state.unwrap();
    let camera = start.world_from_ee.to_isometry() * start.ee_from_camera.to_isometry();
    let target = nalgebra::Isometry3::translation(0.15, 0.0, 0.0) * camera;
    const GOAL: u64 = 7;
    let mut servo = SupervisorCommand::new("control", CommandKind::StartServo);
    servo.arg = GOAL;
    servo.mode = 6;
    commands.send_copy(servo).unwrap();
    watch.servo = Some(Servo {
        goal: GOAL,
        target,
        estimates: bus.publisher::<shm_types::topics::Alignments>().unwrap(),
        seq: 0,
        last: Instant::now() - Duration::from_secs(1),
    });
    // Mid-servo: a third of the way, still running.
    let x0 = start.world_from_ee.translation[0];
    assert!(
        watch.until(Duration::from_secs(10), |w| w
            .state
            .is_some_and(|(s, _)| s.world_from_ee.translation[0] - x0 > 0.05)),
        "the servo did not move the arm: {:?}",
        watch.state.map(|(s, _)| (s.mode, s.job_state))
    );
    let (mid, _) = watch.state.unwrap();
    assert_eq!(
        (mid.mode, mid.job_id, mid.job_state),
        (ControlMode::Servo, GOAL, JobState::Running)
    );
    let zero_ms = kill_and_check_zero(&mut watch, &mut peer);
    println!("mid-servo: zero twist on the wire {zero_ms:.1} ms after SIGKILL of the robot peer");

    // The new peer's arm starts where the first one did: the servo takes it to the target.
    let _peer =
        start_peer("a_robot_peer_killed_mid_servo_stops_the_arm_and_the_servo_ends_on_the_new_one");
    let back = Instant::now();
    assert!(
        watch.until(Duration::from_secs(30), |w| w
            .state
            .is_some_and(|(s, _)| s.job_state != JobState::Running)),
        "the servo did not end after the peer came back: {:?}",
        watch.beat.map(|b| b.detail)
    );
    let (end, _) = watch.state.unwrap();
    assert_eq!(
        (end.job_id, end.job_state),
        (GOAL, JobState::Done),
        "{:?}",
        end.job_failure
    );
    let camera = end.world_from_ee.to_isometry() * end.ee_from_camera.to_isometry();
    let off = (camera.translation.vector - target.translation.vector).norm();
    println!(
        "the same servo converged {:.1} s after the new peer started, {:.1} mm from its target",
        back.elapsed().as_secs_f64(),
        off * 1e3
    );
    assert!(off < 0.003, "{off} m from the target");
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
    let name = "a_killed_robot_peer_stops_the_arm_within_a_watchdog_period_and_a_new_one_is_driven";
    let mut peer = start_peer(name);
    let (_control, bus, mut watch) = start_control("ros2");
    watch.jogging = true;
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
    watch.run(Duration::from_millis(1000));
    let (after, _) = watch.state.unwrap();
    let moved = after.world_from_ee.translation[0] - before.world_from_ee.translation[0];
    // 0.03 m/s along the tool's x (the tool points down, rolled half a turn about x: the
    // same as the base's x) for a second: 3 cm, a third of that when a loaded machine
    // holds up the test's jog feed past control's velocity watchdog now and then.
    assert!(moved > 0.01, "the peer's arm moved {moved} m");
    let job = after.job_id;
    assert!(
        watch.seen.iter().rev().take(10).all(|(_, t)| t[0] > 0.02),
        "{:?}",
        &watch.seen[watch.seen.len().saturating_sub(10)..]
    );

    // SIGKILL mid-motion.
    let first_zero = kill_and_check_zero(&mut watch, &mut peer);
    println!("zero twist on the wire {first_zero:.1} ms after SIGKILL of the robot peer");

    // A new peer: driven again, the same job.
    let restarted_at = Instant::now();
    let _peer = start_peer(name);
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

/// Publishes, until dropped, the tool pose (PoseStamped at 250 Hz) and `camera` as the
/// static transform tool0 -> camera_color_optical_frame, from a thread of the test.
struct TfPeer {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl TfPeer {
    fn start(camera: ros2_io::msg::geometry_msgs::Transform) -> Self {
        use ros2_io::msg::geometry_msgs::TransformStamped;
        use ros2_io::msg::tf2_msgs::TFMessage;
        use std::sync::atomic::Ordering;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut wire = Wire::open(&WireConfig::default(), "tf_peer").unwrap();
            let fixed = wire
                .publisher::<TFMessage>("/tf_static", &Qos::latched())
                .unwrap();
            let poses = wire
                .publisher::<PoseStamped>(topics::TOOL_POSE, &Qos::sensor_data())
                .unwrap();
            fixed
                .publish(TFMessage {
                    transforms: vec![TransformStamped {
                        header: Header::new(Time::now(), topics::TOOL_FRAME),
                        child_frame_id: topics::CAMERA_FRAME.into(),
                        transform: camera,
                    }],
                })
                .unwrap();
            while !flag.load(Ordering::Relaxed) {
                poses
                    .publish(PoseStamped {
                        header: Header::new(Time::now(), topics::BASE_FRAME),
                        pose: Pose::new([0.0, 0.0, 0.43], [1.0, 0.0, 0.0, 0.0]),
                    })
                    .unwrap();
                std::thread::sleep(Duration::from_millis(4));
            }
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for TfPeer {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[test]
fn the_hand_eye_calibration_comes_from_tf_static_and_must_be_a_rotation() {
    use ros2_io::msg::geometry_msgs::{Quaternion, Transform, Vector3};
    if ros2_io::netns::isolate(
        "the_hand_eye_calibration_comes_from_tf_static_and_must_be_a_rotation",
    ) {
        return;
    }
    let extra =
        "backend = \"ros2\"\n\n[control.ros2]\ncamera_frame = \"camera_color_optical_frame\"\n";
    // A quarter turn about z, 6 cm along y.
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let good = Transform {
        translation: Vector3 {
            x: 0.0,
            y: 0.06,
            z: -0.1,
        },
        rotation: Quaternion {
            x: 0.0,
            y: 0.0,
            z: s,
            w: s,
        },
    };
    {
        let _peer = TfPeer::start(good);
        let control = common::ControlProcess::start("tfgood", extra);
        let bus = Bus::with_namespace("tester", &control.namespace, true).unwrap();
        let states = bus.subscriber::<RobotStates>().unwrap();
        let t0 = Instant::now();
        let state = loop {
            if let Ok(Some(s)) = states.receive() {
                break *s.payload();
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "no robot state in 30 s"
            );
            std::thread::sleep(Duration::from_millis(10));
        };
        let e = state.ee_from_camera;
        assert!(
            (e.translation[1] - 0.06).abs() < 1e-12 && (e.translation[2] + 0.1).abs() < 1e-12,
            "{e:?}"
        );
        assert!(
            (e.rotation_xyzw[2] - s).abs() < 1e-12 && (e.rotation_xyzw[3] - s).abs() < 1e-12,
            "{e:?}"
        );
    }
    // A scaled quaternion is no rotation: control refuses to start, saying why.
    let bad = Transform {
        rotation: Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.2,
        },
        ..good
    };
    let _peer = TfPeer::start(bad);
    let mut control = common::ControlProcess::start_piped("tfbad", extra);
    let status = control.child.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(control.child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(!status.success());
    assert!(err.contains("not a rotation"), "{err}");
}
