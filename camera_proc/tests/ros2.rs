//! The camera process on ROS 2 (`source = "ros2"`), end to end over real DDS: this test
//! binary plays the camera driver in a second process (`DINOBOT_CAMERA_PEER` names what it
//! publishes), camera_proc subscribes, and the frames are read off shared memory. Each test
//! runs in a private network namespace holding only `lo` (`ros2_io::netns`).

use ros2_io::msg::builtin_interfaces::Time;
use ros2_io::msg::dinobot_msgs::SimObjectPose;
use ros2_io::msg::sensor_msgs::{CameraInfo, Image};
use ros2_io::msg::std_msgs::Header;
use ros2_io::{Qos, Wire, WireConfig, topics};
use shm_types::topics::{Commands, Frames, Heartbeats};
use shm_types::{Bus, CommandKind, Pose, ProcessState, Stage, SupervisorCommand};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const PEER: &str = "DINOBOT_CAMERA_PEER";
/// How far before publishing the peer stamps its images, as a driver's latency.
const SENSOR_DELAY: Duration = Duration::from_millis(40);

/// What the peer publishes.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Scenario {
    /// 848x480 bgr8 colour, 32FC1 depth, matching camera info: a D435 at its native size.
    D435,
    /// The same images, no camera info.
    NoInfo,
    /// Colour in `mono8`.
    Mono8,
    /// Depth at half the colour's size (not registered to colour).
    Mismatch,
}

impl Scenario {
    fn from_env() -> Option<Self> {
        Some(match std::env::var(PEER).ok()?.as_str() {
            "d435" => Scenario::D435,
            "no_info" => Scenario::NoInfo,
            "mono8" => Scenario::Mono8,
            "mismatch" => Scenario::Mismatch,
            other => panic!("unknown peer scenario {other}"),
        })
    }

    fn name(self) -> &'static str {
        match self {
            Scenario::D435 => "d435",
            Scenario::NoInfo => "no_info",
            Scenario::Mono8 => "mono8",
            Scenario::Mismatch => "mismatch",
        }
    }
}

const W: u32 = 848;
const H: u32 = 480;

fn header(stamp: Time) -> Header {
    Header::new(stamp, topics::CAMERA_FRAME)
}

/// B = x, G = y (mod 256), R = 200: channel order and resizing can be checked.
fn color(stamp: Time, encoding: &str) -> Image {
    let bpp = if encoding == "mono8" { 1 } else { 3 };
    let mut data = Vec::with_capacity((W * H * bpp) as usize);
    for y in 0..H {
        for x in 0..W {
            if bpp == 1 {
                data.push(x as u8);
            } else {
                data.extend([x as u8, y as u8, 200]);
            }
        }
    }
    Image {
        header: header(stamp),
        height: H,
        width: W,
        encoding: encoding.into(),
        is_bigendian: 0,
        step: W * bpp,
        data,
    }
}

/// A flat surface at `metres`, with a hole (NaN) in the top-left 100x100 pixels.
fn depth(stamp: Time, w: u32, h: u32, metres: f32) -> Image {
    let mut data = Vec::with_capacity((w * h * 4) as usize);
    for y in 0..h {
        for x in 0..w {
            let m = if x < 100 && y < 100 { f32::NAN } else { metres };
            data.extend(m.to_le_bytes());
        }
    }
    Image {
        header: header(stamp),
        height: h,
        width: w,
        encoding: "32FC1".into(),
        is_bigendian: 0,
        step: w * 4,
        data,
    }
}

