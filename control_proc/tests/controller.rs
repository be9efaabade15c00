//! The controller driven against the simulated arm in simulated time: the promises of each
//! control mode, the watchdog and shutdown.

use control_proc::config::{self, ArmParams, ControlConfig};
use control_proc::events::{Event, EventSink};
use control_proc::handoff::Receiver;
use control_proc::{Controller, Robot};
use motion::geometry::{pose_from_xyz_rpy_deg, split};
use motion::{Trajectory, TrajectorySample};
use nalgebra::{Isometry3, Vector6};
use shm_types::{
    AlignmentEstimate, CommandKind, ControlMode, EstimateStatus, FixedStr, JobState, Pose, Stage,
    SupervisorCommand, Trace, TwistCommand,
};
use sim::SimArm;
use std::path::Path;

const ARM: &str = r#"
[arm]
start_pose = { xyz = [0.0, 0.0, 0.43], rpy_deg = [180.0, 0.0, 0.0] }
ee_from_camera = { xyz = [0.0, 0.06, 0.0], rpy_deg = [0.0, 0.0, 0.0] }
workspace = { min = [-0.45, -0.35, 0.12], max = [0.45, 0.35, 0.60] }
limits = { linear_mps = 0.25, angular_dps = 60.0, linear_accel_mps2 = 1.0, angular_accel_dps2 = 360.0 }
"#;

const DT: f64 = 0.002;
const DT_NS: u64 = 2_000_000;

fn arm_params() -> ArmParams {
    config::parse_arm(Path::new("test-scene.toml"), ARM).unwrap()
}

struct Rig {
    arm: SimArm,
    ctl: Controller,
    events: Receiver<Event>,
    now: u64,
    seq: u64,
}

impl Rig {
    fn new() -> Self {
        Self::with_config(ControlConfig::default())
    }

    fn with_config(cfg: ControlConfig) -> Self {
        let params = arm_params();
        let arm = params.sim_arm();
        let (sink, events) = EventSink::channel();
        let ctl = Controller::new(&cfg, arm.limits(), arm.ee_from_camera(), sink).unwrap();
        Self {
            arm,
            ctl,
            events,
            now: 1_000_000_000,
            seq: 0,
        }
    }

    fn step(&mut self) -> Vector6<f64> {
        let reading = self.arm.read().unwrap();
        let out = self.ctl.step(&reading, self.now, DT);
        self.arm.command(&out.twist, out.gripper, DT).unwrap();
        self.now += DT_NS;
        out.twist
    }

    fn run_until(&mut self, seconds: f64, mut stop: impl FnMut(&Rig) -> bool) -> bool {
        for _ in 0..(seconds / DT) as usize {
            self.step();
            if stop(self) {
                return true;
            }
        }
        false
    }

    fn command(&mut self, kind: CommandKind, arg: u64, mode: u32, pose: Pose) {
        let mut cmd = SupervisorCommand::new("control", kind);
        cmd.arg = arg;
        cmd.mode = mode;
        cmd.pose = pose;
        self.ctl.handle_command(&cmd, self.now, &mut self.arm);
    }

    fn twist(&mut self, twist: [f64; 6]) {
        self.seq += 1;
        let mut trace = Trace::new(self.seq);
        trace.stamps_ns[Stage::Published as usize] = self.now;
        let cmd = TwistCommand {
            trace,
            twist,
            gripper: 0.0,
        };
        self.ctl.handle_twist(&cmd, self.now);
    }

    fn camera(&self) -> Isometry3<f64> {
        self.arm.pose() * self.arm.ee_from_camera()
    }

    /// What a perfect, refined perception says when the bottleneck camera is at `bottleneck`.
    fn estimate(&mut self, goal: u64, bottleneck: &Isometry3<f64>) -> AlignmentEstimate {
        self.seq += 1;
        let mut trace = Trace::new(self.seq);
        trace.stamps_ns[Stage::Captured as usize] = self.now;
        trace.stamps_ns[Stage::ResultPublished as usize] = self.now;
        let cam = self.camera();
        AlignmentEstimate {
            trace,
            goal_id: goal,
            status: EstimateStatus::Valid,
            camera_delta: Pose::from(cam.inverse() * bottleneck),
            world_from_camera: Pose::from(cam),
            residual_m: 0.002,
            inliers: 100,
            pairs: 120,
            stage: 1,
            confidence: 0.9,
        }
    }

    fn events(&self) -> Vec<Event> {
        self.events.try_iter().collect()
    }
}

fn speed(t: &Vector6<f64>) -> (f64, f64) {
    let (l, a) = split(t);
    (l.norm(), a.norm())
}

#[test]
fn go_to_pose_converges_within_tolerance_and_reports_done() {
    let mut rig = Rig::new();
    let target = pose_from_xyz_rpy_deg([0.12, -0.08, 0.30], [180.0, 0.0, 25.0]);
    rig.command(CommandKind::GoToPose, 7, 0, Pose::from(target));
    assert_eq!(rig.ctl.job().state, JobState::Running);
    let done = rig.run_until(10.0, |r| r.ctl.job().state != JobState::Running);
    assert!(done, "did not finish");
    assert_eq!(rig.ctl.job().state, JobState::Done);
    assert_eq!(rig.ctl.job().id, 7);
    let p = rig.arm.pose();
    assert!((p.translation.vector - target.translation.vector).norm() < 1e-3);
    assert!(p.rotation.angle_to(&target.rotation).to_degrees() < 0.5);
    let (l, a) = speed(&rig.arm.twist());
    assert!(l < 0.002 && a < 0.01, "not settled: {l} {a}");
    rig.step();
    assert_eq!(rig.ctl.mode(), ControlMode::Idle);
}

#[test]
fn go_to_pose_outside_the_workspace_is_rejected() {
    let mut rig = Rig::new();
    let target = pose_from_xyz_rpy_deg([0.0, 0.0, 0.05], [180.0, 0.0, 0.0]);
    rig.command(CommandKind::GoToPose, 1, 0, Pose::from(target));
    assert_eq!(rig.ctl.job().state, JobState::None);
    assert!(
        rig.events()
            .iter()
            .any(|e| matches!(e, Event::Rejected { .. }))
    );
}

