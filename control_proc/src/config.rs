//! The `[control]` table of `dinobot.toml` and the `[arm]` table of the simulator scene file,
//! both read with `deny_unknown_fields` so a typo is an error, not a silent default.

use motion::Limits;
use motion::geometry::pose_from_xyz_rpy_deg;
use nalgebra::{Isometry3, Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Why the configuration could not be used: every process's one config error.
pub use node::config::ConfigError;

/// A pose in a TOML file: position in metres, roll/pitch/yaw in degrees (`Rz Ry Rx`).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PoseSpec {
    /// Position, metres.
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw, degrees.
    pub rpy_deg: [f64; 3],
}

impl PoseSpec {
    /// As an isometry.
    pub fn isometry(&self) -> Isometry3<f64> {
        pose_from_xyz_rpy_deg(self.xyz, self.rpy_deg)
    }
}

/// The hand-eye calibration (`[control] ee_from_camera`): end-effector-from-camera, the
/// translation in metres and the rotation in exactly one of three forms, as calibration
/// tools print it:
///
/// ```toml
/// ee_from_camera = { xyz = [0.0, 0.06, -0.10], rpy_deg = [0.0, 0.0, 0.0] }
/// ee_from_camera = { xyz = [0.0, 0.06, -0.10], quat_xyzw = [0.0, 0.0, 0.0, 1.0] }
/// ee_from_camera = { xyz = [0.0, 0.06, -0.10], rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]] }
/// ```
///
/// A matrix must be a proper rotation (orthonormal rows, determinant +1) and a quaternion of
/// unit length, both to [`HAND_EYE_TOLERANCE`]: a reflection or a scaled matrix from a bad
/// calibration would silently mirror or shrink every alignment target.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HandEyeSpec {
    /// Translation, metres.
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw, degrees (`Rz Ry Rx`).
    pub rpy_deg: Option<[f64; 3]>,
    /// Unit quaternion `[x, y, z, w]`.
    pub quat_xyzw: Option<[f64; 4]>,
    /// Rotation matrix, row by row.
    pub rotation: Option<[[f64; 3]; 3]>,
}

/// How far a configured rotation may be from orthonormal / unit length.
pub const HAND_EYE_TOLERANCE: f64 = 1e-6;

impl HandEyeSpec {
    /// The extrinsic, or why it is not one; `path` and `field` name it in the error.
    pub fn isometry(&self, path: &Path, field: &str) -> Result<Isometry3<f64>, ConfigError> {
        let invalid = |message: String| ConfigError::invalid(path, field, message);
        if !self.xyz.iter().all(|v| v.is_finite()) {
            return Err(invalid(format!("xyz must be finite, got {:?}", self.xyz)));
        }
        let rotation = match (self.rpy_deg, self.quat_xyzw, self.rotation) {
            (Some(rpy), None, None) => {
                if !rpy.iter().all(|v| v.is_finite()) {
                    return Err(invalid(format!("rpy_deg must be finite, got {rpy:?}")));
                }
                pose_from_xyz_rpy_deg(self.xyz, rpy).rotation
            }
            (None, Some(q), None) => unit_quaternion(q).map_err(invalid)?,
            (None, None, Some(m)) => proper_rotation(m).map_err(invalid)?,
            _ => {
                return Err(invalid(
                    "needs exactly one of rpy_deg, quat_xyzw or rotation".into(),
                ));
            }
        };
        Ok(Isometry3::from_parts(
            Vector3::from(self.xyz).into(),
            rotation,
        ))
    }
}

/// A quaternion `[x, y, z, w]` of unit length.
fn unit_quaternion(q: [f64; 4]) -> Result<UnitQuaternion<f64>, String> {
    let [x, y, z, w] = q;
    let norm = (x * x + y * y + z * z + w * w).sqrt();
    if !(norm.is_finite() && (norm - 1.0).abs() <= HAND_EYE_TOLERANCE) {
        return Err(format!(
            "quat_xyzw {q:?} has length {norm}, not 1: not a rotation"
        ));
    }
    Ok(UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)))
}

/// A row-major matrix that is a proper rotation.
fn proper_rotation(rows: [[f64; 3]; 3]) -> Result<UnitQuaternion<f64>, String> {
    let m = Matrix3::from_fn(|r, c| rows[r][c]);
    if !m.iter().all(|v| v.is_finite()) {
        return Err(format!("rotation {rows:?} must be finite"));
    }
    let off = (m.transpose() * m - Matrix3::identity()).abs().max();
    if off > HAND_EYE_TOLERANCE {
        return Err(format!(
            "rotation {rows:?} is not orthonormal (R^T R differs from I by {off:.2e})"
        ));
    }
    let det = m.determinant();
    if det < 0.0 {
        return Err(format!(
            "rotation {rows:?} has determinant {det:.6}: a reflection, not a rotation              (a camera axis flipped in the calibration?)"
        ));
    }
    Ok(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(m),
    ))
}

/// The arm's box: the ee origin stays within `min..max` (world metres).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceSpec {
    /// Lower corner.
    pub min: [f64; 3],
    /// Upper corner.
    pub max: [f64; 3],
}

/// Speed and acceleration limits in the scene's units (metres, degrees, seconds).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LimitSpec {
    /// Linear speed, m/s.
    pub linear_mps: f64,
    /// Angular speed, deg/s.
    pub angular_dps: f64,
    /// Linear acceleration, m/s^2.
    #[serde(default = "default_linear_accel")]
    pub linear_accel_mps2: f64,
    /// Angular acceleration, deg/s^2.
    #[serde(default = "default_angular_accel")]
    pub angular_accel_dps2: f64,
}

fn default_linear_accel() -> f64 {
    1.0
}

fn default_angular_accel() -> f64 {
    360.0
}

