//! The camera's thread: renders the scene from the arm's newest pose at its rate and
//! publishes colour (`rgb8`), depth (`16UC1`, mm) and camera info, as a RealSense driver with
//! aligned depth does, stamped with the moment the arm was at that pose.

use crate::arm::ArmShared;
use crate::convert::{pose_from_msg, yaw};
use nalgebra::Isometry3;
use ros2_io::msg::dinobot_msgs::SimObjectPose;
use ros2_io::msg::sensor_msgs::{CameraInfo, Image};
use ros2_io::msg::std_msgs::Header;
use ros2_io::{Publisher, Qos, Subscription, Wire, WireError, topics};
use sim::{RenderOptions, Scene, render_with};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// The camera's topics.
pub struct CameraPorts {
    colors: Publisher<Image>,
    depths: Publisher<Image>,
    infos: Publisher<CameraInfo>,
    objects: Subscription<SimObjectPose>,
}

impl CameraPorts {
    /// Images go out best effort (the sensor-data profile a RealSense driver uses).
    pub fn open(wire: &mut Wire) -> Result<Self, WireError> {
        Ok(CameraPorts {
            colors: wire.publisher(topics::COLOR_IMAGE, &Qos::sensor_data())?,
            depths: wire.publisher(topics::ALIGNED_DEPTH_IMAGE, &Qos::sensor_data())?,
            infos: wire.publisher(topics::COLOR_CAMERA_INFO, &Qos::sensor_data())?,
            objects: wire.subscription(topics::SIM_OBJECT_POSE, &Qos::latched())?,
        })
    }
}

/// Runs the camera until `arm.stop`; `frames` counts what it published.
pub fn run(
    mut scene: Scene,
    ee_from_camera: Isometry3<f64>,
    options: RenderOptions,
    rate_hz: f64,
    ports: CameraPorts,
    arm: Arc<ArmShared>,
    frames: Arc<AtomicU64>,
) {
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let cam = scene.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = vec![0u16; w * h];
    let k = cam.intrinsics;
    let mut next = Instant::now();
    while !arm.stop.load(Ordering::SeqCst) {
        for o in ports.objects.take_all().unwrap_or_else(|e| {
            tracing::warn!("{e}");
            Vec::new()
        }) {
            move_object(&mut scene, &o.message);
        }
        let now = *arm.now.lock().expect("the arm never panics holding it");
        let world_from_camera = now.world_from_tool * ee_from_camera;
        if let Err(e) = render_with(&scene, &world_from_camera, &options, &mut rgb, &mut depth) {
            tracing::error!("render: {e}");
        } else {
            let header = Header::new(now.stamp, topics::CAMERA_FRAME);
            let color = Image {
                header: header.clone(),
                height: cam.height,
                width: cam.width,
                encoding: "rgb8".into(),
                is_bigendian: 0,
                step: cam.width * 3,
                data: rgb.clone(),
            };
            let depth_image = Image {
                header: header.clone(),
                height: cam.height,
                width: cam.width,
                encoding: "16UC1".into(),
                is_bigendian: 0,
                step: cam.width * 2,
                data: depth.iter().flat_map(|d| d.to_le_bytes()).collect(),
            };
            let info = CameraInfo::pinhole(header, cam.width, cam.height, k.fx, k.fy, k.cx, k.cy);
            let sent = [
                ports.colors.publish(color),
                ports.depths.publish(depth_image),
                ports.infos.publish(info),
            ];
            for r in sent {
                if let Err(e) = r {
                    tracing::warn!("{e}");
                }
            }
            frames.fetch_add(1, Ordering::Relaxed);
        }
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}

fn move_object(scene: &mut Scene, m: &SimObjectPose) {
    let Some(pose) = pose_from_msg(&m.pose) else {
        tracing::warn!("object pose for object {} is not finite; ignored", m.index);
        return;
    };
    let (x, y, yaw) = (pose.translation.x, pose.translation.y, yaw(&pose));
    match scene.set_object_pose(m.index as usize, x, y, yaw) {
        Ok(()) => tracing::info!(
            "object {} -> x={x:.3} y={y:.3} yaw={:.1} deg",
            m.index,
            yaw.to_degrees()
        ),
        Err(e) => tracing::warn!("object pose refused: {e}"),
    }
}
