//! The payloads. All are `#[repr(C)]`, hold no pointers, and flatten geometry to arrays; use
//! [`crate::convert`] to get nalgebra types back inside a process.

use crate::text::FixedStr;
use crate::trace::{Stage, Trace};
use core::mem::MaybeUninit;
use iceoryx2::prelude::*;

/// Largest frame width a [`RgbdFrame`] can hold.
pub const FRAME_MAX_WIDTH: usize = 640;
/// Largest frame height a [`RgbdFrame`] can hold.
pub const FRAME_MAX_HEIGHT: usize = 480;
/// Pixel capacity of a [`RgbdFrame`].
pub const FRAME_MAX_PIXELS: usize = FRAME_MAX_WIDTH * FRAME_MAX_HEIGHT;
/// Capacity of an [`Embedding`]: room for ViT-S (384) up to ViT-L (1024).
pub const EMBEDDING_MAX_DIM: usize = 1024;

/// A rigid transform flattened for shared memory: translation in metres and a unit
/// quaternion `[x, y, z, w]`. Which frames it maps between is said by the field holding it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct Pose {
    /// Translation, metres.
    pub translation: [f64; 3],
    /// Rotation as a unit quaternion, `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        translation: [0.0; 3],
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };
}

/// Pinhole intrinsics in pixels.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

/// One RGB-D frame from the wrist camera, depth registered to colour.
///
/// About 1.5 MB: never build one on the stack; fill it in a loaned sample with
/// [`RgbdFrame::init_in_place`].
#[repr(C)]
#[derive(Debug, ZeroCopySend)]
pub struct RgbdFrame {
    /// Sequence number and stage stamps.
    pub trace: Trace,
    /// Actual width in pixels (<= [`FRAME_MAX_WIDTH`]).
    pub width: u32,
    /// Actual height in pixels (<= [`FRAME_MAX_HEIGHT`]).
    pub height: u32,
    /// Colour/depth intrinsics.
    pub intrinsics: Intrinsics,
    /// Metres per depth unit (0.001 for millimetres).
    pub depth_scale: f64,
    /// World-from-camera pose at capture (from the robot state the frame was taken at).
    pub world_from_camera: Pose,
    /// World-from-end-effector pose at capture.
    pub world_from_ee: Pose,
    /// Sequence number of the robot state the poses came from (0 if none).
    pub robot_state_seq: u64,
    /// RGB8, row-major, `width * height * 3` bytes used.
    pub rgb: [u8; FRAME_MAX_PIXELS * 3],
    /// Depth in units of `depth_scale`, row-major, `width * height` used; 0 = no reading.
    pub depth: [u16; FRAME_MAX_PIXELS],
}

impl RgbdFrame {
    /// Writes the header fields of a frame into loaned, uninitialised memory and returns it
    /// ready for the pixels to be written in place. The pixel arrays are left as they are.
    ///
    /// The pixel arrays are plain integers, and iceoryx2 hands out chunks of shared memory that
    /// the OS zero-filled when the segment was created and earlier samples overwrote, so every
    /// byte is initialised; skipping the 1.5 MB memset is the point of loaning in place.
    pub fn init_in_place(slot: &mut MaybeUninit<RgbdFrame>, seq: u64) -> &mut RgbdFrame {
        let p = slot.as_mut_ptr();
        // SAFETY: we write every non-pixel field through raw pointers before forming a
        // reference; the pixel fields are integer arrays whose bytes are initialised (above).
        unsafe {
            (&raw mut (*p).trace).write(Trace::new(seq));
            (&raw mut (*p).width).write(0);
            (&raw mut (*p).height).write(0);
            (&raw mut (*p).intrinsics).write(Intrinsics::default());
            (&raw mut (*p).depth_scale).write(0.001);
            (&raw mut (*p).world_from_camera).write(Pose::IDENTITY);
            (&raw mut (*p).world_from_ee).write(Pose::IDENTITY);
            (&raw mut (*p).robot_state_seq).write(0);
            slot.assume_init_mut()
        }
    }

    /// Number of used pixels.
    pub fn pixels(&self) -> usize {
        (self.width as usize * self.height as usize).min(FRAME_MAX_PIXELS)
    }