/// The arm of the simulator scene (`[arm]` in the scene file):
///
/// ```toml
/// [arm]
/// start_pose = { xyz = [0.0, 0.0, 0.43], rpy_deg = [180.0, 0.0, 0.0] }
/// ee_from_camera = { xyz = [0.0, 0.06, 0.0], rpy_deg = [0.0, 0.0, 0.0] }
/// workspace = { min = [-0.45, -0.35, 0.12], max = [0.45, 0.35, 0.60] }
/// limits = { linear_mps = 0.25, angular_dps = 60.0, linear_accel_mps2 = 1.0, angular_accel_dps2 = 360.0 }
/// gripper_speed = 2.0   # strokes per second (optional)
/// ```
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ArmParams {
    /// World-from-ee pose the arm starts at.
    pub start_pose: PoseSpec,
    /// End-effector-from-camera extrinsic (identity = camera looking along ee z).
    pub ee_from_camera: PoseSpec,
    /// The box the ee origin must stay in.
    pub workspace: WorkspaceSpec,
    /// Speed and acceleration limits.
    pub limits: LimitSpec,
    /// Gripper speed in strokes per second (1 = open to closed in one second).
    #[serde(default = "default_gripper_speed")]
    pub gripper_speed: f64,
}

fn default_gripper_speed() -> f64 {
    2.0
}

impl ArmParams {
    /// The limits in SI units.
    pub fn limits(&self) -> Limits {
        Limits {
            linear_speed: self.limits.linear_mps,
            angular_speed: self.limits.angular_dps.to_radians(),
            linear_accel: self.limits.linear_accel_mps2,
            angular_accel: self.limits.angular_accel_dps2.to_radians(),
            workspace_min: Vector3::from(self.workspace.min),
            workspace_max: Vector3::from(self.workspace.max),
        }
    }

    /// Checks ranges; `path` names the scene file in the error.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let invalid = |field: &str, message: String| ConfigError::invalid(path, field, message);
        let positive = [
            ("arm.limits.linear_mps", self.limits.linear_mps),
            ("arm.limits.angular_dps", self.limits.angular_dps),
            (
                "arm.limits.linear_accel_mps2",
                self.limits.linear_accel_mps2,
            ),
            (
                "arm.limits.angular_accel_dps2",
                self.limits.angular_accel_dps2,
            ),
            ("arm.gripper_speed", self.gripper_speed),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(
                    field,
                    format!("must be a positive number, got {v}"),
                ));
            }
        }
        for i in 0..3 {
            let (lo, hi) = (self.workspace.min[i], self.workspace.max[i]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(invalid(
                    "arm.workspace",
                    format!("axis {i}: need min < max, got {lo} and {hi}"),
                ));
            }
        }
        let poses = [
            ("arm.start_pose", &self.start_pose),
            ("arm.ee_from_camera", &self.ee_from_camera),
        ];
        for (field, pose) in poses {
            if !pose
                .xyz
                .iter()
                .chain(pose.rpy_deg.iter())
                .all(|v| v.is_finite())
            {
                return Err(invalid(field, "xyz and rpy_deg must be finite".into()));
            }
        }
        let start = Vector3::from(self.start_pose.xyz);
        if !self.limits().contains(&start) {
            return Err(invalid(
                "arm.start_pose",
                format!(
                    "xyz {:?} lies outside the workspace box {:?}..{:?}",
                    self.start_pose.xyz, self.workspace.min, self.workspace.max
                ),
            ));
        }
        Ok(())
    }
}

/// Gains and caps of the scripted go-to-pose law (`[control.goto]`).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GotoConfig {
    /// Proportional gain on position error, 1/s.
    pub gain_linear: f64,
    /// Proportional gain on rotation error, 1/s.
    pub gain_angular: f64,
    /// Speed cap, m/s (the arm's own limit still applies).
    pub max_linear_speed: f64,
    /// Angular speed cap, rad/s.
    pub max_angular_speed: f64,
    /// Position tolerance for Done, millimetres.
    pub tolerance_mm: f64,
    /// Rotation tolerance for Done, degrees.
    pub tolerance_deg: f64,
    /// How long the arm must stay within tolerance and slow, milliseconds.
    pub settle_ms: u64,
    /// Give up (Failed) after this long, seconds.
    pub timeout_s: f64,
}

impl Default for GotoConfig {
    fn default() -> Self {
        Self {
            gain_linear: 3.0,
            gain_angular: 3.0,
            max_linear_speed: 0.25,
            max_angular_speed: 1.0,
            tolerance_mm: 1.0,
            tolerance_deg: 0.5,
            settle_ms: 100,
            timeout_s: 30.0,
        }
    }
}

