//! Real DDS between two real processes: this test binary runs a second copy of itself as
//! the peer (`DINOBOT_WIRE_PEER` says which part it plays), inside one private network
//! namespace holding only `lo` (`ros2_io::netns`).

use ros2_io::msg::{
    builtin_interfaces::Time,
    geometry_msgs::{Pose, PoseStamped, Twist, TwistStamped},
    sensor_msgs::Image,
    std_msgs::Header,
};
use ros2_io::{Qos, Wire, WireConfig, topics};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const PEER: &str = "DINOBOT_WIRE_PEER";

fn image(seq: u32, width: u32, height: u32) -> Image {
    Image {
        header: Header::new(
            Time {
                sec: 1,
                nanosec: seq,
            },
            topics::CAMERA_FRAME,
        ),
        height,
        width,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: width * 3,
        data: (0..width * height * 3)
            .map(|i| (i.wrapping_mul(31) ^ seq) as u8)
            .collect(),
    }
}

/// The peer: publishes 848x480 images on the colour topic and echoes twists back as poses,
/// until its stdin closes.
fn run_peer() {
    let mut wire = Wire::open(&WireConfig::default(), "peer").unwrap();
    let images = wire
        .publisher::<Image>(topics::COLOR_IMAGE, &Qos::sensor_data())
        .unwrap();
    let twists = wire
        .subscription::<TwistStamped>(topics::TWIST_COMMAND, &Qos::reliable())
        .unwrap();
    let poses = wire
        .publisher::<PoseStamped>(topics::TOOL_POSE, &Qos::reliable())
        .unwrap();
    let stdin_closed = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stdin_closed.clone();
    std::thread::spawn(move || {
        let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut Vec::new());
        flag.store(true, std::sync::atomic::Ordering::SeqCst);
    });
    let mut seq = 0;
    while !stdin_closed.load(std::sync::atomic::Ordering::SeqCst) {
        images.publish(image(seq, 848, 480)).unwrap();
        seq += 1;
        for t in twists.take_all().unwrap() {
            let v = t.message.twist.to_array();
            poses
                .publish(PoseStamped {
                    header: t.message.header,
                    pose: Pose::new([v[0], v[1], v[2]], [0.0, 0.0, 0.0, 1.0]),
                })
                .unwrap();
        }
        std::thread::sleep(Duration::from_millis(33));
    }
}

#[test]
fn images_and_commands_cross_between_two_processes_on_loopback() {
    if std::env::var_os(PEER).is_some() {
        return run_peer();
    }
    if ros2_io::netns::isolate("images_and_commands_cross_between_two_processes_on_loopback") {
        return;
    }
    let exe = std::env::current_exe().unwrap();
    let mut peer = Command::new(exe)
        .args([
            "--exact",
            "images_and_commands_cross_between_two_processes_on_loopback",
            "--nocapture",
        ])
        .env(PEER, "1")
        .stdin(Stdio::piped())
        .spawn()
        .unwrap();

    let mut wire = Wire::open(&WireConfig::default(), "test").unwrap();
    let images = wire
        .subscription::<Image>(topics::COLOR_IMAGE, &Qos::sensor_data())
        .unwrap();
    let twists = wire
        .publisher::<TwistStamped>(topics::TWIST_COMMAND, &Qos::reliable())
        .unwrap();
    let poses = wire
        .subscription::<PoseStamped>(topics::TOOL_POSE, &Qos::reliable())
        .unwrap();

    let end = Instant::now() + Duration::from_secs(20);
    let mut got_images = 0;
    let mut echoed = None;
    while Instant::now() < end && (got_images < 5 || echoed.is_none()) {
        for r in images.take_all().unwrap() {
            let want = image(r.message.header.stamp.nanosec, 848, 480);
            assert_eq!(r.message, want, "an image arrived altered");
            assert!(r.published_ns.is_some());
            got_images += 1;
        }
        let header = Header::new(Time { sec: 2, nanosec: 3 }, topics::TOOL_FRAME);
        twists
            .publish(TwistStamped {
                header,
                twist: Twist::from_array([0.1, 0.2, 0.3, 0.0, 0.0, 0.0]),
            })
            .unwrap();
        if let Some(p) = poses.take_latest().unwrap() {
            echoed = Some(p.message);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(peer.stdin.take());
    let _ = peer.wait();
    assert!(got_images >= 5, "only {got_images} 848x480 images in 20 s");
    let echoed = echoed.expect("no twist echoed back as a pose in 20 s");
    assert_eq!(echoed.header.frame_id, topics::TOOL_FRAME);
    assert_eq!(echoed.pose.position.y, 0.2);
}
