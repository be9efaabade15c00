//! The ROS 2 source: colour and depth `sensor_msgs/Image` with their `sensor_msgs/CameraInfo`
//! (a RealSense through its ROS driver, or `sim_ros2`), paired by sensor stamp. DDS I/O,
//! decoding and resizing run on the source's own thread; `capture` copies out the newest
//! pair not yet published.

pub mod decode;
pub mod fit;
pub mod pairing;

use crate::source::{FrameSource, RobotView, SourceError};
use decode::BadImage;
use fit::Fitted;
use pairing::{Pairing, Stamped};
use ros2_io::msg::dinobot_msgs::SimObjectPose;
use ros2_io::msg::geometry_msgs::Pose as RosPose;
use ros2_io::msg::sensor_msgs::{CameraInfo, Image};
use ros2_io::{Qos, Wire, WireConfig, topics};
use serde::Deserialize;
use shm_types::{FRAME_MAX_HEIGHT, FRAME_MAX_WIDTH, Intrinsics, Pose, RgbdFrame, Stage};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The `[camera.ros2]` table: which topics, with which QoS, paired how tightly.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2CameraConfig {
    /// Colour `sensor_msgs/Image` (`rgb8` or `bgr8`).
    #[serde(default = "color_topic")]
    pub color_topic: String,
    /// Depth registered to colour, `sensor_msgs/Image` (`16UC1` mm or `32FC1` m).
    #[serde(default = "depth_topic")]
    pub depth_topic: String,
    /// `sensor_msgs/CameraInfo` of the colour image.
    #[serde(default = "info_topic")]
    pub info_topic: String,
    /// QoS of the three subscriptions; default best effort, keep last 5 (ROS 2's sensor
    /// data profile, which matches best-effort and reliable publishers alike).
    #[serde(default = "Qos::sensor_data")]
    pub qos: Qos,
    /// Colour and depth images pair when their stamps are at most this far apart, ms.
    #[serde(default = "pair_tolerance_ms")]
    pub pair_tolerance_ms: f64,
    /// Images arriving this long without a `CameraInfo` are an error naming the topic, ms.
    #[serde(default = "info_timeout_ms")]
    pub info_timeout_ms: u64,
    /// Where `SetObjectPose` goes (`dinobot_msgs/SimObjectPose`, for `sim_ros2`); `""` on a
    /// real robot: the source then refuses to move objects.
    #[serde(default = "sim_object_topic")]
    pub sim_object_topic: String,
}

fn color_topic() -> String {
    topics::COLOR_IMAGE.into()
}
fn depth_topic() -> String {
    topics::ALIGNED_DEPTH_IMAGE.into()
}
fn info_topic() -> String {
    topics::COLOR_CAMERA_INFO.into()
}
fn pair_tolerance_ms() -> f64 {
    10.0
}
fn info_timeout_ms() -> u64 {
    2000
}
fn sim_object_topic() -> String {
    topics::SIM_OBJECT_POSE.into()
}

impl Default for Ros2CameraConfig {
    fn default() -> Self {
        Ros2CameraConfig {
            color_topic: color_topic(),
            depth_topic: depth_topic(),
            info_topic: info_topic(),
            qos: Qos::sensor_data(),
            pair_tolerance_ms: pair_tolerance_ms(),
            info_timeout_ms: info_timeout_ms(),
            sim_object_topic: sim_object_topic(),
        }
    }
}

impl Ros2CameraConfig {
    /// The first rule broken, as `(key under [camera.ros2], problem)`.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let tol = self.pair_tolerance_ms;
        if !(0.0..=1000.0).contains(&tol) {
            return Err((
                "pair_tolerance_ms",
                format!("must be in [0, 1000] ms, got {tol}"),
            ));
        }
        self.qos.check().map_err(|e| ("qos", e))?;
        for (key, topic) in [
            ("color_topic", &self.color_topic),
            ("depth_topic", &self.depth_topic),
            ("info_topic", &self.info_topic),
        ] {
            if !topic.starts_with('/') {
                return Err((
                    key,
                    format!("must be an absolute ROS 2 topic name (`/camera/...`), got `{topic}`"),
                ));
            }
        }
        Ok(())
    }
}