/// Visual servoing on alignment estimates (`[control.servo]`).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ServoConfig {
    /// Proportional gain on position error, 1/s.
    pub gain_linear: f64,
    /// Proportional gain on rotation error, 1/s.
    pub gain_angular: f64,
    /// Gain on position error while the latest estimate is refined and confident enough to
    /// converge on (`converge_min_stage`, `converge_min_confidence`), 1/s. Its target is
    /// fixed in the world (the capture-time pose times the correction), so a gain that
    /// closes the step within one perception period cannot chase its own latency: a
    /// near-deadbeat step leaves the next frame to confirm instead of to correct again.
    pub gain_refined_linear: f64,
    /// Gain on rotation error while the latest estimate is refined and confident, 1/s.
    pub gain_refined_angular: f64,
    /// Speed cap, m/s.
    pub max_linear_speed: f64,
    /// Angular speed cap, rad/s.
    pub max_angular_speed: f64,
    /// Estimates older than this (since perception published them) hold the arm, ms.
    pub estimate_timeout_ms: u64,
    /// How long a servo waits for its first estimate before the watchdog calls the
    /// estimates stale, ms. Perception first prepares the goal (the bottleneck's features)
    /// and runs the whole frame and the crop: 590-680 ms here after the servo started, more
    /// than `estimate_timeout_ms`, so a servo that was merely starting tripped the watchdog.
    /// The arm has no target meanwhile and stays at rest either way.
    pub first_estimate_timeout_ms: u64,
    /// Converged when an estimate's step is under this translation, millimetres...
    pub converge_mm: f64,
    /// ...and under this rotation, degrees...
    pub converge_deg: f64,
    /// ...and its fit residual is under this, millimetres.
    pub converge_residual_mm: f64,
    /// Estimates asking for a larger move than this are ignored as outliers, metres.
    /// Perception asks for at most 0.25 m of camera motion per matched estimate
    /// (`perception_proc::align::MATCH_MAX_STEP_M`), so a far object is closed in steps:
    /// keep this above that plus the camera's lever under a turn.
    pub max_correction_m: f64,
    /// Estimates below this confidence are ignored.
    pub min_confidence: f32,
    /// Only estimates from this refinement stage on may declare convergence (0: coarse
    /// patch matching, whose dead zone reads small motions as zero; 1+: refined). Coarse
    /// estimates still move the arm.
    pub converge_min_stage: u32,
    /// Only estimates at least this confident may declare convergence. Measured in
    /// `supervisor bench alignment --closed-loop`: every wrong claim came from a dense-stage
    /// estimate settled in a local minimum on another object of the class (confidence
    /// 0.56-0.60), every right same-object claim from the photometric stage (>= 0.98); below
    /// the gate the servo keeps correcting and ends as a failure at rest, never as a claim.
    pub converge_min_confidence: f32,
    /// A confident refined estimate asking for less than this move (millimetres)...
    pub converge_from_mm: f64,
    /// ...and this turn (degrees) ends the servo once the arm rests within `converge_mm` /
    /// `converge_deg` of its target: that estimate's remaining motion is then below those
    /// thresholds, with no frame from the stopped arm to wait for. Equal to `converge_mm` /
    /// `converge_deg`, every claim rests on an estimate asking for less than those.
    pub converge_from_deg: f64,
    /// Failed when not converged after this long, seconds.
    pub timeout_s: f64,
    /// Failed when not converged after this many estimates.
    pub max_steps: u32,
    /// Failed when the arm has rested at the estimates' target this long, seconds, with
    /// fresh estimates arriving all along and none claiming convergence (0: never). Another
    /// object of the class leaves every estimate at the target under
    /// `converge_min_confidence` (0.37-0.58 measured); waiting on for `timeout_s` only spends
    /// perception's CPU on frames of an arm at rest. Stale estimates restart the count: a
    /// perception restart is not a stall.
    pub stall_s: f64,
    /// Failed when refined estimates (stage >= `converge_min_stage`) have kept coming for
    /// this long, seconds, without one confident enough to converge on (0: never). A
    /// confident one restarts the count, and so do stale estimates. The stall rule needs
    /// the arm to rest on one target; on another object of the class the unsure estimates
    /// often wander instead (the arm hunting between 2 and 27 degrees of yaw until
    /// `timeout_s`). In the closed-loop bench (`endings:` line) no claim came after more
    /// than 2.0 s of unsure estimates in a row (four runs, quiet); 5 s leaves room for a
    /// loaded CPU's slower frames.
    pub unsure_s: f64,
    /// Failed when perception has answered for this long, seconds, with every estimate
    /// invalid (too few matches, no foreground: the object is out of view) (0: never). A
    /// valid estimate restarts the count; no answers at all are the watchdog's and
    /// `timeout_s`'s to handle (a perception restart is not blindness). In the closed-loop
    /// bench every start that never got an estimate saw under a quarter of the object.
    /// Estimates that all ask for a move beyond `max_correction_m` (ignored as outliers)
    /// end the servo after this long too, as out of reach, and so do estimates that all put
    /// the target outside the arm's workspace box (the arm meanwhile rests clamped at it).
    pub blind_s: f64,
}

/// What an applied estimate does to the `unsure_s` count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnsureCount {
    /// Confident enough to converge on: the count starts over.
    Restart,
    /// Refined but not confident: the count runs (starting now if it had not).
    Run,
    /// Coarse: says nothing about confidence at the target, the count is left as it is.
    Keep,
}

impl ServoConfig {
    /// Whether an estimate is refined and confident enough to converge on (and so to be
    /// servoed on with the refined gains), whatever motion it asks for.
    pub fn may_converge_on(&self, stage: u32, confidence: f32) -> bool {
        stage >= self.converge_min_stage && confidence >= self.converge_min_confidence
    }

    /// What an estimate of `stage` and `confidence` does to the `unsure_s` count.
    pub fn unsure_count(&self, stage: u32, confidence: f32) -> UnsureCount {
        if self.may_converge_on(stage, confidence) {
            UnsureCount::Restart
        } else if stage >= self.converge_min_stage {
            UnsureCount::Run
        } else {
            UnsureCount::Keep
        }
    }

    /// Whether an accepted estimate ends the servo once the arm rests at its target (see
    /// [`Self::at_target`]): as [`Self::claims_convergence`], with the move it may ask for
    /// widened to `converge_from_mm` / `converge_from_deg`.
    pub fn claims_convergence_at_target(
        &self,
        stage: u32,
        confidence: f32,
        step_m: f64,
        step_rad: f64,
        residual_m: f64,
    ) -> bool {
        let (mm, deg) = (
            self.converge_from_mm.max(self.converge_mm),
            self.converge_from_deg.max(self.converge_deg),
        );
        self.claims_within(stage, confidence, (step_m, step_rad), residual_m, (mm, deg))
    }

    /// The claim with the move it may ask for bounded by `(mm, deg)`.
    fn claims_within(
        &self,
        stage: u32,
        confidence: f32,
        (step_m, step_rad): (f64, f64),
        residual_m: f64,
        (mm, deg): (f64, f64),
    ) -> bool {
        self.may_converge_on(stage, confidence)
            && step_m * 1e3 < mm
            && step_rad.to_degrees() < deg
            && residual_m * 1e3 < self.converge_residual_mm
    }

    /// Whether the arm at `current` is within `converge_mm` / `converge_deg` of `target`.
    pub fn at_target(&self, current: &Isometry3<f64>, target: &Isometry3<f64>) -> bool {
        let (lin, ang) = motion::geometry::pose_error(current, target);
        lin.norm() * 1e3 < self.converge_mm && ang.norm().to_degrees() < self.converge_deg
    }

    /// Whether an accepted estimate ends the servo: refined enough, confident enough, and
    /// asking for a move (`step_m`, `step_rad`, of the end effector) and leaving a fit
    /// residual under the thresholds. The one definition the controller and the benches use.
    pub fn claims_convergence(
        &self,
        stage: u32,
        confidence: f32,
        step_m: f64,
        step_rad: f64,
        residual_m: f64,
    ) -> bool {
        let limits = (self.converge_mm, self.converge_deg);
        self.claims_within(stage, confidence, (step_m, step_rad), residual_m, limits)
    }
}

