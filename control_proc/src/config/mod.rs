//! The `[control]` table of `dinobot.toml` and the `[arm]` table of the simulator scene file,
//! both read with `deny_unknown_fields` so a typo is an error, not a silent default.

use motion::Limits;
use nalgebra::{Isometry3, Vector3};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Why the configuration could not be used: every process's one config error.
pub use node::config::ConfigError;

mod hand_eye;
mod ros2;

pub use hand_eye::{HAND_EYE_TOLERANCE, HandEyeSpec, PoseSpec};
pub use ros2::{PoseSource, Ros2Config};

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
    /// Settled (the servo ends `JobState::Settled`, and the task may replay) once this many
    /// estimates in a row were refined (stage >= `converge_min_stage`, fit residual under
    /// `converge_residual_mm`) and each asked for less than `converge_mm` / `converge_deg`
    /// from where the arm was at its capture, none confident enough to claim, and the arm is
    /// at rest (0: never). This is the paper's stop rule (the fitted motion is small) for where
    /// the gate cannot vouch for the pose: on another object of the class the refined
    /// estimates' fixed point lay within 5 deg of the hand-placed frame in 21 of 27 pairs at
    /// the truth (dev split), and no confidence figure told those from the rest. Counted in
    /// estimates, not seconds, so a slow perception (a loaded CPU, the watchdog stopping the
    /// arm between frames) settles as surely as a fast one.
    pub settle_estimates: u32,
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

    /// Whether an applied estimate counts towards `settle_estimates`: refined, asking for a
    /// move (`step_m`, `step_rad`) under `converge_mm` / `converge_deg`, its fit residual
    /// (metres) under `converge_residual_mm`, whatever its confidence.
    pub fn may_settle_on(&self, stage: u32, step_m: f64, step_rad: f64, residual_m: f64) -> bool {
        let limits = (self.converge_mm, self.converge_deg);
        self.refined_within(stage, (step_m, step_rad), residual_m, limits)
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
            && self.refined_within(stage, (step_m, step_rad), residual_m, (mm, deg))
    }

    /// Refined, asking for a move under `(mm, deg)`, its fit residual under
    /// `converge_residual_mm`: what a claim and a settling estimate both need, confidence
    /// aside.
    fn refined_within(
        &self,
        stage: u32,
        (step_m, step_rad): (f64, f64),
        residual_m: f64,
        (mm, deg): (f64, f64),
    ) -> bool {
        stage >= self.converge_min_stage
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
            settle_estimates: 0,
            unsure_s: 5.0,
            blind_s: 5.0,
        }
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
pub(crate) mod tests;
