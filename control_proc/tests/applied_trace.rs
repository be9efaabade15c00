//! The control_proc binary hands profiling its half of an estimate's journey: an alignment
//! estimate published into the running loop comes back in `RobotState::applied`, stamped
//! `ControlReceived` on receipt and `Commanded` when the first command from it reached the
//! robot, in order after perception's `ResultPublished`; all zero when no estimate is in use.

use shm_types::topics::{Alignments, Commands, RobotStates};
use shm_types::{
    AlignmentEstimate, Bus, CommandKind, ControlMode, EstimateStatus, Pose, RobotState, Stage,
    SupervisorCommand, Trace,
};
use std::time::{Duration, Instant};

mod common;

/// The first state within `timeout` that passes `want`, draining the subscriber.
fn wait_for(
    states: &iceoryx2::port::subscriber::Subscriber<shm_types::bus::Ipc, RobotState, ()>,
    timeout: Duration,
    want: impl Fn(&RobotState) -> bool,
) -> Option<RobotState> {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        while let Ok(Some(s)) = states.receive() {
            if want(s.payload()) {
                return Some(*s.payload());
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    None
}

/// A valid estimate for goal 7 asking for a 5 mm camera move, as perception would publish it.
fn estimate(seq: u64, state: &RobotState) -> AlignmentEstimate {
    let mut trace = Trace::new(seq);
    trace.stamp(Stage::Captured);
    trace.stamp(Stage::Received);
    trace.stamp(Stage::Processed);
    trace.stamp(Stage::ResultPublished);
    let camera = state.world_from_ee.to_isometry() * state.ee_from_camera.to_isometry();
    AlignmentEstimate {
        trace,
        goal_id: 7,
        status: EstimateStatus::Valid,
        camera_delta: Pose::from(nalgebra::Isometry3::translation(0.005, 0.0, 0.0)),
        world_from_camera: Pose::from(camera),
        residual_m: 0.001,
        confidence: 1.0,
        stage: 1,
        ..Default::default()
    }
}

fn check_order(applied: &Trace, state: &RobotState) {
    let published = applied.at(Stage::ResultPublished).unwrap();
    let received = applied.at(Stage::ControlReceived).unwrap();
    let commanded = applied.at(Stage::Commanded).unwrap();
    let state_published = state.trace.at(Stage::Published).unwrap();
    assert!(
        published <= received && received <= commanded && commanded <= state_published,
        "{applied:?} in state {:?}",
        state.trace
    );
}

#[test]
fn estimates_come_back_in_robot_states_with_control_stamps() {
    let mut control = common::ControlProcess::start("applied", "");
    let bus = Bus::with_namespace("tester", &control.namespace, true).unwrap();
    let states = bus.subscriber::<RobotStates>().unwrap();
    let commands = bus.publisher::<Commands>().unwrap();
    let alignments = bus.publisher::<Alignments>().unwrap();

    let first = wait_for(&states, Duration::from_secs(20), |_| true).expect("no robot state");
    assert_eq!(first.applied, Trace::default(), "no estimate yet");

    let mut servo = SupervisorCommand::new("control", CommandKind::StartServo);
    servo.arg = 7;
    servo.mode = 4;
    commands.send_copy(servo).unwrap();
    let servoing = wait_for(&states, Duration::from_secs(5), |s| {
        s.mode == ControlMode::Servo && s.job_id == 7
    })
    .expect("never servoing");
    assert_eq!(
        servoing.applied,
        Trace::default(),
        "servoing, no estimate yet"
    );

    let mut last_commanded = 0;
    for seq in [1, 2] {
        let latest = wait_for(&states, Duration::from_secs(1), |_| true).unwrap();
        let sent = estimate(seq, &latest);
        alignments.send_copy(sent).unwrap();
        let got = wait_for(&states, Duration::from_secs(2), |s| s.applied.seq == seq)
            .unwrap_or_else(|| panic!("estimate {seq} never came back"));
        assert_eq!(got.mode, ControlMode::Servo);
        check_order(&got.applied, &got);
        let commanded = got.applied.at(Stage::Commanded).unwrap();
        assert!(commanded > last_commanded);
        last_commanded = commanded;
        // Repeated unchanged in the following states (Commanded stamped once).
        let later = wait_for(&states, Duration::from_millis(200), |s| {
            s.trace.seq > got.trace.seq + 5
        })
        .unwrap();
        assert_eq!(later.applied, got.applied);
        // Perception's stamps travel through untouched.
        for stage in [
            Stage::Captured,
            Stage::Received,
            Stage::Processed,
            Stage::ResultPublished,
        ] {
            assert_eq!(got.applied.at(stage), sent.trace.at(stage), "{stage:?}");
        }
    }

    // Halted: no estimate in use, all zero again.
    commands
        .send_copy(SupervisorCommand::new("control", CommandKind::Halt))
        .unwrap();
    let halted = wait_for(&states, Duration::from_secs(2), |s| {
        s.mode == ControlMode::Idle
    })
    .expect("never idle after Halt");
    assert_eq!(halted.applied, Trace::default());

    assert!(control.terminate().success());
    drop((states, commands, alignments, bus));
    shm_types::bus::remove_namespace_files(&control.namespace);
}