impl Default for ServoConfig {
    fn default() -> Self {
        Self {
            gain_linear: 1.5,
            gain_angular: 1.5,
            gain_refined_linear: 8.0,
            gain_refined_angular: 8.0,
            max_linear_speed: 0.1,
            max_angular_speed: 0.6,
            estimate_timeout_ms: 500,
            first_estimate_timeout_ms: 3000,
            converge_mm: 3.0,
            converge_deg: 2.0,
            converge_residual_mm: 10.0,
            max_correction_m: 0.3,
            min_confidence: 0.0,
            converge_min_stage: 1,
            converge_min_confidence: 0.9,
            converge_from_mm: 3.0,
            converge_from_deg: 2.0,
            timeout_s: 30.0,
            max_steps: 300,
            stall_s: 4.0,
            unsure_s: 5.0,
            blind_s: 5.0,
        }
    }
}

/// Where the `ros2` backend reads the tool's pose from (`[control.ros2] pose_source`).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// `geometry_msgs/msg/PoseStamped` on `pose_topic`, in `base_frame`.
    #[default]
    PoseStamped,
    /// The `/tf` tree (`tf2_msgs/msg/TFMessage` on `tf_topic`, and its static part on
    /// `tf_static_topic`): `base_frame` to `tool_frame`, through any chain of links.
    Tf,
}

/// The `ros2` robot backend (`[control.ros2]`): the arm behind an end-effector twist
/// interface (MoveIt Servo, or a vendor driver) on ROS 2, spoken in pure Rust.
///
/// ```toml
/// [control.ros2]
/// twist_topic = "/dinobot/twist"       # geometry_msgs/TwistStamped out, every cycle
/// tool_frame = "tool0"                 # the twist's header.frame_id: twists are in the tool frame
/// base_frame = "base_link"             # the world: poses are of the tool in this frame
/// pose_source = "pose_stamped"         # or "tf" (base_frame to tool_frame on /tf and /tf_static)
/// pose_topic = "/dinobot/tool_pose"    # geometry_msgs/PoseStamped in, pose_source = "pose_stamped"
/// tf_topic = "/tf"                     # tf2_msgs/TFMessage in, pose_source = "tf"
/// tf_static_topic = "/tf_static"
/// pose_timeout_ms = 50                 # an older pose (by its stamp) or none: zero twist, Degraded
/// gripper_command_topic = "/dinobot/gripper/command"   # std_msgs/Float64 out, 0 open..1 closed
/// gripper_state_topic = "/dinobot/gripper/state"       # std_msgs/Float64 in ("" = the command)
/// arm_reset_topic = ""                 # simulators only: ResetArm publishes the pose here
/// camera_frame = ""                    # set: the hand-eye calibration is tool_frame to this
///                                      # frame on /tf_static (or /tf), read at start-up
/// twist_qos = { reliability = "reliable", depth = 10 }   # MoveIt Servo's input profile
/// pose_qos = { reliability = "best_effort", depth = 5 }  # matches any writer
/// gripper_qos = { reliability = "reliable", depth = 10 }
/// ```
///
/// The DDS participant's domain and network are the shared `[ros2]` table (`ros2_io`).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// Where twists go.
    pub twist_topic: String,
    /// The frame twists are expressed in, and the pose's child frame.
    pub tool_frame: String,
    /// The frame poses are in (the world of the controller).
    pub base_frame: String,
    /// PoseStamped or tf.
    pub pose_source: PoseSource,
    /// The PoseStamped topic.
    pub pose_topic: String,
    /// The tf topic.
    pub tf_topic: String,
    /// The static tf topic.
    pub tf_static_topic: String,
    /// A pose older than this (by its header stamp, or not received for this long) stops
    /// the arm, ms; at most `control.watchdog_ms`.
    pub pose_timeout_ms: u64,
    /// Gripper command topic.
    pub gripper_command_topic: String,
    /// Gripper state topic; empty: the gripper is taken to be where it was commanded.
    pub gripper_state_topic: String,
    /// Simulators only: `ResetArm` publishes its pose (PoseStamped, base frame) here;
    /// empty: refused, as a real arm cannot teleport.
    pub arm_reset_topic: String,
    /// The camera's frame: when set, the hand-eye calibration is the transform from
    /// `tool_frame` to it on the tf tree (`tf_static_topic`, or `tf_topic`), waited for at
    /// start-up and checked to be a rotation; instead of `[control] ee_from_camera`.
    pub camera_frame: String,
    /// QoS of the twist topic.
    pub twist_qos: ros2_io::Qos,
    /// QoS of the pose (or tf) and gripper-state subscriptions.
    pub pose_qos: ros2_io::Qos,
    /// QoS of the gripper command and arm reset.
    pub gripper_qos: ros2_io::Qos,
}

impl Default for Ros2Config {
    fn default() -> Self {
        use ros2_io::topics;
        Self {
            twist_topic: topics::TWIST_COMMAND.into(),
            tool_frame: topics::TOOL_FRAME.into(),
            base_frame: topics::BASE_FRAME.into(),
            pose_source: PoseSource::PoseStamped,
            pose_topic: topics::TOOL_POSE.into(),
            tf_topic: topics::TF.into(),
            tf_static_topic: "/tf_static".into(),
            pose_timeout_ms: 50,
            gripper_command_topic: topics::GRIPPER_COMMAND.into(),
            gripper_state_topic: topics::GRIPPER_STATE.into(),
            arm_reset_topic: String::new(),
            camera_frame: String::new(),
            twist_qos: ros2_io::Qos::reliable(),
            pose_qos: ros2_io::Qos::sensor_data(),
            gripper_qos: ros2_io::Qos::reliable(),
        }
    }
}

impl Ros2Config {
    /// The topic the pose comes on.
    pub fn pose_input(&self) -> &str {
        match self.pose_source {
            PoseSource::PoseStamped => &self.pose_topic,
            PoseSource::Tf => &self.tf_topic,
        }
    }

