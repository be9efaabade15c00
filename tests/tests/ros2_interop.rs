//! The pipeline on ROS 2 against an independent implementation of its wire: an arm with a
//! wrist camera written against Eclipse Cyclone DDS in Python
//! (`control_proc/tests/cyclone/arm_peer.py --camera`) takes control_proc's twists and
//! publishes the tool pose and RealSense-style colour, depth and camera info, its images
//! stamped 50 ms late with the pose the arm had then. camera_proc (source `ros2`) must turn
//! them into frames with the peer's pixels, depth and intrinsics, each labelled with the
//! pose the arm had at the image's stamp (from the poses control read), not the newest one.
//! Inside a private network namespace holding only `lo`; the Python environment is fetched
//! into the cache on first use.

#[path = "../../control_proc/tests/cyclone/mod.rs"]
mod cyclone;

use serde_json::Value;
use shm_types::topics::{Commands, Frames, TwistCommands};
use shm_types::{CommandKind, SupervisorCommand, TwistCommand};
use std::collections::HashMap;
use std::time::{Duration, Instant};
use tests::{Proc, TestEnv};

const JOG: [f64; 6] = [0.05, 0.0, 0.0, 0.0, 0.0, 0.0];

/// Byte `i` of the peer's colour image (past its two numbering bytes).
fn peer_byte(i: usize) -> u8 {
    ((i * 7) % 251) as u8
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn a_cyclone_dds_arm_and_camera_feed_frames_labelled_with_the_pose_at_their_stamp() {
    // Fetched first: the private namespace has no way out to PyPI.
    let python = cyclone::ensure_python();
    if ros2_io::netns::isolate(
        "a_cyclone_dds_arm_and_camera_feed_frames_labelled_with_the_pose_at_their_stamp",
    ) {
        return;
    }
    let env = TestEnv::new("cycam");
    let config = env
        .config(|t| {
            let control = t["control"].as_table_mut().unwrap();
            control.insert("backend".into(), "ros2".into());
            control.insert("sched_fifo_priority".into(), 0.into());
            control.insert("lock_memory".into(), false.into());
            let mut ros2 = toml::Table::new();
            ros2.insert("gripper_state_topic".into(), "".into());
            control.insert("ros2".into(), ros2.into());
            let camera = t["camera"].as_table_mut().unwrap();
            camera.insert("source".into(), "ros2".into());
            let mut ros2 = toml::Table::new();
            ros2.insert("sim_object_topic".into(), "".into());
            camera.insert("ros2".into(), ros2.into());
        })
        .unwrap();
    let camera_args = ["0.0", "0.0", "0.43", "--camera"].map(String::from);
    let (mut peer, lines) = cyclone::spawn_arm_peer(&python, &camera_args);
    let args = ["--config", config.to_str().unwrap()];
    let _control = Proc::spawn(
        env.command("control_proc")
            .args(args)
            .args(["--name", "control"]),
    )
    .unwrap();
    let _camera = Proc::spawn(
        env.command("camera_proc")
            .args(args)
            .args(["--name", "camera"]),
    )
    .unwrap();
    let bus = env.bus("tester").unwrap();
    let frames = bus.subscriber::<Frames>().unwrap();
    let commands = bus.publisher::<Commands>().unwrap();
    let jog = bus.publisher::<TwistCommands>().unwrap();

    // Frames come: the peer's images through camera_proc, labelled from control's poses.
    let t0 = Instant::now();
    while frames.receive().unwrap().is_none() {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no frame from the Cyclone camera in 30 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    commands
        .send_copy(SupervisorCommand::new("control", CommandKind::VelocityMode))
        .unwrap();
    // (image number, labelled x, depth, fx) of the frames seen while moving.
    let mut seen = Vec::new();
    let t0 = Instant::now();
    let mut seq = 0;
    while t0.elapsed() < Duration::from_millis(2000) {
        seq += 1;
        jog.send_copy(TwistCommand::now(seq, JOG, 0.0)).unwrap();
        while let Some(s) = frames.receive().unwrap() {
            let f = s.payload();
            let number = u16::from(f.rgb[0]) | (u16::from(f.rgb[1]) << 8);
            assert_eq!((f.width, f.height), (64, 48));
            assert_eq!(f.rgb[100], peer_byte(100), "the peer's pixels");
            seen.push((
                number,
                f.world_from_ee.translation[0],
                f.depth[100],
                f.intrinsics.fx,
            ));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(peer.stdin.take());
    let _ = peer.wait();
    let images: HashMap<u64, (f64, f64)> = lines
        .join()
        .unwrap()
        .iter()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|v| v.get("image").is_some())
        .map(|v| {
            let x = |k: &str| v[k][0].as_f64().unwrap();
            (v["image"].as_u64().unwrap(), (x("position"), x("newest")))
        })
        .collect();
    // Frames of the arm in motion (after the jog's first 0.5 s).
    let moving: Vec<_> = seen
        .iter()
        .filter(|(n, x, ..)| {
            images.get(&u64::from(*n)).is_some_and(|(at, _)| *at > 0.02) && x.is_finite()
        })
        .collect();
    assert!(
        moving.len() >= 10,
        "{} frames of the moving arm of {}",
        moving.len(),
        seen.len()
    );
    for (_, _, depth, fx) in &moving {
        assert_eq!(*depth, 400, "depth in mm, the peer's 400");
        assert_eq!(*fx, 60.0, "the peer's CameraInfo");
    }
    let label_error = median(
        moving
            .iter()
            .map(|(n, x, ..)| (x - images[&u64::from(*n)].0).abs() * 1e3)
            .collect(),
    );
    let newest_gap = median(
        moving
            .iter()
            .map(|(n, ..)| {
                let (at, newest) = images[&u64::from(*n)];
                (newest - at).abs() * 1e3
            })
            .collect(),
    );
    println!(
        "{} frames of the moving arm from the Cyclone DDS camera: labelled {label_error:.3} mm \
         from the pose at their stamp (median), while the arm was {newest_gap:.2} mm further on \
         when they were sent",
        moving.len()
    );
    assert!(newest_gap > 1.5, "{newest_gap} mm: the lag shows");
    assert!(label_error < 0.2, "{label_error} mm");
}