    /// The used part of the colour buffer.
    pub fn rgb(&self) -> &[u8] {
        &self.rgb[..self.pixels() * 3]
    }

    /// The used part of the depth buffer.
    pub fn depth(&self) -> &[u16] {
        &self.depth[..self.pixels()]
    }
}

/// What the controller is doing.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
pub enum ControlMode {
    /// Commanding zero velocity.
    #[default]
    Idle = 0,
    /// Following external twist commands.
    Velocity = 1,
    /// Moving to a goal pose (scripted motion).
    GoToPose = 2,
    /// Visual servoing on alignment estimates.
    Servo = 3,
    /// Replaying a demonstration trajectory.
    Replay = 4,
    /// Stopped by the watchdog: inputs went stale.
    WatchdogStop = 5,
}

/// Robot state published by the control process every control cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
pub struct RobotState {
    /// Sequence number and stamps (`Captured` = when the state was read from the robot).
    pub trace: Trace,
    /// World-from-end-effector pose.
    pub world_from_ee: Pose,
    /// End-effector-from-camera pose (the hand-eye extrinsic), so consumers need no config.
    pub ee_from_camera: Pose,
    /// Measured end-effector twist `[vx, vy, vz, wx, wy, wz]` in the end-effector frame.
    pub ee_twist: [f64; 6],
    /// Gripper opening state, 0 = open, 1 = closed.
    pub gripper: f32,
    /// Last commanded gripper value.
    pub gripper_command: f32,
    /// What the controller is doing.
    pub mode: ControlMode,
    /// Id of the current servo/replay job (0 = none), echoing the command that started it.
    pub job_id: u64,
    /// Kind of the command that started that job (`None` before the first): what the job
    /// is whatever `mode` says of the moment (a servo and a velocity job whose inputs went
    /// stale both read `WatchdogStop`).
    pub job_kind: CommandKind,
    /// Progress of the job, see [`JobState`].
    pub job_state: JobState,
    /// Servo: number of estimates applied; replay: samples played.
    pub job_steps: u32,
    /// Why the job failed, once `job_state` is `Failed` (`None` otherwise).
    pub job_failure: JobFailure,
    /// Trace of the alignment estimate the loop is servoing on (the frame's trace as
    /// perception forwarded it), stamped `ControlReceived` when the loop took it and
    /// `Commanded` when the first command using it went to the robot; all zero when none.
    /// Repeated in every state so a profiler that samples states sees every estimate.
    pub applied: Trace,
}

/// Progress of a servo or replay job.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
pub enum JobState {
    /// No job.
    #[default]
    None = 0,
    /// Running.
    Running = 1,
    /// Finished successfully (servo converged / replay done).
    Done = 2,
    /// Ended without success; the arm is at rest.
    Failed = 3,
    /// A servo ended at rest after `control.servo.settle_estimates` refined estimates in a
    /// row asked for almost no motion, none confident enough to claim convergence (another
    /// object of the class): the
    /// best alignment the features give, unverified. The task may go on to the replay and
    /// says it was unverified; a consumer that knows only `Done` treats it as not done.
    Settled = 4,
}

impl JobState {
    /// Whether the job ended and what follows may run: `Done`, or a servo `Settled`.
    pub fn went_through(self) -> bool {
        matches!(self, Self::Done | Self::Settled)
    }

    /// Whether the job has ended, one way or another.
    pub fn ended(self) -> bool {
        matches!(self, Self::Done | Self::Failed | Self::Settled)
    }
}

