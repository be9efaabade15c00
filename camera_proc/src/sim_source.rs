//! The simulator source: renders the scene from the camera pose of the robot state, as a
//! camera with a configured latency would: the view of `delay` ago, stamped captured then.

use crate::source::{FrameSource, RobotView, SourceError};
use shm_types::{FRAME_MAX_HEIGHT, FRAME_MAX_WIDTH, Pose, RgbdFrame, Stage};
use sim::noise::{NoiseModel, SensorNoise};
use sim::render::{RenderOptions, render_with};
use sim::scene::Scene;

/// Renders frames of a [`Scene`].
#[derive(Debug)]
pub struct SimSource {
    scene: Scene,
    options: RenderOptions,
    noise: Option<SensorNoise>,
    frames: u64,
    delay_ns: u64,
}

impl SimSource {
    /// A source for `scene`; `noise` adds seeded sensor noise.
    pub fn new(
        scene: Scene,
        options: RenderOptions,
        noise: Option<(NoiseModel, u64)>,
    ) -> Result<Self, SourceError> {
        let (w, h) = (scene.camera.width, scene.camera.height);
        if w as usize > FRAME_MAX_WIDTH || h as usize > FRAME_MAX_HEIGHT {
            return Err(SourceError::TooLarge {
                width: w,
                height: h,
                max_w: FRAME_MAX_WIDTH,
                max_h: FRAME_MAX_HEIGHT,
            });
        }
        Ok(Self {
            scene,
            options,
            noise: noise.map(|(model, seed)| SensorNoise::new(model, seed)),
            frames: 0,
            delay_ns: 0,
        })
    }

    /// Frames are exposed `delay_ns` before they are delivered (a real camera's latency):
    /// the camera process hands `capture` the arm as it was then, and `Captured` says when.
    pub fn with_delay(mut self, delay_ns: u64) -> Self {
        self.delay_ns = delay_ns;
        self
    }

    /// The scene (ground truth for benchmarks).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }
}

impl FrameSource for SimSource {
    fn name(&self) -> &'static str {
        "sim"
    }

    fn exposure_delay_ns(&self) -> u64 {
        self.delay_ns
    }

    fn capture(
        &mut self,
        robot: Option<&RobotView>,
        out: &mut RgbdFrame,
    ) -> Result<(), SourceError> {
        out.trace.stamp(Stage::Captured);
        let captured = &mut out.trace.stamps_ns[Stage::Captured as usize];
        *captured = captured.saturating_sub(self.delay_ns).max(1);
        let (world_from_ee, ee_from_camera, seq) = match robot {
            Some(r) => (r.world_from_ee, r.ee_from_camera, r.seq),
            None => (self.scene.start_pose, self.scene.ee_from_camera, 0),
        };
        let world_from_camera = world_from_ee * ee_from_camera;
        let cam = &self.scene.camera;
        let (w, h) = (cam.width as usize, cam.height as usize);
        out.width = cam.width;
        out.height = cam.height;
        out.intrinsics = cam.intrinsics;
        out.depth_scale = 0.001;
        out.world_from_camera = Pose::from(&world_from_camera);
        out.world_from_ee = Pose::from(&world_from_ee);
        out.robot_state_seq = seq;
        let (rgb, depth) = (&mut out.rgb[..w * h * 3], &mut out.depth[..w * h]);
        render_with(&self.scene, &world_from_camera, &self.options, rgb, depth)?;
        self.frames += 1;
        if let Some(noise) = &mut self.noise {
            noise.apply(self.frames, w, h, 0.001, rgb, depth);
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
        Ok(self.scene.set_object_pose(index, x, y, yaw)?)
    }
}