#[test]
fn watchdog_stops_a_stale_twist_stream_within_the_accel_limit() {
    let mut rig = Rig::new();
    rig.command(CommandKind::VelocityMode, 0, 0, Pose::IDENTITY);
    for _ in 0..500 {
        rig.twist([0.1, 0.0, 0.0, 0.0, 0.0, 0.3]);
        rig.step();
    }
    assert_eq!(rig.ctl.mode(), ControlMode::Velocity);
    let (l, a) = speed(&rig.arm.twist());
    assert!((l - 0.1).abs() < 1e-9 && (a - 0.3).abs() < 1e-9);
    // The stream stops: still following for the 100 ms timeout, then WatchdogStop.
    let stale_from = rig.now;
    let mut prev = rig.arm.twist();
    let mut tripped_at = None;
    for _ in 0..1000 {
        rig.step();
        let t = rig.arm.twist();
        let (dl, da) = speed(&(t - prev));
        assert!(dl <= 1.0 * DT + 1e-12 && da <= 360f64.to_radians() * DT + 1e-12);
        prev = t;
        if tripped_at.is_none() && rig.ctl.mode() == ControlMode::WatchdogStop {
            tripped_at = Some(rig.now);
        }
    }
    let tripped = tripped_at.expect("watchdog never tripped") - stale_from;
    assert!(
        (100_000_000..=104_000_000).contains(&tripped),
        "tripped after {tripped} ns"
    );
    assert_eq!(rig.arm.twist(), Vector6::zeros());
    assert!(
        rig.events()
            .iter()
            .any(|e| matches!(e, Event::WatchdogTripped { .. }))
    );
    // Held, the job is still the velocity job it was (a stale servo reads WatchdogStop too).
    let job = rig.ctl.job();
    assert_eq!(
        (job.kind, job.state),
        (CommandKind::VelocityMode, JobState::Running)
    );
    // Fresh commands resume motion.
    rig.twist([0.05, 0.0, 0.0, 0.0, 0.0, 0.0]);
    rig.step();
    assert_eq!(rig.ctl.mode(), ControlMode::Velocity);
}

#[test]
fn a_stamped_readings_lagging_twist_does_not_stretch_the_stop() {
    // The arm's state arrives 20 ms late, as over a wire (stamped), its twist with it.
    const LAG: usize = 10;
    let mut rig = Rig::new();
    rig.command(CommandKind::VelocityMode, 0, 0, Pose::IDENTITY);
    let mut late = std::collections::VecDeque::new();
    let mut step = |rig: &mut Rig, streaming: bool| {
        if streaming {
            rig.twist([0.0, 0.0, 0.0, 0.0, 0.0, 0.3]);
        }
        let mut now = rig.arm.read().unwrap();
        now.measured_ns = Some(rig.now);
        late.push_back(now);
        let reading = if late.len() > LAG {
            late.pop_front().unwrap()
        } else {
            late[0]
        };
        let out = rig.ctl.step(&reading, rig.now, DT);
        rig.arm.command(&out.twist, out.gripper, DT).unwrap();
        rig.now += DT_NS;
        out.twist
    };
    for _ in 0..500 {
        step(&mut rig, true);
    }
    // The stream stops: 100 ms of watchdog, then a stop at the 360 deg/s^2 limit (48 ms).
    let mut stopped_after = None;
    for i in 0..500 {
        if step(&mut rig, false) == Vector6::zeros() {
            stopped_after = Some(i as f64 * DT);
            break;
        }
    }
    let t = stopped_after.expect("the command never reached zero in 1 s");
    assert!(
        t < 0.16,
        "zero twist commanded {t:.3} s after the stream stopped"
    );
}

#[test]
fn velocity_mode_ignores_non_finite_twists() {
    let mut rig = Rig::new();
    rig.command(CommandKind::VelocityMode, 0, 0, Pose::IDENTITY);
    for _ in 0..100 {
        rig.twist([f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]);
        rig.step();
    }
    assert_eq!(rig.ctl.mode(), ControlMode::WatchdogStop);
    assert_eq!(rig.arm.twist(), Vector6::zeros());
}

fn bottleneck() -> Isometry3<f64> {
    // A camera 6 cm lower, shifted, turned 15 deg about world z, still looking down.
    pose_from_xyz_rpy_deg([0.05, 0.02, 0.37], [180.0, 0.0, -15.0])
}

#[test]
fn six_dof_servo_converges_on_a_perfect_estimator() {
    let mut rig = Rig::new();
    let goal = bottleneck() * pose_from_xyz_rpy_deg([0.0; 3], [4.0, -3.0, 0.0]);
    rig.command(CommandKind::StartServo, 42, 6, Pose::IDENTITY);
    let mut done = false;
    for i in 0..(15.0 / DT) as usize {
        // Estimates at 10 Hz, like perception on a CPU.
        if i % 50 == 0 {
            let est = rig.estimate(42, &goal);
            rig.ctl.handle_estimate(&est, rig.now);
        }
        rig.step();
        if rig.ctl.job().state != JobState::Running {
            done = true;
            break;
        }
    }
    assert!(done);
    assert_eq!(rig.ctl.job().state, JobState::Done);
    assert!(rig.ctl.job().steps >= 2);
    let cam = rig.camera();
    assert!((cam.translation.vector - goal.translation.vector).norm() < 0.003);
    assert!(cam.rotation.angle_to(&goal.rotation).to_degrees() < 2.0);
}

