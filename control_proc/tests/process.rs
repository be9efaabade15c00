//! The control_proc binary as a process: it publishes robot states and heartbeats, follows
//! twist commands, stops the arm when they go stale, and on SIGTERM brings the arm to rest
//! before exiting cleanly.

use shm_types::topics::{Commands, Heartbeats, RobotStates, TwistCommands};
use shm_types::{
    Bus, CommandKind, ControlMode, ProcessState, RobotState, Stage, SupervisorCommand, TwistCommand,
};
use std::time::{Duration, Instant};

mod common;

fn speed(s: &RobotState) -> f64 {
    s.ee_twist[..3].iter().map(|v| v * v).sum::<f64>().sqrt()
}

#[test]
fn follows_twists_stops_on_stale_input_and_exits_at_rest_on_sigterm() {
    let mut control = common::ControlProcess::start("proc", "watchdog_ms = 100\n");

    let bus = Bus::with_namespace("tester", &control.namespace, true).unwrap();
    let states = bus.subscriber::<RobotStates>().unwrap();
    let heartbeats = bus.subscriber::<Heartbeats>().unwrap();
    let commands = bus.publisher::<Commands>().unwrap();
    let twists = bus.publisher::<TwistCommands>().unwrap();

    let newest = |timeout: Duration| -> Option<RobotState> {
        let t0 = Instant::now();
        let mut last = None;
        while t0.elapsed() < timeout {
            while let Ok(Some(s)) = states.receive() {
                last = Some(*s.payload());
            }
            if last.is_some() {
                return last;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        last
    };
    let first = newest(Duration::from_secs(20)).expect("no robot state within 20 s");
    assert!(first.trace.seq > 0 && first.trace.at(Stage::Published).is_some());
    assert_eq!(first.mode, ControlMode::Idle);
    // ee_from_camera from the scene travels in the state.
    assert!((first.ee_from_camera.translation[1] - 0.06).abs() < 1e-12);

    commands
        .send_copy(SupervisorCommand::new("control", CommandKind::VelocityMode))
        .unwrap();
    let t0 = Instant::now();
    let mut seq = 0;
    let mut moving = None;
    while t0.elapsed() < Duration::from_secs(3) {
        seq += 1;
        twists
            .send_copy(TwistCommand::now(seq, [0.05, 0.0, 0.0, 0.0, 0.0, 0.0], 0.0))
            .unwrap();
        std::thread::sleep(Duration::from_millis(10));
        if let Some(s) = newest(Duration::from_millis(1))
            && s.mode == ControlMode::Velocity
            && (speed(&s) - 0.05).abs() < 1e-6
        {
            moving = Some(s);
            if t0.elapsed() > Duration::from_millis(500) {
                break;
            }
        }
    }
    let moving = moving.expect("never reached the commanded speed");
    assert!(moving.world_from_ee.translation[0] > first.world_from_ee.translation[0]);

    // Stop sending: the watchdog stops the arm.
    std::thread::sleep(Duration::from_millis(400));
    let held = newest(Duration::from_secs(1)).unwrap();
    assert_eq!(held.mode, ControlMode::WatchdogStop);
    assert_eq!(speed(&held), 0.0);

    let mut hb = None;
    while let Ok(Some(h)) = heartbeats.receive() {
        hb = Some(*h.payload());
    }
    let hb = hb.expect("no heartbeat");
    assert_eq!(hb.process.as_str(), "control");
    assert_eq!(hb.pid, control.child.id());
    assert!(hb.timing.cycles > 100 && hb.timing.period_ns == 2_000_000);
    assert!(
        hb.rate_hz > 300.0 && hb.rate_hz < 700.0,
        "rate {}",
        hb.rate_hz
    );

    // Moving again, then SIGTERM: it exits 0, the last state at rest.
    for i in 0..50 {
        twists
            .send_copy(TwistCommand::now(
                seq + i,
                [0.0, 0.05, 0.0, 0.0, 0.0, 0.0],
                0.0,
            ))
            .unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let status = control.terminate();
    assert!(status.success(), "{status}");
    let mut last = None;
    while let Ok(Some(s)) = states.receive() {
        last = Some(*s.payload());
    }
    let last = last.expect("no state after SIGTERM");
    assert!(
        speed(&last) < 0.002,
        "exited while moving at {}",
        speed(&last)
    );
    let mut stopping = false;
    while let Ok(Some(h)) = heartbeats.receive() {
        stopping |= h.state == ProcessState::Stopping;
    }
    assert!(stopping, "no Stopping heartbeat");
    drop((states, heartbeats, commands, twists, bus));
    shm_types::bus::remove_namespace_files(&control.namespace);
}