/// The driver: publishes at 30 Hz until its stdin closes. An object pose received sets the
/// depth to its x (so the test sees SetObjectPose arrive).
fn run_peer(scenario: Scenario) {
    let mut wire = Wire::open(&WireConfig::default(), "camera_driver").unwrap();
    let colors = wire
        .publisher::<Image>(topics::COLOR_IMAGE, &Qos::sensor_data())
        .unwrap();
    let depths = wire
        .publisher::<Image>(topics::ALIGNED_DEPTH_IMAGE, &Qos::sensor_data())
        .unwrap();
    let infos = wire
        .publisher::<CameraInfo>(topics::COLOR_CAMERA_INFO, &Qos::sensor_data())
        .unwrap();
    let objects = wire
        .subscription::<SimObjectPose>(topics::SIM_OBJECT_POSE, &Qos::latched())
        .unwrap();
    let closed = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = closed.clone();
    std::thread::spawn(move || {
        let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut Vec::new());
        flag.store(true, std::sync::atomic::Ordering::SeqCst);
    });
    let mut metres = 0.5;
    while !closed.load(std::sync::atomic::Ordering::SeqCst) {
        if let Some(p) = objects.take_latest().unwrap() {
            metres = p.message.pose.position.x as f32;
        }
        let stamp = Time::from_nanos(Time::now().as_nanos() - SENSOR_DELAY.as_nanos() as u64);
        let encoding = if scenario == Scenario::Mono8 {
            "mono8"
        } else {
            "bgr8"
        };
        colors.publish(color(stamp, encoding)).unwrap();
        let (dw, dh) = if scenario == Scenario::Mismatch {
            (W / 2, H / 2)
        } else {
            (W, H)
        };
        depths.publish(depth(stamp, dw, dh, metres)).unwrap();
        if scenario != Scenario::NoInfo {
            infos
                .publish(CameraInfo::pinhole(
                    header(stamp),
                    W,
                    H,
                    600.0,
                    600.0,
                    424.0,
                    240.0,
                ))
                .unwrap();
        }
        std::thread::sleep(Duration::from_millis(33));
    }
}

/// Kills the children if the test fails half way.
struct Children(Vec<Child>);