/// Why a job ended `Failed`: a code rather than text, so the 500 Hz state stays small and the
/// loop never formats; [`JobFailure::reason`] gives the sentence logs and operators see.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
pub enum JobFailure {
    /// Not failed.
    #[default]
    None = 0,
    /// A shutdown began while the job ran.
    Shutdown = 1,
    /// A go-to-pose did not arrive within its time limit.
    GotoTimeout = 2,
    /// A servo did not converge within its time limit.
    ServoTimeout = 3,
    /// A servo did not converge within its estimate limit.
    ServoMaxSteps = 4,
    /// The arm rested at the estimates' target without a confident estimate.
    Stalled = 5,
    /// Refined estimates kept coming, none confident enough.
    Unsure = 6,
    /// Every estimate was invalid.
    Blind = 7,
    /// Every estimate asked for a move over the correction limit.
    OutOfReach = 8,
    /// Every estimate put the target outside the workspace.
    OutsideWorkspace = 9,
    /// A replay's trajectory file could not be loaded.
    ReplayFile = 10,
    /// A replay's trajectory was over the sample limit.
    ReplayTooLong = 11,
    /// The replay loader thread had stopped.
    ReplayLoaderGone = 12,
    /// Too many replay requests at once.
    ReplayBusy = 13,
}

impl JobFailure {
    /// The rule's short name, for tables and counts (`unsure`, `blind`, ...).
    pub fn name(self) -> &'static str {
        match self {
            JobFailure::None => "none",
            JobFailure::Shutdown => "shutdown",
            JobFailure::GotoTimeout | JobFailure::ServoTimeout => "timeout",
            JobFailure::ServoMaxSteps => "max steps",
            JobFailure::Stalled => "stalled",
            JobFailure::Unsure => "unsure",
            JobFailure::Blind => "blind",
            JobFailure::OutOfReach => "out of reach",
            JobFailure::OutsideWorkspace => "outside the workspace",
            JobFailure::ReplayFile => "trajectory file",
            JobFailure::ReplayTooLong => "trajectory too long",
            JobFailure::ReplayLoaderGone => "loader gone",
            JobFailure::ReplayBusy => "replay busy",
        }
    }

    /// What happened and which setting governs it, in a sentence.
    pub fn reason(self) -> &'static str {
        match self {
            JobFailure::None => "not failed",
            JobFailure::Shutdown => "interrupted by shutdown",
            JobFailure::GotoTimeout => "did not reach the pose within control.goto.timeout_s",
            JobFailure::ServoTimeout => "not converged within control.servo.timeout_s",
            JobFailure::ServoMaxSteps => "not converged within control.servo.max_steps",
            JobFailure::Stalled => {
                "stalled: the arm rested at the estimates' target for control.servo.stall_s \
                 but no estimate was confident enough to claim convergence"
            }
            JobFailure::Unsure => {
                "unsure: refined estimates came for control.servo.unsure_s and none was \
                 confident enough to converge on"
            }
            JobFailure::Blind => {
                "blind: every estimate for control.servo.blind_s was invalid (too few matches \
                 or no object above the table: is the object in view?)"
            }
            JobFailure::OutOfReach => {
                "out of reach: for control.servo.blind_s every estimate asked for a move larger \
                 than control.servo.max_correction_m (the object far from the demo's start \
                 pose, or wrong matches)"
            }
            JobFailure::OutsideWorkspace => {
                "outside the workspace: for control.servo.blind_s every estimate put the target \
                 outside the arm's workspace box (the object beyond the arm's reach)"
            }
            JobFailure::ReplayFile => "the trajectory file could not be loaded (see log)",
            JobFailure::ReplayTooLong => "the trajectory is longer than control.replay_max_samples",
            JobFailure::ReplayLoaderGone => "the trajectory loader thread stopped",
            JobFailure::ReplayBusy => "too many replay requests at once",
        }
    }
}

impl std::fmt::Display for JobFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.reason())
    }
}

/// A velocity command for the end effector.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
pub struct TwistCommand {
    /// Sequence number and stamps.
    pub trace: Trace,
    /// `[vx, vy, vz, wx, wy, wz]` in the end-effector frame, m/s and rad/s.
    pub twist: [f64; 6],
    /// Gripper command, 0 = open, 1 = closed.
    pub gripper: f32,
}

impl TwistCommand {
    /// Command number `seq`, stamped as published now.
    pub fn now(seq: u64, twist: [f64; 6], gripper: f32) -> Self {
        let mut trace = Trace::new(seq);
        trace.stamp(Stage::Published);
        Self {
            trace,
            twist,
            gripper,
        }
    }
}