/// A pair ready to publish.
struct Ready {
    frame: Fitted,
    captured_ns: u64,
    received_ns: u64,
}

/// What the I/O thread shares with `capture`.
#[derive(Default)]
struct Shared {
    ready: Option<Ready>,
    /// Why no frame comes; cleared by the next good one.
    problem: Option<String>,
}

/// Subscribes the configured topics and hands out their newest stamp-paired frame.
pub struct Ros2Source {
    config: Ros2CameraConfig,
    wire: WireConfig,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    object_poses: Option<Sender<SimObjectPose>>,
}

impl Ros2Source {
    pub fn new(config: Ros2CameraConfig, wire: WireConfig) -> Self {
        Ros2Source {
            config,
            wire,
            shared: Arc::default(),
            stop: Arc::default(),
            thread: None,
            object_poses: None,
        }
    }
}

impl FrameSource for Ros2Source {
    fn name(&self) -> &'static str {
        "ros2"
    }

    /// Opens the participant and subscriptions on the I/O thread; their errors come back here.
    fn start(&mut self) -> Result<(), SourceError> {
        let (opened_tx, opened_rx) = channel();
        let (poses_tx, poses_rx) = channel();
        let io = Io {
            config: self.config.clone(),
            shared: self.shared.clone(),
            stop: self.stop.clone(),
        };
        let wire = self.wire.clone();
        let thread = std::thread::Builder::new()
            .name("ros2-camera".into())
            .spawn(move || io.run(&wire, &opened_tx, &poses_rx))
            .map_err(|e| SourceError::Wire(format!("spawning the ROS 2 thread: {e}")))?;
        match opened_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(SourceError::Wire(e)),
            Err(_) => {
                return Err(SourceError::Wire(
                    "the ROS 2 thread ended while opening".into(),
                ));
            }
        }
        self.thread = Some(thread);
        self.object_poses = (!self.config.sim_object_topic.is_empty()).then_some(poses_tx);
        Ok(())
    }

    fn poll_period(&self, _period: Duration) -> Duration {
        // A frame goes out as soon as its pair is complete, not at the next tick of our rate.
        Duration::from_millis(2)
    }

    fn capture(
        &mut self,
        robot: Option<&RobotView>,
        out: &mut RgbdFrame,
    ) -> Result<(), SourceError> {
        let ready = {
            let mut shared = self
                .shared
                .lock()
                .expect("the ROS 2 thread never panics holding it");
            match shared.ready.take() {
                Some(r) => r,
                None => {
                    return Err(SourceError::Waiting(
                        shared.problem.clone().unwrap_or_else(|| self.waiting_for()),
                    ));
                }
            }
        };
        let f = &ready.frame;
        let n = f.width as usize * f.height as usize;
        out.trace.stamps_ns[Stage::Captured as usize] = ready.captured_ns;
        out.trace.stamps_ns[Stage::WireReceived as usize] = ready.received_ns;
        out.width = f.width;
        out.height = f.height;
        out.intrinsics = f.intrinsics;
        out.depth_scale = 0.001;
        out.rgb[..n * 3].copy_from_slice(&f.rgb);
        out.depth[..n].copy_from_slice(&f.depth);
        if let Some(r) = robot {
            out.world_from_ee = Pose::from(&r.world_from_ee);
            out.world_from_camera = Pose::from(&r.world_from_camera());
            out.robot_state_seq = r.seq;
        }
        Ok(())
    }

    fn set_object_pose(
        &mut self,
        index: usize,
        x: f64,
        y: f64,
        yaw: f64,
    ) -> Result<(), SourceError> {
        let Some(poses) = &self.object_poses else {
            return Err(SourceError::Unsupported {
                source_name: "ros2",
                action: "move objects without `[camera.ros2] sim_object_topic`",
            });
        };
        let (s, c) = (yaw / 2.0).sin_cos();
        let pose = RosPose::new([x, y, 0.0], [0.0, 0.0, s, c]);
        poses
            .send(SimObjectPose {
                index: index as u32,
                pose,
            })
            .map_err(|_| SourceError::Wire("the ROS 2 thread has ended".into()))
    }

    fn stop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Ros2Source {
    fn waiting_for(&self) -> String {
        format!(
            "waiting for images on `{}` and `{}`",
            self.config.color_topic, self.config.depth_topic
        )
    }
}

