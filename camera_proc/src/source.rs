//! The frame-source trait every camera backend implements (simulator, recorded folder, ROS 2), and the robot pose a capture is taken at.

use nalgebra::Isometry3;
use shm_types::RgbdFrame;

/// Where the arm was when a frame is captured (from the robot states, see
/// [`crate::arm_poses`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotView {
    /// World-from-end-effector.
    pub world_from_ee: Isometry3<f64>,
    /// End-effector-from-camera (hand-eye extrinsic).
    pub ee_from_camera: Isometry3<f64>,
    /// Sequence number of the robot state.
    pub seq: u64,
}

impl RobotView {
    /// World-from-camera.
    pub fn world_from_camera(&self) -> Isometry3<f64> {
        self.world_from_ee * self.ee_from_camera
    }
}

/// Why a source failed.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The simulator scene is unusable.
    #[error(transparent)]
    Scene(#[from] sim::scene::SceneError),
    /// Rendering failed.
    #[error(transparent)]
    Render(#[from] sim::render::RenderError),
    /// Reading recorded frames failed.
    #[error(transparent)]
    Files(#[from] shm_types::rgbd::RgbdFileError),
    /// A recorded folder was played to its end and looping is off.
    #[error("playback of `{0}` finished (set `loop = true` in [camera] to repeat)")]
    Finished(std::path::PathBuf),
    /// The source cannot do what was asked (e.g. moving objects of a recording).
    #[error("the `{source_name}` source cannot {action}")]
    Unsupported {
        /// Source name.
        source_name: &'static str,
        /// What was asked.
        action: &'static str,
    },
    /// The ROS 2 wire failed or its images cannot be used; the message names the topic.
    #[error("{0}")]
    Wire(String),
    /// No new frame yet (a source fed from outside, such as ROS 2): this cycle publishes
    /// nothing. Says what it waits for.
    #[error("{0}")]
    Waiting(String),
    /// The scene's camera does not fit a shared-memory frame.
    #[error("camera is {width}x{height}, a frame holds at most {max_w}x{max_h}")]
    TooLarge {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Frame capacity.
        max_w: usize,
        /// Frame capacity.
        max_h: usize,
    },
}

/// A camera backend. The camera process calls `start` once, `capture` at its rate and `stop`
/// on the way out; the frame passed to `capture` is a loaned shared-memory sample whose
/// header is initialised and whose pixels must all be overwritten.
pub trait FrameSource: Send {
    /// Short name for logs and heartbeats ("sim", "dir").
    fn name(&self) -> &'static str;

    /// Prepares the device (opens files, starts streaming).
    fn start(&mut self) -> Result<(), SourceError> {
        Ok(())
    }

    /// How often the camera process asks for a frame, given the configured period: a source
    /// fed from outside asks often and publishes each frame as it comes.
    fn poll_period(&self, period: std::time::Duration) -> std::time::Duration {
        period
    }

    /// How long before `capture` is called the frame it returns was exposed, where the
    /// source knows that only from its configuration (the simulator's `[camera]
    /// sim_delay_ms`); a source that reads its sensor's stamp sets `Captured` from it and
    /// leaves this 0.
    fn exposure_delay_ns(&self) -> u64 {
        0
    }

    /// Whether the frames are taken now by the camera on the arm, so the camera process
    /// labels each with the arm's pose at its `Captured` stamp (`[camera] pose_at`); a
    /// recording keeps the poses it was recorded with.
    fn on_live_arm(&self) -> bool {
        true
    }

    /// Fills `out` (size, intrinsics, depth scale, poses, pixels) and stamps `Captured`.
    /// `robot` is the arm as it was [`FrameSource::exposure_delay_ns`] ago (the newest
    /// state when no delay is configured), `None` until a robot state has arrived. For a
    /// live-arm source the camera process then overwrites the poses with those at the
    /// `Captured` stamp.
    fn capture(
        &mut self,
        robot: Option<&RobotView>,
        out: &mut RgbdFrame,
    ) -> Result<(), SourceError>;

    /// Simulator only: places object `index` at `(x, y)` with yaw `yaw` (radians).
    fn set_object_pose(
        &mut self,
        index: usize,
        x: f64,
        y: f64,
        yaw: f64,
    ) -> Result<(), SourceError> {
        let _ = (index, x, y, yaw);
        Err(SourceError::Unsupported {
            source_name: self.name(),
            action: "move objects",
        })
    }

    /// Releases the device.
    fn stop(&mut self) {}
}