/// Why an alignment estimate is not valid.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
pub enum EstimateStatus {
    /// A usable transform.
    #[default]
    Valid = 0,
    /// No goal set.
    NoGoal = 1,
    /// Too few correspondences survived.
    TooFewMatches = 2,
    /// Degenerate geometry (collinear points, no depth).
    Degenerate = 3,
    /// The model failed on this frame.
    InferenceFailed = 4,
}

/// Perception's answer for one live frame: how the camera must move to see what the
/// bottleneck image saw.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
pub struct AlignmentEstimate {
    /// Copied from the frame's trace, then stamped `Processed` / `ResultPublished`.
    pub trace: Trace,
    /// Goal (demonstration) id this estimate aligns to.
    pub goal_id: u64,
    /// Whether `camera_delta` may be used, and if not, why.
    pub status: EstimateStatus,
    /// Pose of the bottleneck camera in the live camera frame at capture: moving the camera
    /// by this transform aligns the views.
    pub camera_delta: Pose,
    /// World-from-camera at capture of the live frame (so control can form a world target).
    pub world_from_camera: Pose,
    /// Mean 3D distance of inlier pairs after the fit, metres.
    pub residual_m: f32,
    /// Inlier pairs of the fit.
    pub inliers: u32,
    /// Pairs that entered the fit.
    pub pairs: u32,
    /// Refinement stage that produced it (0 = coarse patch matching, higher = finer).
    pub stage: u32,
    /// Confidence in `[0, 1]` that the estimate is right.
    pub confidence: f32,
}

/// The global (CLS) embedding of one live frame, for retrieval.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
pub struct Embedding {
    /// Copied from the frame's trace.
    pub trace: Trace,
    /// First 8 bytes of the prepared model's sha256 (big-endian): embeddings from different
    /// models must never be compared.
    pub model_tag: u64,
    /// Used length of `values`.
    pub dim: u32,
    /// What was embedded: embeddings of different kinds must never be compared either.
    pub kind: EmbeddingKind,
    /// L2-normalised embedding.
    pub values: [f32; EMBEDDING_MAX_DIM],
}

impl Default for Embedding {
    fn default() -> Self {
        Self {
            trace: Trace::default(),
            model_tag: 0,
            dim: 0,
            kind: EmbeddingKind::default(),
            values: [0.0; EMBEDDING_MAX_DIM],
        }
    }
}

/// What a retrieval [`Embedding`] embeds (perception_proc::object_crop computes each).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, ZeroCopySend)]
pub enum EmbeddingKind {
    /// The CLS token of the whole (centre-square) frame.
    #[default]
    Whole = 0,
    /// The CLS token of a square crop around the object (depth above the support plane),
    /// re-imaged at the model's input size.
    ObjectCrop = 1,
    /// The mean of the object's patch descriptors in that crop (the patches above the
    /// support plane), L2-normalised.
    ObjectPatches = 2,
    /// Those patch descriptors as a set, with the crop's CLS as its first row (their row
    /// length, then the rows), compared by gist and part by part
    /// (perception_proc::patch_sets). Longer than an [`Embedding`] holds: computed where
    /// it is compared, never published.
    ObjectPatchSet = 3,
    /// That crop's patch mean ([`EmbeddingKind::ObjectPatches`]) plus its CLS token
    /// ([`EmbeddingKind::ObjectCrop`]), L2-normalised: the object's parts and the crop's
    /// gist in one vector.
    ObjectPatchesCls = 4,
}

impl EmbeddingKind {
    /// Every kind.
    pub const ALL: [EmbeddingKind; 5] = [
        Self::Whole,
        Self::ObjectCrop,
        Self::ObjectPatches,
        Self::ObjectPatchSet,
        Self::ObjectPatchesCls,
    ];

    /// A short stable name (file names, logs, JSON).
    pub fn name(self) -> &'static str {
        match self {
            Self::Whole => "whole",
            Self::ObjectCrop => "crop",
            Self::ObjectPatches => "crop-patches",
            Self::ObjectPatchSet => "crop-patch-set",
            Self::ObjectPatchesCls => "crop-patches-cls",
        }
    }

    /// Whether it is made of the crop's object patches (and so falls back without them).
    pub fn needs_patches(self) -> bool {
        matches!(
            self,
            Self::ObjectPatches | Self::ObjectPatchSet | Self::ObjectPatchesCls
        )
    }

    /// The kind an [`Embedding`] payload carries for this one: itself, or for a patch set
    /// (longer than a payload holds) its patches' mean.
    pub fn published(self) -> Self {
        match self {
            Self::ObjectPatchSet => Self::ObjectPatches,
            kind => kind,
        }
    }
}