impl Drop for Ros2Source {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The I/O thread's side.
struct Io {
    config: Ros2CameraConfig,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
}

/// How long the thread sleeps when nothing arrived (the DDS library buffers meanwhile).
const IDLE: Duration = Duration::from_millis(1);

impl Io {
    fn run(
        self,
        wire: &WireConfig,
        opened: &Sender<Result<(), String>>,
        poses: &Receiver<SimObjectPose>,
    ) {
        let c = &self.config;
        let opened_ports = (|| {
            let mut w = Wire::open(wire, "camera").map_err(|e| e.to_string())?;
            let colors = w
                .subscription::<Image>(&c.color_topic, &c.qos)
                .map_err(|e| e.to_string())?;
            let depths = w
                .subscription::<Image>(&c.depth_topic, &c.qos)
                .map_err(|e| e.to_string())?;
            let infos = w
                .subscription::<CameraInfo>(&c.info_topic, &c.qos)
                .map_err(|e| e.to_string())?;
            let objects = if c.sim_object_topic.is_empty() {
                None
            } else {
                Some(
                    w.publisher::<SimObjectPose>(&c.sim_object_topic, &Qos::latched())
                        .map_err(|e| e.to_string())?,
                )
            };
            Ok((w, colors, depths, infos, objects))
        })();
        let (_wire, colors, depths, infos, objects) = match opened_ports {
            Ok(p) => {
                let _ = opened.send(Ok(()));
                p
            }
            Err(e) => {
                let _ = opened.send(Err(e));
                return;
            }
        };
        tracing::info!(
            "ros2 camera: colour `{}`, depth `{}`, info `{}` ({:?}), pairing within {} ms",
            c.color_topic,
            c.depth_topic,
            c.info_topic,
            c.qos.reliability,
            c.pair_tolerance_ms
        );
        let mut pairing = Pairing::new((c.pair_tolerance_ms * 1e6) as u64);
        let mut state = Decoding::new(c.clone());
        while !self.stop.load(Ordering::SeqCst) {
            let mut busy = false;
            while let Ok(p) = poses.try_recv() {
                if let Some(o) = &objects
                    && let Err(e) = o.publish(p)
                {
                    tracing::warn!("{e}");
                }
            }
            let step = (|| -> Result<(), String> {
                let now = shm_types::monotonic_ns();
                for r in infos.take_all().map_err(|e| e.to_string())? {
                    state.info = Some(r.message);
                }
                for r in colors.take_all().map_err(|e| e.to_string())? {
                    busy = true;
                    state.first_image.get_or_insert_with(Instant::now);
                    pairing.push_color(Stamped::new(r.message, now));
                }
                for r in depths.take_all().map_err(|e| e.to_string())? {
                    busy = true;
                    pairing.push_depth(Stamped::new(r.message, now));
                }
                if let Some((color, depth)) = pairing.take_newest() {
                    let ready = state.frame(color, depth).map_err(|e| e.to_string())?;
                    let mut shared = self.shared.lock().expect("capture never panics holding it");
                    shared.ready = ready.or(shared.ready.take());
                    shared.problem = None;
                } else if let Some(miss) = pairing.closest_miss_ns()
                    && miss > 5 * (c.pair_tolerance_ms * 1e6) as u64 + 100_000_000
                {
                    return Err(format!(
                        "colour on `{}` and depth on `{}` never pair: their closest stamps are {:.1} ms apart (pair_tolerance_ms = {})",
                        c.color_topic,
                        c.depth_topic,
                        miss as f64 / 1e6,
                        c.pair_tolerance_ms
                    ));
                }
                Ok(())
            })();
            if let Err(problem) = step {
                let mut shared = self.shared.lock().expect("capture never panics holding it");
                if shared.problem.as_deref() != Some(problem.as_str()) {
                    tracing::error!("{problem}");
                }
                shared.problem = Some(problem);
            }
            if !busy {
                std::thread::sleep(IDLE);
            }
        }
    }
}

/// Turning pairs into frames: the latest camera info, and what was said once in the log.
struct Decoding {
    config: Ros2CameraConfig,
    info: Option<CameraInfo>,
    first_image: Option<Instant>,
    resize_said: Option<(u32, u32)>,
}

/// A problem with a pair that stops it from becoming a frame.
#[derive(Debug, thiserror::Error)]
enum PairError {
    #[error(transparent)]
    Image(#[from] BadImage),
    #[error("{0}")]
    Mismatch(String),
}

impl Decoding {
    fn new(config: Ros2CameraConfig) -> Self {
        Decoding {
            config,
            info: None,
            first_image: None,
            resize_said: None,
        }
    }