#[test]
fn four_dof_servo_corrects_position_and_yaw_only() {
    let mut rig = Rig::new();
    let goal = bottleneck() * pose_from_xyz_rpy_deg([0.0; 3], [6.0, 0.0, 0.0]);
    let start_rot = rig.arm.pose().rotation;
    rig.command(CommandKind::StartServo, 3, 4, Pose::IDENTITY);
    for i in 0..(15.0 / DT) as usize {
        if i % 50 == 0 {
            let est = rig.estimate(3, &goal);
            rig.ctl.handle_estimate(&est, rig.now);
        }
        rig.step();
        if rig.ctl.job().state != JobState::Running {
            break;
        }
    }
    assert_eq!(rig.ctl.job().state, JobState::Done);
    let cam = rig.camera();
    assert!((cam.translation.vector - goal.translation.vector).norm() < 0.003);
    // Tool still straight down: the 6 deg tilt was not followed.
    let z = rig.arm.pose().rotation * nalgebra::Vector3::z();
    assert!((z.z + 1.0).abs() < 1e-6, "{z}");
    let yaw = (start_rot.inverse() * rig.arm.pose().rotation)
        .angle()
        .to_degrees();
    assert!((yaw - 15.0).abs() < 2.0, "yaw {yaw}");
}

/// Servos on estimates that are right but spoiled by `spoil` into ones that must not end
/// the servo: the arm still reaches the goal, the job fails at rest instead of converging.
fn moves_but_never_converges(spoil: fn(&mut AlignmentEstimate), what: &str) {
    let cfg = ControlConfig {
        servo: config::ServoConfig {
            timeout_s: 4.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let mut rig = Rig::with_config(cfg);
    let goal = bottleneck();
    rig.command(CommandKind::StartServo, 11, 4, Pose::IDENTITY);
    for i in 0..(6.0 / DT) as usize {
        if i % 50 == 0 {
            let mut est = rig.estimate(11, &goal);
            spoil(&mut est);
            rig.ctl.handle_estimate(&est, rig.now);
        }
        rig.step();
        if rig.ctl.job().state != JobState::Running {
            break;
        }
    }
    let cam = rig.camera();
    assert!(
        (cam.translation.vector - goal.translation.vector).norm() < 0.003,
        "{what} estimates still servo"
    );
    assert_eq!(
        rig.ctl.job().state,
        JobState::Failed,
        "{what} estimates claimed convergence"
    );
    assert_eq!(rig.arm.twist(), Vector6::zeros());
}

#[test]
fn coarse_estimates_move_the_arm_but_never_converge() {
    // Patch-level matching: its dead zone reads a small residual as zero, so even a
    // perfect-looking coarse estimate must not end the servo.
    moves_but_never_converges(|e| e.stage = 0, "coarse");
}

#[test]
fn unsure_estimates_move_the_arm_but_never_converge() {
    // A refined fit settled in a local minimum on another object looks like this.
    moves_but_never_converges(
        |e| {
            e.stage = 2;
            e.confidence = 0.6;
        },
        "low-confidence",
    );
}

/// Where the arm is (mm from the goal camera) after one estimate of the goal 12 mm and 4°
/// away and 0.4 s of servoing on it (one perception period on this CPU, loaded).
fn after_one_estimate(stage: u32, confidence: f32) -> f64 {
    let mut rig = Rig::new();
    let goal = rig.camera() * pose_from_xyz_rpy_deg([0.01, -0.006, 0.003], [0.0, 0.0, 4.0]);
    rig.command(CommandKind::StartServo, 8, 4, Pose::IDENTITY);
    let mut est = rig.estimate(8, &goal);
    est.stage = stage;
    est.confidence = confidence;
    rig.ctl.handle_estimate(&est, rig.now);
    rig.run_until(0.4, |_| false);
    (rig.camera().translation.vector - goal.translation.vector).norm() * 1e3
}

#[test]
fn a_refined_confident_estimate_is_closed_within_one_perception_period() {
    // Its target is fixed in the world, so the refined law may close it at once and leave
    // the next frame to confirm; coarse and unsure estimates keep the gentle law.
    let refined = after_one_estimate(3, 0.98);
    assert!(refined < 1.0, "refined: {refined:.2} mm left");
    for (stage, confidence) in [(0, 0.98), (2, 0.6)] {
        let gentle = after_one_estimate(stage, confidence);
        assert!(
            gentle > 3.0,
            "stage {stage} confidence {confidence}: {gentle:.2} mm left"
        );
    }
}

/// How a servo ends on one refined estimate of a camera goal 5 mm and 3° away (the end
/// effector's step is 8 mm: the camera sits 6 cm off its axis), and no more.
fn one_estimate_8mm_away(servo: config::ServoConfig) -> (JobState, f64) {
    let mut rig = Rig::with_config(ControlConfig {
        servo,
        ..Default::default()
    });
    let goal = rig.camera() * pose_from_xyz_rpy_deg([0.004, 0.003, 0.0], [0.0, 0.0, 3.0]);
    rig.command(CommandKind::StartServo, 4, 4, Pose::IDENTITY);
    let mut est = rig.estimate(4, &goal);
    est.stage = 3;
    est.confidence = 0.98;
    rig.ctl.handle_estimate(&est, rig.now);
    rig.run_until(1.0, |r| r.ctl.job().state != JobState::Running);
    let left = (rig.camera().translation.vector - goal.translation.vector).norm() * 1e3;
    (rig.ctl.job().state, left)
}

#[test]
fn an_estimate_from_near_its_target_ends_the_servo_once_the_arm_rests_there() {
    let near = config::ServoConfig {
        converge_from_mm: 10.0,
        converge_from_deg: 5.0,
        ..Default::default()
    };
    let (state, left) = one_estimate_8mm_away(near);
    assert_eq!(state, JobState::Done);
    assert!(left < 0.5, "{left:.2} mm left");
    // By default the estimate must ask for less than converge_mm: 8 mm needs another frame.
    let (state, _) = one_estimate_8mm_away(config::ServoConfig::default());
    assert_eq!(state, JobState::Running);
    // Coarse or unsure estimates never end it, however near.
    for (stage, confidence) in [(0, 0.98), (2, 0.6)] {
        let mut rig = Rig::with_config(ControlConfig {
            servo: near,
            ..Default::default()
        });
        let goal = rig.camera() * Isometry3::translation(0.004, 0.0, 0.0);
        rig.command(CommandKind::StartServo, 4, 4, Pose::IDENTITY);
        let mut est = rig.estimate(4, &goal);
        est.stage = stage;
        est.confidence = confidence;
        rig.ctl.handle_estimate(&est, rig.now);
        rig.run_until(1.0, |_| false);
        assert_eq!(rig.ctl.job().state, JobState::Running, "stage {stage}");
    }
}

#[test]
fn a_servo_waits_its_first_estimate_out_without_tripping_the_watchdog() {
    let mut rig = Rig::new();
    let grace_s = config::ServoConfig::default().first_estimate_timeout_ms as f64 * 1e-3;
    rig.command(CommandKind::StartServo, 7, 4, Pose::IDENTITY);
    let tripped = |rig: &Rig| {
        rig.events()
            .iter()
            .any(|e| matches!(e, Event::WatchdogTripped { .. }))
    };
    // Perception is still preparing the goal: no target, the arm at rest, no alarm.
    rig.run_until(grace_s - 0.1, |_| false);
    assert_eq!(rig.ctl.mode(), ControlMode::Servo);
    assert_eq!(rig.arm.twist(), Vector6::zeros());
    assert!(!tripped(&rig), "tripped while the first estimate was due");
    // None came within the grace: that is stale, and said once.
    rig.run_until(0.2, |_| false);
    assert_eq!(rig.ctl.mode(), ControlMode::WatchdogStop);
    assert!(tripped(&rig));
    // Once estimates flow, the usual timeout applies from the first one.
    let est = rig.estimate(7, &bottleneck());
    rig.ctl.handle_estimate(&est, rig.now);
    rig.step();
    assert_eq!(rig.ctl.mode(), ControlMode::Servo);
    rig.run_until(0.6, |_| false);
    assert_eq!(rig.ctl.mode(), ControlMode::WatchdogStop);
}

#[test]
fn servo_holds_on_stale_estimates_and_ignores_other_goals() {
    let mut rig = Rig::new();
    rig.command(CommandKind::StartServo, 5, 6, Pose::IDENTITY);
    let goal = bottleneck();
    let est = rig.estimate(5, &goal);
    rig.ctl.handle_estimate(&est, rig.now);
    rig.run_until(0.2, |_| false);
    assert_eq!(rig.ctl.mode(), ControlMode::Servo);
    assert!(speed(&rig.arm.twist()).0 > 0.01);
    // No more estimates: after 500 ms the arm is held, and brought to zero.
    rig.run_until(1.0, |_| false);
    assert_eq!(rig.ctl.mode(), ControlMode::WatchdogStop);
    assert_eq!(rig.arm.twist(), Vector6::zeros());
    let job = rig.ctl.job();
    assert_eq!(
        (job.kind, job.id, job.state),
        (CommandKind::StartServo, 5, JobState::Running)
    );
    // An estimate for another goal does not revive it.
    let other = rig.estimate(6, &goal);
    rig.ctl.handle_estimate(&other, rig.now);
    rig.step();
    assert_eq!(rig.ctl.mode(), ControlMode::WatchdogStop);
    assert!(
        rig.events()
            .iter()
            .any(|e| matches!(e, Event::EstimateIgnored { .. }))
    );
    let est = rig.estimate(5, &goal);
    rig.ctl.handle_estimate(&est, rig.now);
    rig.step();
    assert_eq!(rig.ctl.mode(), ControlMode::Servo);
}

#[test]
fn servo_fails_at_rest_when_it_cannot_converge() {
    let cfg = ControlConfig {
        servo: config::ServoConfig {
            timeout_s: 1.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let mut rig = Rig::with_config(cfg);
    rig.command(CommandKind::StartServo, 9, 6, Pose::IDENTITY);
    // An estimator that always asks for 5 cm more, so the target runs away.
    let mut finished = false;
    for i in 0..(3.0 / DT) as usize {
        if i % 50 == 0 {
            let goal = rig.camera() * Isometry3::translation(0.05, 0.0, 0.0);
            let est = rig.estimate(9, &goal);
            rig.ctl.handle_estimate(&est, rig.now);
        }
        rig.step();
        finished |= rig.ctl.job().state != JobState::Running;
    }
    assert!(finished);
    assert_eq!(rig.ctl.job().state, JobState::Failed);
    assert_eq!(rig.arm.twist(), Vector6::zeros());
}

/// Saves `n` samples made by `sample(i)` and starts replay job `id` of them on `rig`; the
/// folder holding the file must outlive the replay's loading.
fn start_replay(
    rig: &mut Rig,
    id: u64,
    n: usize,
    sample: impl Fn(usize) -> TrajectorySample,
) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.traj");
    let traj = Trajectory {
        samples: (0..n).map(sample).collect(),
    };
    traj.save(&path).unwrap();
    let mut cmd = SupervisorCommand::new("", CommandKind::StartReplay);
    cmd.arg = id;
    cmd.path = FixedStr::new(path.to_str().unwrap());
    rig.ctl.handle_command(&cmd, rig.now, &mut rig.arm);
    dir
}

#[test]
fn replay_plays_the_recorded_twists_at_their_rate() {
    let mut rig = Rig::new();
    let start = rig.arm.pose();
    // 1 s at 100 Hz: 0.05 m/s along ee x, gripper closing half way through.
    let _dir = start_replay(&mut rig, 11, 100, |i| TrajectorySample {
        t: i as f64 * 0.01,
        twist: [0.05, 0.0, 0.0, 0.0, 0.0, 0.0],
        gripper: if i >= 50 { 1.0 } else { 0.0 },
    });
    // Loading happens on the helper thread (real time); the arm holds meanwhile.
    let t0 = std::time::Instant::now();
    loop {
        rig.step();
        if speed(&rig.arm.twist()).0 > 0.0 || t0.elapsed().as_secs() > 5 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    assert_eq!(rig.ctl.mode(), ControlMode::Replay);
    let moved_from = rig.arm.pose();
    assert!((moved_from.translation.vector - start.translation.vector).norm() < 1e-4);
    let done = rig.run_until(3.0, |r| r.ctl.job().state != JobState::Running);
    assert!(done);
    assert_eq!(rig.ctl.job().state, JobState::Done);
    assert_eq!(rig.ctl.job().steps, 100);
    // 1 s at 0.05 m/s; the ramps at 1 m/s^2 cost and give back about the same.
    let moved = (rig.arm.pose().translation.vector - start.translation.vector).norm();
    assert!((moved - 0.05).abs() < 0.002, "moved {moved}");
    assert!(rig.arm.gripper() > 0.99);
}

#[test]
fn a_replay_ends_in_its_demos_final_gripper_state_even_when_the_loop_skips_the_last_sample() {
    let mut rig = Rig::new();
    // 98 samples 1.3 ms apart, only the last closing the gripper (a demo trimmed right after
    // the operator's gripper command). The 2 ms loop plays t = 126 ms (sample 96) and then
    // t = 128 ms, past the last sample's slot (126.1-127.4 ms).
    let _dir = start_replay(&mut rig, 12, 98, |i| TrajectorySample {
        t: i as f64 * 0.0013,
        twist: [0.0; 6],
        gripper: if i == 97 { 1.0 } else { 0.0 },
    });
    let t0 = std::time::Instant::now();
    while rig.ctl.job().state == JobState::Running && t0.elapsed().as_secs() < 5 {
        rig.step();
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
    assert_eq!(rig.ctl.job().state, JobState::Done);
    assert_eq!(
        rig.ctl.gripper_command(),
        1.0,
        "the demo's last gripper command was lost"
    );
}

#[test]
fn replay_of_a_corrupt_file_fails_without_moving() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.traj");
    std::fs::write(&path, b"DBTRAJ01\xff\xff\xff").unwrap();
    let mut rig = Rig::new();
    let mut cmd = SupervisorCommand::new("control", CommandKind::StartReplay);
    cmd.arg = 2;
    cmd.path = FixedStr::new(path.to_str().unwrap());
    rig.ctl.handle_command(&cmd, rig.now, &mut rig.arm);
    let t0 = std::time::Instant::now();
    while rig.ctl.job().state == JobState::Running && t0.elapsed().as_secs() < 5 {
        rig.step();
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    assert_eq!(rig.ctl.job().state, JobState::Failed);
    assert_eq!(rig.arm.twist(), Vector6::zeros());
}

#[test]
fn halt_drops_the_job_and_shutdown_stops_before_finishing() {
    let mut rig = Rig::new();
    let target = pose_from_xyz_rpy_deg([0.3, 0.0, 0.3], [180.0, 0.0, 0.0]);
    rig.command(CommandKind::GoToPose, 1, 0, Pose::from(target));
    rig.run_until(0.5, |_| false);
    assert!(speed(&rig.arm.twist()).0 > 0.1);
    rig.command(CommandKind::Halt, 0, 0, Pose::IDENTITY);
    assert_eq!(rig.ctl.job().state, JobState::None);
    rig.run_until(0.5, |_| false);
    assert_eq!(rig.arm.twist(), Vector6::zeros());

    rig.command(CommandKind::VelocityMode, 0, 0, Pose::IDENTITY);
    for _ in 0..200 {
        rig.twist([0.2, 0.0, 0.0, 0.0, 0.0, 0.0]);
        rig.step();
    }
    rig.command(CommandKind::Shutdown, 0, 0, Pose::IDENTITY);
    let mut steps = 0;
    while !rig.ctl.finished() {
        rig.twist([0.2, 0.0, 0.0, 0.0, 0.0, 0.0]);
        rig.step();
        steps += 1;
        assert!(steps < 1000, "never came to rest");
    }
    // 0.2 m/s at 1 m/s^2: about 0.2 s of braking, and at rest when it finishes.
    assert!((90..=110).contains(&steps), "{steps} steps");
    assert!(speed(&rig.arm.twist()).0 < 0.002);
}

#[test]
fn reset_arm_teleports_and_zeroes_velocity() {
    let mut rig = Rig::new();
    let pose = pose_from_xyz_rpy_deg([0.1, 0.1, 0.3], [180.0, 0.0, 10.0]);
    rig.command(CommandKind::ResetArm, 0, 0, Pose::from(pose));
    assert!(rig.arm.pose().translation.vector == pose.translation.vector);
    let bad = pose_from_xyz_rpy_deg([2.0, 0.0, 0.3], [180.0, 0.0, 0.0]);
    rig.command(CommandKind::ResetArm, 0, 0, Pose::from(bad));
    assert!(rig.arm.pose().translation.vector == pose.translation.vector);
    assert!(
        rig.events()
            .iter()
            .any(|e| matches!(e, Event::Rejected { .. }))
    );
}

/// How a 4-DOF servo toward `bottleneck()` ended.
struct Ending {
    state: JobState,
    /// The cycle it ended on (its index from the servo's start).
    cycle: usize,
    /// From the servo's start, seconds.
    after_s: f64,
    /// How long the arm had been still (under the controller's settled speeds), seconds.
    still_s: f64,
    /// Commanded on the cycle it ended.
    twist: Vector6<f64>,
    /// Why it failed, if it did.
    reason: Option<&'static str>,
}

/// Servos for up to `seconds`, feeding before cycle `i` the estimate of `bottleneck()` with
/// the `(stage, confidence)` that `feed(i, still_s)` names, if any.
fn servo_fed_by(
    servo: config::ServoConfig,
    seconds: f64,
    feed: impl FnMut(usize, f64) -> Option<(u32, f32)>,
) -> Ending {
    servo_toward(|_| bottleneck(), servo, seconds, feed)
}

/// Why the job failed, from the events since the last look (None: it did not fail); the
/// job's status, which `RobotState` carries, must say the same.
fn failure_reason(rig: &mut Rig) -> Option<&'static str> {
    let failure = rig.events().into_iter().find_map(|e| match e {
        Event::JobFailed { failure, .. } => Some(failure),
        _ => None,
    })?;
    assert_eq!(
        rig.ctl.job().failure,
        failure,
        "the status and the event disagree"
    );
    Some(failure.reason())
}

/// [`servo_fed_by`] with the goal at `goal(s)` `s` seconds into the servo.
fn servo_toward(
    goal: fn(f64) -> Isometry3<f64>,
    servo: config::ServoConfig,
    seconds: f64,
    mut feed: impl FnMut(usize, f64) -> Option<(u32, f32)>,
) -> Ending {
    let mut rig = Rig::with_config(ControlConfig {
        servo,
        ..Default::default()
    });
    rig.command(CommandKind::StartServo, 12, 4, Pose::IDENTITY);
    let start = rig.now;
    let mut still_since = rig.now;
    for cycle in 0..(seconds / DT) as usize {
        if let Some((stage, confidence)) = feed(cycle, (rig.now - still_since) as f64 * 1e-9) {
            let mut est = rig.estimate(12, &goal((rig.now - start) as f64 * 1e-9));
            est.stage = stage;
            est.confidence = confidence;
            rig.ctl.handle_estimate(&est, rig.now);
        }
        let twist = rig.step();
        let (lin, ang) = speed(&rig.arm.twist());
        if lin >= 0.002 || ang >= 0.5f64.to_radians() {
            still_since = rig.now;
        }
        if rig.ctl.job().state != JobState::Running {
            let reason = failure_reason(&mut rig);
            return Ending {
                state: rig.ctl.job().state,
                cycle,
                after_s: (rig.now - start) as f64 * 1e-9,
                still_s: (rig.now - still_since) as f64 * 1e-9,
                twist,
                reason,
            };
        }
    }
    panic!("the servo still runs after {seconds} s");
}

/// At 10 Hz, like perception on a CPU: a dense fit settled on another object of the class.
fn unsure(cycle: usize, _still_s: f64) -> Option<(u32, f32)> {
    cycle.is_multiple_of(50).then_some((2, 0.55))
}

#[test]
fn a_servo_resting_at_an_unsure_target_fails_as_stalled_after_stall_s() {
    let servo = config::ServoConfig {
        // Only the rule under test (unsure_s would end these first).
        unsure_s: 0.0,
        ..Default::default()
    };
    let end = servo_fed_by(servo, 20.0, unsure);
    assert_eq!(end.state, JobState::Failed);
    let reason = end.reason.expect("a JobFailed event");
    assert!(reason.contains("control.servo.stall_s"), "{reason}");
    assert!(
        (end.still_s - servo.stall_s).abs() < 0.1,
        "ended after {:.2} s at rest, stall_s {}",
        end.still_s,
        servo.stall_s
    );
    assert!(end.after_s < servo.timeout_s / 2.0, "{:.1} s", end.after_s);
    assert_eq!(end.twist, Vector6::zeros());
}

#[test]
fn a_confident_estimate_still_ends_the_servo_done() {
    // Steady confident estimates converge long before the arm could stall...
    let end = servo_fed_by(config::ServoConfig::default(), 20.0, |cycle, _| {
        cycle.is_multiple_of(50).then_some((3, 0.98))
    });
    assert_eq!(end.state, JobState::Done, "{:?}", end.reason);
    // ...and one that arrives on the very cycle the stall would end the servo wins over it.
    let servo = config::ServoConfig {
        unsure_s: 0.0,
        ..Default::default()
    };
    let stall = servo_fed_by(servo, 20.0, unsure);
    assert!(stall.reason.unwrap().contains("stall_s"));
    let end = servo_fed_by(servo, 20.0, |cycle, still_s| {
        if cycle == stall.cycle {
            Some((3, 0.98))
        } else {
            unsure(cycle, still_s)
        }
    });
    assert_eq!(end.state, JobState::Done, "{:?}", end.reason);
    assert_eq!(end.cycle, stall.cycle);
}

#[test]
fn stall_s_zero_waits_for_timeout_s() {
    let servo = config::ServoConfig {
        stall_s: 0.0,
        timeout_s: 10.0,
        // Only the rule under test (unsure_s would end these first).
        unsure_s: 0.0,
        ..Default::default()
    };
    let end = servo_fed_by(servo, 20.0, unsure);
    assert_eq!(end.state, JobState::Failed);
    let reason = end.reason.expect("a JobFailed event");
    assert!(reason.contains("control.servo.timeout_s"), "{reason}");
    assert!(end.after_s >= servo.timeout_s, "{:.2} s", end.after_s);
    // It rested longer than the default stall_s would have allowed.
    assert!(end.still_s > config::ServoConfig::default().stall_s);
    assert_eq!(end.twist, Vector6::zeros());
}

#[test]
fn a_gap_in_the_estimates_is_not_a_stall() {
    // Perception restarting while the arm rests at the target: the stall count starts over
    // once estimates flow again.
    let servo = config::ServoConfig {
        stall_s: 2.0,
        // Only the rule under test (unsure_s would end these first).
        unsure_s: 0.0,
        ..Default::default()
    };
    let mut gap: Option<(usize, usize)> = None;
    let end = servo_fed_by(servo, 30.0, |cycle, still_s| {
        // 1 s at rest, then 5 s without estimates.
        if gap.is_none() && still_s >= 1.0 {
            gap = Some((cycle, cycle + (5.0 / DT) as usize));
        }
        match gap {
            Some((from, to)) if (from..to).contains(&cycle) => None,
            Some((_, to)) if cycle >= to => (cycle - to).is_multiple_of(50).then_some((2, 0.55)),
            _ => unsure(cycle, still_s),
        }
    });
    let (_, resumed) = gap.expect("the arm came to rest");
    let after_resume_s = (end.cycle - resumed) as f64 * DT;
    assert_eq!(end.state, JobState::Failed);
    assert!(end.reason.unwrap().contains("stall_s"));
    assert!(
        (servo.stall_s..servo.stall_s + 0.1).contains(&after_resume_s),
        "stalled {after_resume_s:.2} s after estimates resumed"
    );
}

#[test]
fn a_target_creeping_away_is_not_a_stall() {
    // Estimates drifting 1 mm/s: the arm follows slower than it counts as moving, but each
    // time the target has crept converge_mm from where the arm came to rest the count
    // starts over, so only timeout_s ends the servo.
    let servo = config::ServoConfig {
        stall_s: 4.0,
        timeout_s: 12.0,
        // Only the rule under test (unsure_s would end these first).
        unsure_s: 0.0,
        ..Default::default()
    };
    let creeping = |s: f64| Isometry3::translation(0.001 * s, 0.0, 0.0) * bottleneck();
    let end = servo_toward(creeping, servo, 20.0, unsure);
    assert_eq!(end.state, JobState::Failed);
    let reason = end.reason.expect("a JobFailed event");
    assert!(reason.contains("control.servo.timeout_s"), "{reason}");
    // The arm did count as still for longer than stall_s: only the target check saved it.
    assert!(end.still_s > servo.stall_s, "still {:.1} s", end.still_s);
}

/// Alternates the goal 4 cm apart every second: the arm never rests on one target.
fn hunting(s: f64) -> Isometry3<f64> {
    let dx = if (s as u64).is_multiple_of(2) {
        0.0
    } else {
        0.04
    };
    Isometry3::translation(dx, 0.0, 0.0) * bottleneck()
}

#[test]
fn unsure_estimates_that_never_settle_fail_after_unsure_s() {
    let servo = config::ServoConfig {
        timeout_s: 25.0,
        ..Default::default()
    };
    let end = servo_toward(hunting, servo, 30.0, unsure);
    assert_eq!(end.state, JobState::Failed);
    let reason = end.reason.expect("a JobFailed event");
    assert!(reason.contains("control.servo.unsure_s"), "{reason}");
    // Counted from the first refined estimate, which arrives on the first cycle.
    assert!(
        (end.after_s - servo.unsure_s).abs() < 0.05,
        "ended after {:.2} s",
        end.after_s
    );
}

#[test]
fn a_confident_estimate_restarts_the_unsure_count_and_coarse_ones_do_not_start_it() {
    let servo = config::ServoConfig {
        timeout_s: 25.0,
        ..Default::default()
    };
    // Confident once, 3 s in (too far from the target to converge on: it moves the arm).
    let end = servo_toward(hunting, servo, 30.0, |cycle, still_s| {
        if cycle == (3.0 / DT) as usize {
            Some((2, 0.95))
        } else {
            unsure(cycle, still_s)
        }
    });
    assert!(end.reason.unwrap().contains("unsure_s"));
    // The count starts again with the next unsure estimate, 0.1 s after the confident one.
    assert!(
        (end.after_s - 3.1 - servo.unsure_s).abs() < 0.05,
        "ended after {:.2} s",
        end.after_s
    );
    // Coarse estimates only: the count never starts, the timeout ends it.
    let end = servo_toward(hunting, servo, 30.0, |cycle, _| {
        cycle.is_multiple_of(50).then_some((0, 0.55))
    });
    assert!(end.reason.unwrap().contains("timeout_s"));
}

#[test]
fn a_gap_in_the_estimates_restarts_the_unsure_count() {
    // Perception restarting mid-servo: 1 s of unsure estimates, 3 s of none (stale after
    // estimate_timeout_ms), then unsure ones again. The count starts over when they resume.
    let servo = config::ServoConfig {
        timeout_s: 25.0,
        unsure_s: 2.0,
        ..Default::default()
    };
    let (gap_from, gap_to) = ((1.0 / DT) as usize, (4.0 / DT) as usize);
    let end = servo_toward(hunting, servo, 30.0, |cycle, still_s| {
        (!(gap_from..gap_to).contains(&cycle))
            .then(|| unsure(cycle, still_s))
            .flatten()
    });
    assert!(end.reason.unwrap().contains("unsure_s"));
    assert!(
        (end.after_s - 4.0 - servo.unsure_s).abs() < 0.05,
        "ended after {:.2} s",
        end.after_s
    );
}

/// Feeds the bottleneck estimate at 10 Hz, invalid (too few matches) unless `valid(cycle)`.
fn servo_fed_invalid(
    servo: config::ServoConfig,
    goal: u64,
    valid: impl Fn(usize) -> bool,
) -> (JobState, f64, Option<&'static str>) {
    let estimate = |rig: &mut Rig, cycle| {
        let mut est = rig.estimate(goal, &bottleneck());
        est.stage = 0;
        est.confidence = 0.3;
        if !valid(cycle) {
            est.status = EstimateStatus::TooFewMatches;
        }
        est
    };
    servo_fed_at_10_hz(servo, estimate, |_| {})
}

/// A 4-DOF servo for goal 12 fed `estimate(rig, cycle)` at 10 Hz, `watch`ing every cycle, for
/// up to 30 s: how it ended, after how long, and why.
fn servo_fed_at_10_hz(
    servo: config::ServoConfig,
    estimate: impl Fn(&mut Rig, usize) -> AlignmentEstimate,
    mut watch: impl FnMut(&Rig),
) -> (JobState, f64, Option<&'static str>) {
    let mut rig = Rig::with_config(ControlConfig {
        servo,
        ..Default::default()
    });
    rig.command(CommandKind::StartServo, 12, 4, Pose::IDENTITY);
    let start = rig.now;
    for cycle in 0..(30.0 / DT) as usize {
        if cycle.is_multiple_of(50) {
            let est = estimate(&mut rig, cycle);
            rig.ctl.handle_estimate(&est, rig.now);
        }
        rig.step();
        watch(&rig);
        if rig.ctl.job().state != JobState::Running {
            let reason = failure_reason(&mut rig);
            return (rig.ctl.job().state, (rig.now - start) as f64 * 1e-9, reason);
        }
    }
    (JobState::Running, 30.0, None)
}

#[test]
fn only_invalid_estimates_for_blind_s_fail_the_servo_and_a_valid_one_restarts_the_count() {
    let servo = config::ServoConfig {
        timeout_s: 25.0,
        stall_s: 0.0,
        ..Default::default()
    };
    let (state, after_s, reason) = servo_fed_invalid(servo, 12, |_| false);
    assert_eq!(state, JobState::Failed);
    assert!(reason.unwrap().contains("control.servo.blind_s"));
    assert!((after_s - servo.blind_s).abs() < 0.05, "{after_s:.2} s");
    // One valid estimate 3 s in: blind only blind_s after the next invalid one.
    let at = (3.0 / DT) as usize;
    let (_, after_s, reason) = servo_fed_invalid(servo, 12, |cycle| cycle == at);
    assert!(reason.unwrap().contains("blind_s"));
    assert!(
        (after_s - 3.1 - servo.blind_s).abs() < 0.05,
        "{after_s:.2} s"
    );
    // Invalid estimates for another goal say nothing about this one's view.
    let (_, _, reason) = servo_fed_invalid(servo, 99, |_| false);
    assert!(reason.unwrap().contains("timeout_s"));
}

/// Valid estimates that all ask for more than `max_correction_m` are ignored (the arm stays
/// at rest) and end the servo after `blind_s` as out of reach, instead of at `timeout_s`;
/// one within reach restarts the count.
#[test]
fn only_out_of_reach_estimates_for_blind_s_fail_the_servo() {
    let servo = config::ServoConfig {
        timeout_s: 25.0,
        stall_s: 0.0,
        ..Default::default()
    };
    let far = pose_from_xyz_rpy_deg([0.45, 0.1, 0.33], [180.0, 0.0, 0.0]);
    let feed = |near_at: Option<usize>| {
        move |rig: &mut Rig, cycle| {
            let goal = if Some(cycle) == near_at {
                bottleneck()
            } else {
                far
            };
            rig.estimate(12, &goal)
        }
    };
    let home = Rig::new().arm.pose();
    let still = |rig: &Rig| {
        let moved = (rig.arm.pose().translation.vector - home.translation.vector).norm();
        assert!(
            moved < 1e-6,
            "the arm moved {moved} m on an ignored estimate"
        );
    };
    let (state, after_s, reason) = servo_fed_at_10_hz(servo, feed(None), still);
    assert_eq!(state, JobState::Failed);
    let reason = reason.expect("a JobFailed event");
    assert!(
        reason.contains("out of reach") && reason.contains("max_correction_m"),
        "{reason}"
    );
    assert!((after_s - servo.blind_s).abs() < 0.05, "{after_s:.2} s");
    let at = (3.0 / DT) as usize;
    let (_, after_s, reason) = servo_fed_at_10_hz(servo, feed(Some(at)), |_| {});
    assert!(reason.unwrap().contains("out of reach"));
    assert!(
        (after_s - 3.1 - servo.blind_s).abs() < 0.05,
        "{after_s:.2} s"
    );
}

/// Estimates that all put the target outside the workspace box (the object beyond the arm's
/// reach) end the servo after `blind_s`, naming the box, instead of holding the arm clamped
/// at the box's face until `timeout_s`.
#[test]
fn estimates_beyond_the_workspace_for_blind_s_fail_the_servo() {
    let servo = config::ServoConfig {
        timeout_s: 25.0,
        stall_s: 0.0,
        // Only the rule under test: the goal is within one correction.
        max_correction_m: 1.0,
        ..Default::default()
    };
    // The camera 15 cm beyond the box's -y face (-0.35 m), the tool 6 cm from it at most.
    let beyond = pose_from_xyz_rpy_deg([0.05, -0.50, 0.37], [180.0, 0.0, 0.0]);
    let (state, after_s, reason) =
        servo_fed_at_10_hz(servo, |rig, _| rig.estimate(12, &beyond), |_| {});
    assert_eq!(state, JobState::Failed);
    let reason = reason.expect("a JobFailed event");
    assert!(reason.contains("outside the workspace"), "{reason}");
    assert!((after_s - servo.blind_s).abs() < 0.05, "{after_s:.2} s");
}

/// `settle_estimates` on: refined, unsure estimates asking for almost no motion end the
/// servo `Settled` at the third in a row, the arm at rest, before `stall_s` would fail it.
#[test]
fn refined_unsure_estimates_that_agree_settle_the_servo() {
    let servo = config::ServoConfig {
        settle_estimates: 3,
        // Only the rule under test: these refined estimates come from the first cycle, far
        // from the target, so unsure_s would end the servo before the arm even got there.
        unsure_s: 0.0,
        ..Default::default()
    };
    let end = servo_fed_by(servo, 20.0, unsure);
    assert_eq!(end.state, JobState::Settled, "{:?}", end.reason);
    assert_eq!(end.reason, None);
    assert!(end.still_s < servo.stall_s, "at rest {:.2} s", end.still_s);
    assert_eq!(end.twist, Vector6::zeros());
    // Off (the default), the same servo fails as stalled.
    let off = servo_fed_by(
        config::ServoConfig {
            unsure_s: 0.0,
            ..Default::default()
        },
        20.0,
        unsure,
    );
    assert_eq!(off.state, JobState::Failed);
    assert!(off.cycle > end.cycle);
}

/// Coarse estimates (stage 0, patch matching's dead zone) never settle a servo, nor does a
/// target that keeps moving; a coarse estimate in a run starts the count over.
#[test]
fn only_refined_estimates_in_a_row_settle_a_servo() {
    let servo = config::ServoConfig {
        settle_estimates: 3,
        unsure_s: 0.0,
        ..Default::default()
    };
    let coarse = servo_fed_by(servo, 20.0, |cycle, _| {
        cycle.is_multiple_of(50).then_some((0, 0.55))
    });
    assert_eq!(coarse.state, JobState::Failed);
    assert!(coarse.reason.unwrap().contains("stall_s"));
    let hunt = servo_toward(hunting, servo, 30.0, unsure);
    assert_ne!(hunt.state, JobState::Settled);
    let settled = servo_fed_by(servo, 20.0, unsure);
    // A coarse estimate in place of the run's last: three more refined ones after it.
    let last_of_run = settled.cycle / 50 * 50;
    let end = servo_fed_by(servo, 20.0, |cycle, still_s| {
        if cycle == last_of_run {
            return Some((0, 0.55));
        }
        unsure(cycle, still_s)
    });
    assert_eq!(end.state, JobState::Settled);
    assert!(
        end.cycle >= last_of_run + 3 * 50,
        "{} vs {last_of_run}",
        end.cycle
    );
}