impl Embedding {
    /// The used values.
    pub fn as_slice(&self) -> &[f32] {
        &self.values[..(self.dim as usize).min(EMBEDDING_MAX_DIM)]
    }
}

/// Life-cycle state a process reports in its heartbeat.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
pub enum ProcessState {
    /// Starting up (loading models, opening services).
    #[default]
    Starting = 0,
    /// Doing its job.
    Running = 1,
    /// Running but not able to do its job (e.g. camera stalled); `detail` says why.
    Degraded = 2,
    /// Shutting down.
    Stopping = 3,
}

/// Timing of a periodic loop, as reported in heartbeats.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
pub struct LoopTiming {
    /// Target period, ns.
    pub period_ns: u64,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles that started later than one full period after their deadline.
    pub missed_deadlines: u64,
    /// Median absolute period error, ns.
    pub jitter_p50_ns: u64,
    /// 99th percentile absolute period error, ns.
    pub jitter_p99_ns: u64,
    /// Largest absolute period error, ns.
    pub jitter_max_ns: u64,
}

/// Liveness and health of one process, published about 10 times a second.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
pub struct Heartbeat {
    /// Sequence number and the send stamp.
    pub trace: Trace,
    /// Process name as configured ("camera", "perception", "control").
    pub process: FixedStr<32>,
    /// OS process id.
    pub pid: u32,
    /// Life-cycle state.
    pub state: ProcessState,
    /// The process's main output rate over the last second, Hz.
    pub rate_hz: f32,
    /// Loop timing (control process; zero elsewhere).
    pub timing: LoopTiming,
    /// A short human-readable status line.
    pub detail: FixedStr<96>,
}

/// What the supervisor (or a tool) asks a process to do.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
pub enum CommandKind {
    /// Nothing; ignored.
    #[default]
    None = 0,
    /// Control: command zero velocity now and drop any job.
    Halt = 1,
    /// Control: move to `pose` (world-from-ee) with the scripted go-to-pose law.
    GoToPose = 2,
    /// Control: servo on alignment estimates for goal `arg`; `mode` picks 4-DOF or 6-DOF.
    StartServo = 3,
    /// Control: replay the trajectory file at `path`.
    StartReplay = 4,
    /// Perception: align to the demonstration in folder `path`, goal id `arg`.
    SetGoal = 5,
    /// Perception: stop aligning.
    ClearGoal = 6,
    /// Camera (simulator): place object number `arg` at `pose` (world frame).
    SetObjectPose = 7,
    /// Control (simulator): teleport the arm to `pose` and zero its velocity.
    ResetArm = 8,
    /// Every process: exit cleanly.
    Shutdown = 9,
    /// Control: follow external twist commands.
    VelocityMode = 10,
}

/// A command addressed to one process (or all, with an empty `target`).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
pub struct SupervisorCommand {
    /// Sequence number and stamps.
    pub trace: Trace,
    /// Process name the command is for; empty = everyone.
    pub target: FixedStr<32>,
    /// What to do.
    pub kind: CommandKind,
    /// Integer argument (goal id, object index, alignment DOF...), see [`CommandKind`].
    pub arg: u64,
    /// Second integer argument (e.g. 4 or 6 for the alignment mode).
    pub mode: u32,
    /// Pose argument.
    pub pose: Pose,
    /// Path argument (demo folder, trajectory file).
    pub path: FixedStr<256>,
}

impl SupervisorCommand {
    /// A command of `kind` for `target` with everything else default.
    pub fn new(target: &str, kind: CommandKind) -> Self {
        Self {
            target: FixedStr::new(target),
            kind,
            ..Self::default()
        }
    }

    /// Whether the process called `name` should act on it.
    pub fn is_for(&self, name: &str) -> bool {
        self.target.is_empty() || self.target.as_str() == name
    }
}