    /// Checks names and limits; `watchdog_ms` bounds the pose timeout.
    pub fn validate(&self, path: &Path, watchdog_ms: u64) -> Result<(), ConfigError> {
        let invalid = |field: &str, message: String| ConfigError::invalid(path, field, message);
        let mut topics = vec![
            ("control.ros2.twist_topic", &self.twist_topic),
            (
                "control.ros2.gripper_command_topic",
                &self.gripper_command_topic,
            ),
        ];
        match self.pose_source {
            PoseSource::PoseStamped => topics.push(("control.ros2.pose_topic", &self.pose_topic)),
            PoseSource::Tf => {
                topics.push(("control.ros2.tf_topic", &self.tf_topic));
                topics.push(("control.ros2.tf_static_topic", &self.tf_static_topic));
            }
        }
        for (field, t) in [
            (
                "control.ros2.gripper_state_topic",
                &self.gripper_state_topic,
            ),
            ("control.ros2.arm_reset_topic", &self.arm_reset_topic),
        ] {
            if !t.is_empty() {
                topics.push((field, t));
            }
        }
        for (field, topic) in topics {
            if !topic.starts_with('/') || topic.contains(char::is_whitespace) {
                return Err(invalid(
                    field,
                    format!("`{topic}` is not an absolute ROS 2 topic name (`/name/...`)"),
                ));
            }
        }
        for (field, frame) in [
            ("control.ros2.tool_frame", &self.tool_frame),
            ("control.ros2.base_frame", &self.base_frame),
        ] {
            if frame.is_empty() {
                return Err(invalid(field, "must name a frame".into()));
            }
        }
        if self.camera_frame == self.tool_frame {
            return Err(invalid(
                "control.ros2.camera_frame",
                "must differ from tool_frame".into(),
            ));
        }
        if self.tool_frame == self.base_frame {
            return Err(invalid(
                "control.ros2.tool_frame",
                "must differ from base_frame".into(),
            ));
        }
        if self.pose_timeout_ms == 0 || self.pose_timeout_ms > watchdog_ms {
            return Err(invalid(
                "control.ros2.pose_timeout_ms",
                format!(
                    "must be 1..=control.watchdog_ms ({watchdog_ms}), got {}: a lost robot \
                     must stop the arm within one watchdog period",
                    self.pose_timeout_ms
                ),
            ));
        }
        for (field, q) in [
            ("control.ros2.twist_qos", &self.twist_qos),
            ("control.ros2.pose_qos", &self.pose_qos),
            ("control.ros2.gripper_qos", &self.gripper_qos),
        ] {
            q.check().map_err(|e| invalid(field, e))?;
        }
        Ok(())
    }
}

/// The `[control]` table.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Robot backend: `"sim"` (the simulator's arm, in-process) or `"ros2"` (an arm taking
    /// end-effector twists over ROS 2, `[control.ros2]`).
    pub backend: String,
    /// Loop rate, Hz (100..=2000; 500 default, 1000 for a stiffer loop).
    pub rate_hz: f64,
    /// Twist commands older than this stop the arm (velocity mode), ms.
    pub watchdog_ms: u64,
    /// SCHED_FIFO priority to request (1..=99); 0 = stay on the normal scheduler.
    pub sched_fifo_priority: i32,
    /// Lock all memory (mlockall) so the loop never page-faults.
    pub lock_memory: bool,
    /// Pin the loop thread to this CPU core.
    pub cpu: Option<usize>,
    /// Wake this long before each deadline and spin to it, us (0 = sleep only): it takes
    /// the timer's wake-up latency out of the period error for about that much CPU per cycle.
    pub spin_us: u64,
    /// Heartbeat rate, Hz.
    pub heartbeat_hz: f64,
    /// The hand-eye calibration, end-effector-from-camera (see [`HandEyeSpec`]); absent,
    /// the scene's `[arm] ee_from_camera` (the simulated camera's mount). Checked at
    /// start-up: a matrix that is not a proper rotation is refused.
    pub ee_from_camera: Option<HandEyeSpec>,
    /// Largest replay trajectory, samples (buffers are preallocated to this).
    pub replay_max_samples: usize,
    /// Longest a shutdown waits for the arm to come to rest, seconds.
    pub stop_timeout_s: f64,
    /// Go-to-pose law.
    pub goto: GotoConfig,
    /// Servo law.
    pub servo: ServoConfig,
    /// The `ros2` backend.
    pub ros2: Ros2Config,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            backend: "sim".into(),
            rate_hz: 500.0,
            watchdog_ms: 100,
            sched_fifo_priority: 50,
            lock_memory: true,
            cpu: None,
            spin_us: 200,
            heartbeat_hz: 10.0,
            ee_from_camera: None,
            replay_max_samples: 120_000,
            stop_timeout_s: 3.0,
            goto: GotoConfig::default(),
            servo: ServoConfig::default(),
            ros2: Ros2Config::default(),
        }
    }
}

impl ControlConfig {
    /// Loop period in nanoseconds.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }

    /// Checks ranges; `path` names the config file in the error.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let invalid = |field: &str, message: String| ConfigError::invalid(path, field, message);
        match self.backend.as_str() {
            "sim" => {}
            "ros2" => {
                self.ros2.validate(path, self.watchdog_ms)?;
                if !self.ros2.camera_frame.is_empty() && self.ee_from_camera.is_some() {
                    return Err(invalid(
                        "control.ros2.camera_frame",
                        "and control.ee_from_camera both give the hand-eye calibration: \
                         keep one"
                            .into(),
                    ));
                }
            }
            other => {
                return Err(invalid(
                    "control.backend",
                    format!(
                        "unknown backend `{other}`; the ones available are \"sim\" and \"ros2\""
                    ),
                ));
            }
        }
        if !(self.rate_hz.is_finite() && (100.0..=2000.0).contains(&self.rate_hz)) {
            return Err(invalid(
                "control.rate_hz",
                format!("must be 100..=2000, got {}", self.rate_hz),
            ));
        }
        if self.watchdog_ms == 0 || self.servo.estimate_timeout_ms == 0 {
            return Err(invalid(
                "control.watchdog_ms / control.servo.estimate_timeout_ms",
                "must be at least 1 ms".into(),
            ));
        }
        if self.servo.first_estimate_timeout_ms < self.servo.estimate_timeout_ms {
            return Err(invalid(
                "control.servo.first_estimate_timeout_ms",
                format!(
                    "must be at least control.servo.estimate_timeout_ms ({} ms), got {}",
                    self.servo.estimate_timeout_ms, self.servo.first_estimate_timeout_ms
                ),
            ));
        }
        if !(0..=99).contains(&self.sched_fifo_priority) {
            return Err(invalid(
                "control.sched_fifo_priority",
                format!(
                    "must be 0 (off) or 1..=99, got {}",
                    self.sched_fifo_priority
                ),
            ));
        }
        if self.spin_us * 2_000 > self.period_ns() {
            return Err(invalid(
                "control.spin_us",
                format!(
                    "must be at most half the period ({} us at rate_hz {}), got {}",
                    self.period_ns() / 2_000,
                    self.rate_hz,
                    self.spin_us
                ),
            ));
        }
        if !(self.heartbeat_hz.is_finite()
            && self.heartbeat_hz > 0.0
            && self.heartbeat_hz <= self.rate_hz)
        {
            return Err(invalid(
                "control.heartbeat_hz",
                "must be > 0 and <= rate_hz".into(),
            ));
        }
        if self.replay_max_samples == 0 || self.replay_max_samples > 10_000_000 {
            return Err(invalid(
                "control.replay_max_samples",
                "must be 1..=10000000".into(),
            ));
        }
        let laws = [
            ("control.goto.gain_linear", self.goto.gain_linear),
            ("control.goto.gain_angular", self.goto.gain_angular),
            ("control.goto.max_linear_speed", self.goto.max_linear_speed),
            (
                "control.goto.max_angular_speed",
                self.goto.max_angular_speed,
            ),
            ("control.goto.tolerance_mm", self.goto.tolerance_mm),
            ("control.goto.tolerance_deg", self.goto.tolerance_deg),
            ("control.goto.timeout_s", self.goto.timeout_s),
            ("control.servo.gain_linear", self.servo.gain_linear),
            ("control.servo.gain_angular", self.servo.gain_angular),
            (
                "control.servo.gain_refined_linear",
                self.servo.gain_refined_linear,
            ),
            (
                "control.servo.gain_refined_angular",
                self.servo.gain_refined_angular,
            ),
            (
                "control.servo.max_linear_speed",
                self.servo.max_linear_speed,
            ),
            (
                "control.servo.max_angular_speed",
                self.servo.max_angular_speed,
            ),
            ("control.servo.converge_mm", self.servo.converge_mm),
            ("control.servo.converge_deg", self.servo.converge_deg),
            (
                "control.servo.converge_from_mm",
                self.servo.converge_from_mm,
            ),
            (
                "control.servo.converge_from_deg",
                self.servo.converge_from_deg,
            ),
            (
                "control.servo.converge_residual_mm",
                self.servo.converge_residual_mm,
            ),
            (
                "control.servo.max_correction_m",
                self.servo.max_correction_m,
            ),
            ("control.servo.timeout_s", self.servo.timeout_s),
            ("control.stop_timeout_s", self.stop_timeout_s),
        ];
        for (field, v) in laws {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(
                    field,
                    format!("must be a positive number, got {v}"),
                ));
            }
        }
        for (field, v) in [
            ("control.servo.stall_s", self.servo.stall_s),
            ("control.servo.unsure_s", self.servo.unsure_s),
            ("control.servo.blind_s", self.servo.blind_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(
                    field,
                    format!("must be 0 (off) or a positive number of seconds, got {v}"),
                ));
            }
        }
        Ok(())
    }
}

/// `[sim]` is shared with the camera process, so only `scene` is read and the rest ignored.
#[derive(Debug, Deserialize)]
struct SimTable {
    scene: Option<PathBuf>,
}

/// The scene file as far as this process cares: its `[arm]` table.
#[derive(Debug, Deserialize)]
struct SceneFile {
    arm: Option<ArmParams>,
}

/// Everything the control process needs from its configuration files.
#[derive(Debug, Clone)]
pub struct Settings {
    /// The `[control]` table (defaults when absent).
    pub control: ControlConfig,
    /// The scene's `[arm]` table.
    pub arm: ArmParams,
    /// The scene file it came from.
    pub scene_path: PathBuf,
    /// The hand-eye extrinsic in use: `[control] ee_from_camera`, else the scene's.
    pub ee_from_camera: Isometry3<f64>,
    /// The `[ros2]` table: the DDS domain and network (the `ros2` backend's participant).
    pub wire: ros2_io::WireConfig,
}

impl Settings {
    /// Settings from a `[control]` table and a scene's `[arm]`; `path` names the config
    /// file in errors.
    pub fn new(
        control: ControlConfig,
        arm: ArmParams,
        scene_path: PathBuf,
        path: &Path,
    ) -> Result<Self, ConfigError> {
        let ee_from_camera = match &control.ee_from_camera {
            Some(spec) => spec.isometry(path, "control.ee_from_camera")?,
            None => arm.ee_from_camera.isometry(),
        };
        Ok(Self {
            control,
            arm,
            scene_path,
            ee_from_camera,
            wire: ros2_io::WireConfig::default(),
        })
    }

    /// The simulated arm, with the extrinsic in use.
    pub fn sim_arm(&self) -> sim::SimArm {
        let spec = sim::ArmSpec {
            ee_from_camera: self.ee_from_camera,
            ..self.arm.sim_spec()
        };
        sim::SimArm::new(&spec)
    }
}

use node::config::{parse, read};

/// Parses the `[arm]` table of a scene file's text.
pub fn parse_arm(path: &Path, text: &str) -> Result<ArmParams, ConfigError> {
    let scene: SceneFile = parse(path, text)?;
    let arm = scene.arm.ok_or_else(|| {
        ConfigError::invalid(
            path,
            "arm",
            "is missing: the scene has no [arm] table (start_pose, ee_from_camera, workspace, \
             limits)",
        )
    })?;
    arm.validate(path)?;
    Ok(arm)
}