impl Drop for Children {
    fn drop(&mut self) {
        for c in &mut self.0 {
            drop(c.stdin.take());
            let _ = c.kill();
            let _ = c.wait();
        }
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

/// A camera process on `source = "ros2"` and a driver playing `scenario`, both started.
/// Fields drop in order: the processes end before the namespace is purged.
struct Rig {
    _children: Children,
    bus: Bus,
    _purge: shm_types::bus::PurgeOnDrop,
    log: std::path::PathBuf,
    _dir: tempfile::TempDir,
}

impl Rig {
    fn start(test: &str, scenario: Scenario) -> Rig {
        let dir = tempfile::tempdir().unwrap();
        let config = dir.path().join("dinobot.toml");
        std::fs::write(
            &config,
            "[camera]\nsource = \"ros2\"\n\n[camera.ros2]\ninfo_timeout_ms = 500\n",
        )
        .unwrap();
        let ns = format!("camros{}{}", std::process::id(), scenario.name());
        let bus = Bus::with_namespace("camros_probe", &ns, false).unwrap();
        let log = dir.path().join("camera.log");
        let camera = Command::new(env!("CARGO_BIN_EXE_camera_proc"))
            .args(["--config", config.to_str().unwrap(), "--name", "camera"])
            .env("DINOBOT_NAMESPACE", &ns)
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let peer = Command::new(std::env::current_exe().unwrap())
            .args(["--exact", test, "--nocapture"])
            .env(PEER, scenario.name())
            .stdin(Stdio::piped())
            .spawn()
            .unwrap();
        Rig {
            _children: Children(vec![camera, peer]),
            bus,
            _purge: shm_types::bus::PurgeOnDrop(ns),
            log,
            _dir: dir,
        }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Waits for the camera's heartbeat to say `Degraded` and returns its detail.
    fn degraded_detail(&self) -> String {
        let beats = self.bus.subscriber::<Heartbeats>().unwrap();
        wait_for(Duration::from_secs(20), || {
            let mut last = None;
            while let Some(s) = beats.receive().unwrap() {
                last = Some(*s.payload());
            }
            last.filter(|b| b.state == ProcessState::Degraded)
                .map(|b| b.detail.as_str().to_string())
        })
        .unwrap_or_else(|| panic!("the camera never said Degraded; its log:\n{}", self.log()))
    }
}

/// Runs the peer when this process is one, or the test in its own network namespace.
fn prologue(test: &str) -> bool {
    if let Some(s) = Scenario::from_env() {
        run_peer(s);
        return true;
    }
    ros2_io::netns::isolate(test)
}

#[test]
fn d435_frames_arrive_resized_with_scaled_intrinsics_and_the_sensor_stamp() {
    let test = "d435_frames_arrive_resized_with_scaled_intrinsics_and_the_sensor_stamp";
    if prologue(test) {
        return;
    }
    let rig = Rig::start(test, Scenario::D435);
    let frames = rig.bus.subscriber::<Frames>().unwrap();
    let commands = rig.bus.publisher::<Commands>().unwrap();
    let mut got = 0;
    let mut last_seq = 0;
    let end = Instant::now() + Duration::from_secs(30);
    while got < 10 && Instant::now() < end {
        while let Some(s) = frames.receive().unwrap() {
            let f = s.payload();
            assert!(f.trace.seq > last_seq);
            last_seq = f.trace.seq;
            // 848x480 scaled by 640/848 on both axes.
            assert_eq!((f.width, f.height), (640, 362));
            let k = f.intrinsics;
            let (kx, ky) = (640.0 / 848.0, 362.0 / 480.0);
            assert!(
                (k.fx - 600.0 * kx).abs() < 1e-9 && (k.fy - 600.0 * ky).abs() < 1e-9,
                "{k:?}"
            );
            assert!(
                (k.cx - (424.5 * kx - 0.5)).abs() < 1e-9
                    && (k.cy - (240.5 * ky - 0.5)).abs() < 1e-9,
                "{k:?}"
            );
            // bgr8 became RGB: red is the constant 200, blue follows x.
            let p = (200 * 640 + 320) * 3;
            assert_eq!(f.rgb[p], 200, "red channel");
            assert!(
                (f.rgb[p + 2] as i32 - ((320.5 / kx) as i32 % 256)).abs() <= 2,
                "blue {} at x 320 (the input x mod 256)",
                f.rgb[p + 2]
            );
            // 32FC1 metres became millimetres; the NaN hole stays a hole.
            assert_eq!(f.depth[200 * 640 + 320], 500);
            assert_eq!(f.depth[10 * 640 + 10], 0);
            // Captured is the sensor's stamp, 40 ms before the driver published.
            let wire = f
                .trace
                .span_ns(Stage::Captured, Stage::WireReceived)
                .expect("both stamped");
            assert!(
                (35_000_000..1_000_000_000).contains(&wire),
                "capture to wire {wire} ns"
            );
            assert!(f.trace.at(Stage::WireReceived) <= f.trace.at(Stage::Published));
            got += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(
        got >= 10,
        "{got} frames in 30 s; camera log:\n{}",
        rig.log()
    );
    assert!(
        rig.log()
            .contains("848x480 images are larger than a frame's 640x480: resized to 640x362"),
        "{}",
        rig.log()
    );

    // SetObjectPose reaches the driver's side on the simulator's topic.
    let mut cmd = SupervisorCommand::new("camera", CommandKind::SetObjectPose);
    cmd.pose = Pose::from(nalgebra::Isometry3::translation(0.321, 0.0, 0.0));
    commands.send_copy(cmd).unwrap();
    let moved = wait_for(Duration::from_secs(10), || {
        frames
            .receive()
            .unwrap()
            .map(|s| s.payload().depth[200 * 640 + 320])
            .filter(|&d| d == 321)
    });
    assert!(
        moved.is_some(),
        "the object pose never reached the driver; camera log:\n{}",
        rig.log()
    );
}

#[test]
fn missing_camera_info_is_an_error_naming_its_topic() {
    let test = "missing_camera_info_is_an_error_naming_its_topic";
    if prologue(test) {
        return;
    }
    let rig = Rig::start(test, Scenario::NoInfo);
    let detail = rig.degraded_detail();
    assert!(detail.contains(topics::COLOR_CAMERA_INFO), "{detail}");
    assert!(
        rig.log().contains("no sensor_msgs/CameraInfo after"),
        "{}",
        rig.log()
    );
}

#[test]
fn an_unsupported_colour_encoding_is_an_error_naming_its_topic() {
    let test = "an_unsupported_colour_encoding_is_an_error_naming_its_topic";
    if prologue(test) {
        return;
    }
    let rig = Rig::start(test, Scenario::Mono8);
    let detail = rig.degraded_detail();
    assert!(detail.contains(topics::COLOR_IMAGE), "{detail}");
    assert!(
        rig.log()
            .contains("encoding `mono8` is not a colour encoding this source takes (rgb8, bgr8)"),
        "{}",
        rig.log()
    );
}

#[test]
fn depth_not_registered_to_colour_is_an_error_naming_both_topics() {
    let test = "depth_not_registered_to_colour_is_an_error_naming_both_topics";
    if prologue(test) {
        return;
    }
    let rig = Rig::start(test, Scenario::Mismatch);
    let detail = rig.degraded_detail();
    assert!(detail.contains(topics::COLOR_IMAGE), "{detail}");
    let log = rig.log();
    assert!(
        log.contains(
            "is 848x480 but depth on `/camera/aligned_depth_to_color/image_raw` is 424x240"
        ),
        "{log}"
    );
}
