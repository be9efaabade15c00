//! The simulator on ROS 2, end to end over real DDS: `sim_ros2` runs as its own process (in
//! this test's private network namespace holding only `lo`, `ros2_io::netns`) and the test
//! drives it as the pipeline would: twists move the tool, the gripper closes, a reset
//! teleports the arm, an object move changes what the camera sees.

use ros2_io::msg::builtin_interfaces::Time;
use ros2_io::msg::dinobot_msgs::SimObjectPose;
use ros2_io::msg::geometry_msgs::{Pose, PoseStamped, Twist, TwistStamped};
use ros2_io::msg::sensor_msgs::{CameraInfo, Image};
use ros2_io::msg::std_msgs::{Float64, Header};
use ros2_io::msg::tf2_msgs::TFMessage;
use ros2_io::{Qos, Wire, WireConfig, topics};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

struct Kill(Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn wait_for<T>(timeout: Duration, mut poll: impl FnMut() -> Option<T>) -> Option<T> {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        if let Some(v) = poll() {
            return Some(v);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}

#[test]
fn the_simulator_plays_arm_and_camera_on_ros2_topics() {
    if ros2_io::netns::isolate("the_simulator_plays_arm_and_camera_on_ros2_topics") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("dinobot.toml");
    let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/tabletop.toml");
    std::fs::write(
        &config,
        format!("[sim]\nscene = \"{scene}\"\n\n[sim_ros2]\ncommand_timeout_ms = 200\n"),
    )
    .unwrap();
    let ns = format!("simros{}", std::process::id());
    let _purge = shm_types::bus::PurgeOnDrop(ns.clone());
    let _sim = Kill(
        Command::new(env!("CARGO_BIN_EXE_sim_ros2"))
            .args(["--config", config.to_str().unwrap()])
            .env("DINOBOT_NAMESPACE", &ns)
            .spawn()
            .unwrap(),
    );

    let mut wire = Wire::open(&WireConfig::default(), "sim_test").unwrap();
    let poses = wire
        .subscription::<PoseStamped>(topics::TOOL_POSE, &Qos::reliable())
        .unwrap();
    let tf = wire
        .subscription::<TFMessage>(topics::TF, &Qos::reliable())
        .unwrap();
    let grips = wire
        .subscription::<Float64>(topics::GRIPPER_STATE, &Qos::reliable())
        .unwrap();
    let colors = wire
        .subscription::<Image>(topics::COLOR_IMAGE, &Qos::sensor_data())
        .unwrap();
    let depths = wire
        .subscription::<Image>(topics::ALIGNED_DEPTH_IMAGE, &Qos::sensor_data())
        .unwrap();
    let infos = wire
        .subscription::<CameraInfo>(topics::COLOR_CAMERA_INFO, &Qos::sensor_data())
        .unwrap();
    let twists = wire
        .publisher::<TwistStamped>(topics::TWIST_COMMAND, &Qos::reliable())
        .unwrap();
    let gripper = wire
        .publisher::<Float64>(topics::GRIPPER_COMMAND, &Qos::reliable())
        .unwrap();
    let resets = wire
        .publisher::<PoseStamped>(topics::SIM_ARM_RESET, &Qos::reliable())
        .unwrap();
    let objects = wire
        .publisher::<SimObjectPose>(topics::SIM_OBJECT_POSE, &Qos::latched())
        .unwrap();

    // The arm reports its start pose (the scene's [arm]: 0.33 m above the table, tool down).
    let start = wait_for(Duration::from_secs(60), || poses.take_latest().unwrap())
        .expect("no tool pose within 60 s")
        .message;
    assert_eq!(start.header.frame_id, topics::BASE_FRAME);
    assert!(
        (start.pose.position.z - 0.33).abs() < 1e-9,
        "{:?}",
        start.pose
    );
    let t = wait_for(Duration::from_secs(5), || tf.take_latest().unwrap())
        .expect("no /tf")
        .message;
    assert_eq!(t.transforms[0].child_frame_id, topics::TOOL_FRAME);

    // The camera: colour, aligned depth and its info, one stamp, RealSense encodings.
    let (c, d) = wait_for(Duration::from_secs(10), || {
        let c = colors.take_latest().unwrap()?;
        let d = depths
            .take_all()
            .unwrap()
            .into_iter()
            .rfind(|d| d.message.header.stamp == c.message.header.stamp)?;
        Some((c.message, d.message))
    })
    .expect("no colour with its depth within 10 s");
    assert_eq!(
        (c.encoding.as_str(), c.width, c.height, c.step),
        ("rgb8", 640, 480, 1920)
    );
    assert_eq!((d.encoding.as_str(), d.step), ("16UC1", 1280));
    let info = wait_for(Duration::from_secs(5), || infos.take_latest().unwrap())
        .expect("camera info")
        .message;
    assert_eq!(info.intrinsics(), (615.0, 615.0, 319.5, 239.5));
    let centre = |d: &Image| {
        u16::from_le_bytes([
            d.data[(240 * 640 + 320) * 2],
            d.data[(240 * 640 + 320) * 2 + 1],
        ])
    };
    // The camera 0.43 m above the table, looking down at the bare table in the middle.
    assert_eq!(centre(&d), 430);

    // A tool-frame twist along tool z (down) for 0.5 s at 5 cm/s lowers the tool.
    let header = |frame: &str| Header::new(Time::now(), frame);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(500) {
        let twist = Twist::from_array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0]);
        twists
            .publish(TwistStamped {
                header: header(topics::TOOL_FRAME),
                twist,
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(500)); // the command times out: the arm rests
    let _ = poses.take_all().unwrap();
    let low = wait_for(Duration::from_secs(2), || poses.take_latest().unwrap())
        .unwrap()
        .message;
    let dropped = start.pose.position.z - low.pose.position.z;
    // 0.5 s, plus up to the 200 ms command timeout, less the acceleration at both ends.
    assert!(
        (0.02..0.04).contains(&dropped),
        "the tool went down {dropped} m in 0.5-0.7 s at 5 cm/s"
    );

    // The gripper closes at its speed.
    let _ = grips.take_all();
    for _ in 0..20 {
        gripper.publish(Float64 { data: 1.0 }).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    let closed = wait_for(Duration::from_secs(3), || {
        grips
            .take_latest()
            .unwrap()
            .filter(|g| g.message.data > 0.99)
    });
    assert!(closed.is_some(), "the gripper did not close");

    // A reset teleports the tool; the next frames are taken from there.
    let reset = Pose::new([0.05, 0.0, 0.25], [1.0, 0.0, 0.0, 0.0]);
    resets
        .publish(PoseStamped {
            header: header(topics::BASE_FRAME),
            pose: reset,
        })
        .unwrap();
    let there = wait_for(Duration::from_secs(5), || {
        poses
            .take_latest()
            .unwrap()
            .filter(|p| (p.message.pose.position.z - 0.25).abs() < 1e-9)
    });
    assert!(there.is_some(), "the arm was not reset");

    // Moving the apple under the camera (0.35 m above the table now, 6 cm along +y of the
    // tool, tool y = -world y): its top face, 3 cm up, shows at the centre.
    let apple = SimObjectPose {
        index: 0,
        pose: Pose::new([0.05, -0.06, 0.0], [0.0, 0.0, 0.0, 1.0]),
    };
    let seen = wait_for(Duration::from_secs(10), || {
        objects.publish(apple).unwrap();
        depths
            .take_latest()
            .unwrap()
            .map(|d| centre(&d.message))
            .filter(|&mm| mm == 320)
    });
    assert!(seen.is_some(), "the apple never showed under the camera");
}
