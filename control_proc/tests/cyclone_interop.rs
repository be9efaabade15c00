//! Interop with an independent implementation of ROS 2's wire: control_proc's `ros2`
//! backend drives an arm written against Eclipse Cyclone DDS in Python
//! (`cyclone/arm_peer.py`), which spells ROS 2's names and types itself. The peer checks
//! nothing on its own: it reports every twist it decoded, and the test checks their values,
//! frame and stamps; control's robot states show it read the peer's poses. Inside a private
//! network namespace holding only `lo`; the Python environment is fetched into the cache on
//! first use.

mod common;
mod cyclone;

use serde_json::Value;
use shm_types::topics::{Commands, RobotStates, TwistCommands};
use shm_types::{Bus, CommandKind, ControlMode, RobotState, SupervisorCommand, TwistCommand};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The peer's tool starts here (metres, base frame), pointing down.
const START: [f64; 3] = [0.05, -0.02, 0.40];
const JOG: [f64; 6] = [0.03, 0.0, 0.0, 0.0, 0.0, 0.0];

#[test]
fn an_independent_cyclone_dds_arm_is_driven_and_its_poses_are_read() {
    // Fetched first: the private namespace has no way out to PyPI.
    let python = cyclone::ensure_python();
    if ros2_io::netns::isolate("an_independent_cyclone_dds_arm_is_driven_and_its_poses_are_read") {
        return;
    }
    let (mut peer, lines) = cyclone::spawn_arm_peer(&python, &START.map(|v| v.to_string()));
    let control = common::ControlProcess::start(
        "cyclone",
        "backend = \"ros2\"\n\n[control.ros2]\ngripper_state_topic = \"\"\n",
    );
    let bus = Bus::with_namespace("tester", &control.namespace, true).unwrap();
    let states = bus.subscriber::<RobotStates>().unwrap();
    let commands = bus.publisher::<Commands>().unwrap();
    let jog = bus.publisher::<TwistCommands>().unwrap();
    let newest = |states: &iceoryx2::port::subscriber::Subscriber<_, RobotState, ()>| {
        let mut last = None;
        while let Ok(Some(s)) = states.receive() {
            last = Some(*s.payload());
        }
        last
    };

    // The peer's pose, read through Cyclone's CDR.
    let t0 = Instant::now();
    let first = loop {
        if let Some(s) = newest(&states) {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no pose from the Cyclone peer in 30 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    let p = first.world_from_ee.translation;
    assert!(
        (0..3).all(|i| (p[i] - START[i]).abs() < 1e-9),
        "pose {p:?}, peer at {START:?}"
    );
    assert_eq!(first.world_from_ee.rotation_xyzw, [1.0, 0.0, 0.0, 0.0]);

    // Jog 1.5 s, then let the velocity watchdog stop it.
    commands
        .send_copy(SupervisorCommand::new("control", CommandKind::VelocityMode))
        .unwrap();
    let jog_started = SystemTime::now().duration_since(UNIX_EPOCH).unwrap();
    let t0 = Instant::now();
    let mut seq = 0;
    while t0.elapsed() < Duration::from_millis(1500) {
        seq += 1;
        jog.send_copy(TwistCommand::now(seq, JOG, 0.0)).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(500));
    let last = newest(&states).expect("robot states while jogging");
    drop(peer.stdin.take());
    let _ = peer.wait();
    let lines = lines.join().unwrap();

    // What the peer decoded.
    let twists: Vec<Value> = lines
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(
        twists.len() > 500,
        "{} twists reached the peer",
        twists.len()
    );
    let values = |t: &Value| -> Vec<f64> {
        t["twist"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    for t in &twists {
        assert_eq!(t["frame"], "tool0", "{t}");
        // Stamped by control's clock (ROS time), within the run.
        let stamp = t["stamp_ns"].as_u64().unwrap();
        let received = t["received_ns"].as_u64().unwrap();
        assert!(stamp <= received && received - stamp < 1_000_000_000, "{t}");
    }
    let at_jog = twists
        .iter()
        .filter(|t| values(t) == JOG)
        .filter(|t| t["stamp_ns"].as_u64().unwrap() as u128 > jog_started.as_nanos())
        .count();
    // 500 Hz for about 1.4 s at the jog's speed (after the ramp at the arm's acceleration).
    println!(
        "the Cyclone DDS peer decoded {} twists, {at_jog} exactly the jog's",
        twists.len()
    );
    assert!(at_jog > 400, "{at_jog} twists exactly the jog's");
    let astray: Vec<_> = twists
        .iter()
        .filter(|t| {
            let v = values(t);
            !(v[0] >= 0.0 && v[0] <= JOG[0] && v[1..].iter().all(|x| *x == 0.0))
        })
        .collect();
    assert!(
        astray.is_empty(),
        "every twist on the way: along x only, up to the jog: {astray:?}"
    );
    assert!(
        values(twists.last().unwrap()).iter().all(|v| *v == 0.0),
        "the watchdog's zero twist reached the peer"
    );
    // The peer integrated the twists and control read the pose it moved to.
    let moved = last.world_from_ee.translation[0] - START[0];
    assert!(
        (0.035..0.05).contains(&moved),
        "the peer's tool moved {moved} m along x (0.03 m/s for 1.5 s)"
    );
    assert_eq!(last.mode, ControlMode::WatchdogStop);
}