/// Reads `[control]` from the config and `[arm]` from the scene it names; the scene path is
/// relative to the config file's folder.
pub fn load(config_path: &Path) -> Result<Settings, ConfigError> {
    let text = read(config_path)?;
    let control: ControlConfig =
        node::config::table(config_path, &text, "control")?.unwrap_or_default();
    control.validate(config_path)?;
    let sim: Option<SimTable> = node::config::table(config_path, &text, "sim")?;
    let scene_rel = sim.and_then(|s| s.scene).ok_or_else(|| {
        ConfigError::invalid(
            config_path,
            "sim.scene",
            "is missing: the sim backend needs `[sim] scene = \"scenes/tabletop.toml\"`",
        )
    })?;
    let folder = config_path.parent().unwrap_or_else(|| Path::new("."));
    let scene_path = folder.join(scene_rel);
    let arm = parse_arm(&scene_path, &read(&scene_path)?)?;
    let mut settings = Settings::new(control, arm, scene_path, config_path)?;
    let wire: Option<ros2_io::WireConfig> = node::config::table(config_path, &text, "ros2")?;
    settings.wire = wire.unwrap_or_default();
    settings
        .wire
        .check()
        .map_err(|e| ConfigError::invalid(config_path, "ros2", e))?;
    Ok(settings)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub const ARM_TOML: &str = r#"
[arm]
start_pose = { xyz = [0.0, 0.0, 0.45], rpy_deg = [180.0, 0.0, 0.0] }
ee_from_camera = { xyz = [0.0, 0.0, 0.0], rpy_deg = [0.0, 0.0, 0.0] }
workspace = { min = [-0.5, -0.5, 0.05], max = [0.5, 0.5, 0.8] }
limits = { linear_mps = 0.5, angular_dps = 120.0, linear_accel_mps2 = 2.0 }
"#;

    #[test]
    fn loads_config_and_scene_relative_to_config_folder() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("scenes")).unwrap();
        let scene = format!("[table]\nsize = [1.0, 1.0]\n{ARM_TOML}");
        std::fs::write(dir.path().join("scenes/tabletop.toml"), scene).unwrap();
        let cfg = "[sim]\nscene = \"scenes/tabletop.toml\"\nseed = 3\n\n[control]\nrate_hz = 1000\n\n[control.goto]\ngain_linear = 2.0\n\n[camera]\nfps = 30\n";
        std::fs::write(dir.path().join("dinobot.toml"), cfg).unwrap();
        let s = load(&dir.path().join("dinobot.toml")).unwrap();
        assert_eq!(s.control.rate_hz, 1000.0);
        assert_eq!(s.control.period_ns(), 1_000_000);
        assert_eq!(s.control.goto.gain_linear, 2.0);
        assert_eq!(s.arm.limits().linear_speed, 0.5);
        assert!((s.arm.limits().angular_speed - 120f64.to_radians()).abs() < 1e-12);
        assert!((s.arm.limits().angular_accel - 360f64.to_radians()).abs() < 1e-12);
        assert_eq!(s.arm.gripper_speed, 2.0);
    }

    #[test]
    fn unknown_arm_key_is_an_error_naming_it() {
        let text = ARM_TOML.replace("linear_mps", "lin_mps");
        let err = parse_arm(Path::new("scene.toml"), &text)
            .unwrap_err()
            .to_string();
        assert!(err.contains("lin_mps"), "{err}");
    }

    #[test]
    fn bad_ranges_are_errors() {
        let text = ARM_TOML.replace("linear_accel_mps2 = 2.0", "linear_accel_mps2 = -1.0");
        let err = parse_arm(Path::new("s.toml"), &text)
            .unwrap_err()
            .to_string();
        assert!(err.contains("arm.limits.linear_accel_mps2"), "{err}");
        let text = ARM_TOML.replace("[0.0, 0.0, 0.45]", "[0.0, 0.0, 1.45]");
        let err = parse_arm(Path::new("s.toml"), &text)
            .unwrap_err()
            .to_string();
        assert!(err.contains("outside the workspace"), "{err}");
        let c = ControlConfig {
            rate_hz: 5.0,
            ..ControlConfig::default()
        };
        assert!(
            c.validate(Path::new("d.toml"))
                .unwrap_err()
                .to_string()
                .contains("rate_hz")
        );
        // At 1 kHz a 600 us spin would leave too little of the cycle; 500 us is the limit.
        let spin = |spin_us| ControlConfig {
            rate_hz: 1000.0,
            spin_us,
            ..ControlConfig::default()
        };
        let err = spin(600).validate(Path::new("d.toml")).unwrap_err();
        assert!(err.to_string().contains("control.spin_us"), "{err}");
        assert!(spin(500).validate(Path::new("d.toml")).is_ok());
    }

    #[test]
    fn the_give_up_times_are_zero_to_disable_never_negative_or_nan() {
        let with = |[stall_s, unsure_s, blind_s]: [f64; 3]| ControlConfig {
            servo: ServoConfig {
                stall_s,
                unsure_s,
                blind_s,
                ..ServoConfig::default()
            },
            ..ControlConfig::default()
        };
        for ok in [0.0, 4.0] {
            assert!(with([ok; 3]).validate(Path::new("d.toml")).is_ok());
        }
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            for (i, field) in ["stall_s", "unsure_s", "blind_s"].iter().enumerate() {
                let mut v = [1.0; 3];
                v[i] = bad;
                let err = with(v).validate(Path::new("d.toml")).unwrap_err();
                assert!(err.to_string().contains(field), "{err}");
            }
        }
    }

    fn hand_eye(spec: &str) -> Result<Isometry3<f64>, ConfigError> {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("scenes")).unwrap();
        std::fs::write(dir.path().join("scenes/t.toml"), ARM_TOML).unwrap();
        let cfg =
            format!("[sim]\nscene = \"scenes/t.toml\"\n\n[control]\nee_from_camera = {spec}\n");
        std::fs::write(dir.path().join("d.toml"), cfg).unwrap();
        load(&dir.path().join("d.toml")).map(|s| s.ee_from_camera)
    }

    #[test]
    fn the_hand_eye_calibration_is_read_in_any_of_its_three_forms() {
        let want = pose_from_xyz_rpy_deg([0.01, 0.06, -0.1], [0.0, 0.0, 90.0]);
        let forms = [
            "{ xyz = [0.01, 0.06, -0.1], rpy_deg = [0.0, 0.0, 90.0] }",
            "{ xyz = [0.01, 0.06, -0.1], quat_xyzw = [0.0, 0.0, 0.7071067811865476, 0.7071067811865476] }",
            "{ xyz = [0.01, 0.06, -0.1], rotation = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]] }",
        ];
        for form in forms {
            let got = hand_eye(form).unwrap();
            let (lin, ang) = motion::geometry::pose_error(&want, &got);
            assert!(lin.norm() < 1e-12 && ang.norm() < 1e-9, "{form}: {got}");
        }
    }

    #[test]
    fn a_hand_eye_that_is_not_a_proper_rotation_is_refused_at_start_up() {
        let cases = [
            // A mirror: one camera axis flipped.
            (
                "rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]",
                "reflection",
            ),
            // Scaled.
            (
                "rotation = [[1.01, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
                "not orthonormal",
            ),
            // Sheared.
            (
                "rotation = [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
                "not orthonormal",
            ),
            (
                "rotation = [[nan, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
                "finite",
            ),
            ("quat_xyzw = [0.0, 0.0, 0.0, 2.0]", "length 2"),
            ("rpy_deg = [0.0, 0.0, inf]", "finite"),
            (
                "rpy_deg = [0.0, 0.0, 0.0], quat_xyzw = [0.0, 0.0, 0.0, 1.0]",
                "exactly one",
            ),
        ];
        for (rotation, why) in cases {
            let err = hand_eye(&format!("{{ xyz = [0.0, 0.0, 0.0], {rotation} }}"))
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("control.ee_from_camera") && err.contains(why),
                "{rotation}: {err}"
            );
        }
        let err = hand_eye("{ xyz = [inf, 0.0, 0.0], rpy_deg = [0.0, 0.0, 0.0] }").unwrap_err();
        assert!(err.to_string().contains("xyz must be finite"), "{err}");
    }

    #[test]
    fn without_a_hand_eye_key_the_scenes_mount_is_used() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("scenes")).unwrap();
        std::fs::write(dir.path().join("scenes/t.toml"), ARM_TOML).unwrap();
        std::fs::write(
            dir.path().join("d.toml"),
            "[sim]\nscene = \"scenes/t.toml\"\n",
        )
        .unwrap();
        let s = load(&dir.path().join("d.toml")).unwrap();
        assert_eq!(s.ee_from_camera, s.arm.ee_from_camera.isometry());
        assert_eq!(s.sim_arm().ee_from_camera(), s.ee_from_camera);
    }

    fn ros2_config(extra: &str) -> Result<Settings, ConfigError> {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("scenes")).unwrap();
        std::fs::write(dir.path().join("scenes/t.toml"), ARM_TOML).unwrap();
        let cfg = format!(
            "[sim]\nscene = \"scenes/t.toml\"\n\n[control]\nbackend = \"ros2\"\n\n[control.ros2]\n{extra}"
        );
        std::fs::write(dir.path().join("d.toml"), cfg).unwrap();
        load(&dir.path().join("d.toml"))
    }

    #[test]
    fn the_ros2_backend_reads_its_topics_frames_and_qos() {
        let s = ros2_config(
            "pose_source = \"tf\"\ntool_frame = \"flange\"\npose_timeout_ms = 30\n\
             twist_qos = { reliability = \"best_effort\", depth = 1 }\n",
        )
        .unwrap();
        let r = &s.control.ros2;
        assert_eq!(r.pose_source, PoseSource::Tf);
        assert_eq!(r.pose_input(), "/tf");
        assert_eq!(r.tool_frame, "flange");
        assert_eq!(r.twist_topic, "/dinobot/twist");
        assert_eq!(r.twist_qos.depth, 1);
        assert_eq!(s.wire, ros2_io::WireConfig::default());
    }

    #[test]
    fn bad_ros2_settings_are_errors_naming_the_key() {
        let cases = [
            (
                "twist_topic = \"dinobot/twist\"\n",
                "control.ros2.twist_topic",
            ),
            ("pose_timeout_ms = 500\n", "control.ros2.pose_timeout_ms"),
            ("pose_timeout_ms = 0\n", "control.ros2.pose_timeout_ms"),
            ("tool_frame = \"base_link\"\n", "control.ros2.tool_frame"),
            ("pose_source = \"odometry\"\n", "odometry"),
            (
                "pose_qos = { reliability = \"reliable\", depth = 0 }\n",
                "control.ros2.pose_qos",
            ),
            ("twist_topc = \"/x\"\n", "twist_topc"),
        ];
        for (extra, key) in cases {
            let err = ros2_config(extra).unwrap_err().to_string();
            assert!(err.contains(key), "{extra}: {err}");
        }
        let c = ControlConfig {
            backend: "ur_rtde".into(),
            ..ControlConfig::default()
        };
        let err = c.validate(Path::new("d.toml")).unwrap_err().to_string();
        assert!(err.contains("\"ros2\""), "{err}");
    }

    #[test]
    fn the_repository_scene_parses() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/tabletop.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let arm = parse_arm(&path, &text).unwrap();
        assert!(arm.limits().contains(&Vector3::from(arm.start_pose.xyz)));
    }

    #[test]
    fn the_repository_config_loads_with_its_servo_keys() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../dinobot.toml");
        let s = load(&path).unwrap();
        let servo = &s.control.servo;
        // An estimate may end the servo from at least as far as the at-rest rule asks.
        assert!(servo.converge_from_mm >= servo.converge_mm);
        assert!(servo.converge_from_deg >= servo.converge_deg);
        assert!(servo.max_linear_speed <= s.arm.limits().linear_speed);
    }

    #[test]
    fn missing_scene_key_says_how_to_fix() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("d.toml"), "[control]\n").unwrap();
        let err = load(&dir.path().join("d.toml")).unwrap_err().to_string();
        assert!(err.contains("[sim] scene"), "{err}");
    }
}