    /// The pair as a frame; `None` while the camera info may still come.
    fn frame(&mut self, color: Stamped, depth: Stamped) -> Result<Option<Ready>, PairError> {
        let c = &self.config;
        let Some(info) = &self.info else {
            let waited = self.first_image.map_or(Duration::ZERO, |t| t.elapsed());
            if waited > Duration::from_millis(c.info_timeout_ms) {
                return Err(PairError::Mismatch(format!(
                    "topic `{}`: no sensor_msgs/CameraInfo after {:.1} s of images on `{}` (the intrinsics come only from it)",
                    c.info_topic,
                    waited.as_secs_f64(),
                    c.color_topic
                )));
            }
            return Ok(None);
        };
        let (ci, di) = (&color.image, &depth.image);
        if (ci.width, ci.height) != (di.width, di.height) {
            return Err(PairError::Mismatch(format!(
                "colour on `{}` is {}x{} but depth on `{}` is {}x{}: depth must be registered to colour (the RealSense driver's `aligned_depth_to_color`)",
                c.color_topic, ci.width, ci.height, c.depth_topic, di.width, di.height
            )));
        }
        if (info.width, info.height) != (ci.width, ci.height) {
            return Err(PairError::Mismatch(format!(
                "camera info on `{}` is for {}x{} but the images on `{}` are {}x{}",
                c.info_topic, info.width, info.height, c.color_topic, ci.width, ci.height
            )));
        }
        let (fx, fy, cx, cy) = info.intrinsics();
        if !(fx > 0.0 && fy > 0.0 && cx.is_finite() && cy.is_finite()) {
            return Err(PairError::Mismatch(format!(
                "camera info on `{}` has no intrinsics (k = {:?}): is the camera calibrated?",
                c.info_topic, info.k
            )));
        }
        let rgb = decode::color(&c.color_topic, ci)?;
        let depth_mm = decode::depth_mm(&c.depth_topic, di)?;
        let frame = fit::fit(
            ci.width,
            ci.height,
            rgb,
            depth_mm,
            Intrinsics { fx, fy, cx, cy },
            (FRAME_MAX_WIDTH, FRAME_MAX_HEIGHT),
        );
        if frame.scale != 1.0 && self.resize_said != Some((ci.width, ci.height)) {
            tracing::info!(
                "ros2 camera: {}x{} images are larger than a frame's {FRAME_MAX_WIDTH}x{FRAME_MAX_HEIGHT}: resized to {}x{} (x{:.3}), intrinsics scaled with them",
                ci.width,
                ci.height,
                frame.width,
                frame.height,
                frame.scale
            );
            self.resize_said = Some((ci.width, ci.height));
        }
        Ok(Some(Ready {
            frame,
            captured_ns: realtime_to_monotonic(color.stamp_ns),
            received_ns: color.received_ns.max(depth.received_ns),
        }))
    }
}

/// A sensor stamp (real-time clock, as ROS stamps) on the monotonic clock of the trace
/// header: both clocks read now, the stamp's age carried across. A stamp from the future (a
/// sensor clock ahead of ours) reads as now.
pub fn realtime_to_monotonic(stamp_ns: u64) -> u64 {
    let real_now = ros2_io::msg::builtin_interfaces::Time::now().as_nanos();
    let mono_now = shm_types::monotonic_ns();
    mono_now.saturating_sub(real_now.saturating_sub(stamp_ns))
}
