//! The controller: turns commands, twist streams and alignment estimates into one limited
//! end-effector twist per cycle. No IPC and no clock of its own (time comes in as arguments),
//! so the process loop, tests and in-process benchmarks all drive the same code.
//!
//! Nothing here allocates after [`Controller::new`]: jobs hold plain values, the replay
//! buffer comes preallocated from the loader thread, and log lines leave as `Copy` events.

use crate::config::{ControlConfig, ServoConfig, UnsureCount};
use crate::events::{Event, EventSink};
use crate::laws::{Dof, PoseLaw, correction_size, servo_target};
use crate::replay::{Loaded, ReplayBuffer, ReplayLoader, sample_at};
use crate::robot::{Robot, RobotReading};
use crate::watchdog::{Freshness, Watchdog};
use motion::Limits;
use motion::geometry::split;
use motion::limits::TwistLimiter;
use nalgebra::{Isometry3, Vector6};
use servo::ServoJob;
use shm_types::{
    AlignmentEstimate, CommandKind, ControlMode, EstimateStatus, JobFailure, JobState, Stage,
    SupervisorCommand, Trace, TwistCommand,
};

mod servo;

/// Below these speeds the arm counts as at rest.
const SETTLED_LINEAR: f64 = 0.002;
const SETTLED_ANGULAR: f64 = 0.5 * std::f64::consts::PI / 180.0;

/// What to send to the robot this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    /// Limited ee twist.
    pub twist: Vector6<f64>,
    /// Gripper command, 0 = open, 1 = closed.
    pub gripper: f32,
    /// Trace of the alignment estimate this output was computed from (stamped
    /// `ControlReceived`); all zero when none was.
    pub applied: Trace,
}

/// The current (or last) job as reported in `RobotState`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct JobStatus {
    /// Id from the command that started it (0 = none).
    pub id: u64,
    /// Kind of that command (`None`: no job yet).
    pub kind: CommandKind,
    /// Progress.
    pub state: JobState,
    /// Servo: estimates applied; replay: samples played.
    pub steps: u32,
    /// Why it failed (`None` unless `state` is `Failed`).
    pub failure: JobFailure,
}

// The job lives inline in the controller: boxing the servo's state would allocate at every
// servo start, inside the real-time loop.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
enum Job {
    Idle,
    Velocity,
    GoToPose {
        target: Isometry3<f64>,
        started_ns: u64,
        settled_since: Option<u64>,
    },
    Servo(ServoJob),
    ReplayLoading,
    Replay {
        buffer: ReplayBuffer,
        started_ns: u64,
        index: usize,
    },
    /// A replay played out: Done once the arm is at rest.
    ReplaySettling,
}

/// The control state machine.
#[derive(Debug)]
pub struct Controller {
    cfg: ControlConfig,
    ee_from_camera: Isometry3<f64>,
    goto_law: PoseLaw,
    servo_law: PoseLaw,
    servo_refined_law: PoseLaw,
    limiter: TwistLimiter,
    job: Job,
    status: JobStatus,
    mode: ControlMode,
    gripper: f32,
    twist_in: Vector6<f64>,
    twist_gripper: f32,
    twist_watchdog: Watchdog,
    stopping_since: Option<u64>,
    finished: bool,
    was_clamped: bool,
    ignore_reason: Option<&'static str>,
    /// Trace of the estimate the servo target came from (zero when none).
    estimate_trace: Trace,
    /// What this cycle's output was computed from, see [`Output::applied`].
    used_trace: Trace,
    loader: ReplayLoader,
    events: EventSink,
}

fn is_settled(r: &RobotReading) -> bool {
    let (lin, ang) = split(&r.ee_twist);
    lin.norm() < SETTLED_LINEAR && ang.norm() < SETTLED_ANGULAR
}

/// When a payload was made, from its trace: the publish stamp, else the capture stamp, else
/// `now` (a stamp from the future is not believed).
fn produced_at(trace: &Trace, stages: [Stage; 2], now_ns: u64) -> u64 {
    stages
        .iter()
        .filter_map(|s| trace.at(*s))
        .find(|&t| t <= now_ns)
        .unwrap_or(now_ns)
}

fn ms_to_ns(ms: u64) -> u64 {
    ms.saturating_mul(1_000_000)
}

fn estimate_status_reason(s: EstimateStatus) -> &'static str {
    match s {
        EstimateStatus::Valid => "valid",
        EstimateStatus::NoGoal => "perception has no goal set",
        EstimateStatus::TooFewMatches => "too few correspondences",
        EstimateStatus::Degenerate => "degenerate geometry",
        EstimateStatus::InferenceFailed => "the model failed on the frame",
    }
}

impl Controller {
    /// A controller at rest for an arm with `limits` and hand-eye `ee_from_camera`. Spawns the
    /// replay loader thread with its preallocated buffers.
    pub fn new(
        cfg: &ControlConfig,
        limits: Limits,
        ee_from_camera: Isometry3<f64>,
        events: EventSink,
    ) -> std::io::Result<Self> {
        let goto_law = PoseLaw::new(
            (cfg.goto.gain_linear, cfg.goto.gain_angular),
            (cfg.goto.max_linear_speed, cfg.goto.max_angular_speed),
            &limits,
        );
        let servo_law = PoseLaw::new(
            (cfg.servo.gain_linear, cfg.servo.gain_angular),
            (cfg.servo.max_linear_speed, cfg.servo.max_angular_speed),
            &limits,
        );
        let servo_refined_law = PoseLaw::new(
            (
                cfg.servo.gain_refined_linear,
                cfg.servo.gain_refined_angular,
            ),
            (cfg.servo.max_linear_speed, cfg.servo.max_angular_speed),
            &limits,
        );
        Ok(Self {
            cfg: cfg.clone(),
            ee_from_camera,
            goto_law,
            servo_law,
            servo_refined_law,
            limiter: TwistLimiter::new(limits),
            job: Job::Idle,
            status: JobStatus::default(),
            mode: ControlMode::Idle,
            gripper: 0.0,
            twist_in: Vector6::zeros(),
            twist_gripper: 0.0,
            twist_watchdog: Watchdog::new(ms_to_ns(cfg.watchdog_ms)),
            stopping_since: None,
            finished: false,
            was_clamped: false,
            ignore_reason: None,
            estimate_trace: Trace::default(),
            used_trace: Trace::default(),
            loader: ReplayLoader::spawn(cfg.replay_max_samples)?,
            events,
        })
    }

    /// What the controller is doing (as of the last step).
    pub fn mode(&self) -> ControlMode {
        self.mode
    }

    /// The current or last job.
    pub fn job(&self) -> JobStatus {
        self.status
    }

    /// The loop commanded zero outside [`Controller::step`] (the robot could not be read):
    /// the limiter ramps up from rest again when readings return, instead of jumping back
    /// to the speed it had before.
    pub fn commanded_rest(&mut self) {
        self.limiter.set_current(Vector6::zeros());
    }

    /// The gripper command.
    pub fn gripper_command(&self) -> f32 {
        self.gripper
    }

    /// Whether a shutdown has brought the arm to rest and the loop may exit.
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// Whether a shutdown is under way.
    pub fn stopping(&self) -> bool {
        self.stopping_since.is_some()
    }

    /// The event sink (for the process loop's own events).
    pub fn events(&self) -> &EventSink {
        &self.events
    }

    fn set_job(&mut self, job: Job) {
        // A new job (or none) owes nothing to the old servo's estimates.
        self.estimate_trace = Trace::default();
        if let Job::Replay { buffer, .. } = std::mem::replace(&mut self.job, job) {
            self.loader.give_back(buffer);
        }
    }

    fn start_job(&mut self, job: Job, id: u64, kind: CommandKind) {
        self.set_job(job);
        self.status = JobStatus {
            id,
            kind,
            state: JobState::Running,
            steps: 0,
            failure: JobFailure::None,
        };
        self.ignore_reason = None;
        self.events.send(Event::Command { kind, job_id: id });
    }

    /// Ends the current job: `Done` on `Ok`, `Failed` with the rule that ended it on `Err`.
    fn finish(&mut self, outcome: Result<(), JobFailure>) {
        let mode = match self.job {
            Job::GoToPose { .. } => ControlMode::GoToPose,
            Job::Servo(_) => ControlMode::Servo,
            Job::ReplayLoading | Job::Replay { .. } | Job::ReplaySettling => ControlMode::Replay,
            Job::Idle | Job::Velocity => self.mode,
        };
        self.set_job(Job::Idle);
        let job_id = self.status.id;
        let (state, failure, event) = match outcome {
            Ok(()) => (
                JobState::Done,
                JobFailure::None,
                Event::JobDone {
                    mode,
                    job_id,
                    steps: self.status.steps,
                },
            ),
            Err(failure) => (
                JobState::Failed,
                failure,
                Event::JobFailed {
                    mode,
                    job_id,
                    failure,
                },
            ),
        };
        self.status.state = state;
        self.status.failure = failure;
        self.events.send(event);
    }

    /// Ends the current servo `Settled` (`servo.settle_estimates`): at rest where refined
    /// estimates agree, none confident; the arm stays at rest.
    fn finish_settled(&mut self) {
        self.set_job(Job::Idle);
        self.status.state = JobState::Settled;
        self.status.failure = JobFailure::None;
        self.events.send(Event::JobSettled {
            job_id: self.status.id,
            steps: self.status.steps,
        });
    }

    fn reject(&self, kind: CommandKind, reason: &'static str) {
        self.events.send(Event::Rejected { kind, reason });
    }

    /// Starts the scripted motion to `target` (world-from-ee).
    pub fn go_to(&mut self, target: Isometry3<f64>, job_id: u64, now_ns: u64) -> bool {
        let finite = target.translation.vector.iter().all(|v| v.is_finite())
            && target.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            self.reject(CommandKind::GoToPose, "the pose is not finite");
            return false;
        }
        if !self.limiter.limits().contains(&target.translation.vector) {
            self.reject(
                CommandKind::GoToPose,
                "the pose is outside the workspace box",
            );
            return false;
        }
        let job = Job::GoToPose {
            target,
            started_ns: now_ns,
            settled_since: None,
        };
        self.start_job(job, job_id, CommandKind::GoToPose);
        true
    }

    /// Begins decelerating to rest; [`Self::finished`] turns true once there.
    pub fn request_shutdown(&mut self, by: &'static str, now_ns: u64) {
        if self.stopping_since.is_none() {
            self.stopping_since = Some(now_ns);
            let is_task = !matches!(self.job, Job::Idle | Job::Velocity);
            if is_task && self.status.state == JobState::Running {
                self.finish(Err(JobFailure::Shutdown));
            }
            self.set_job(Job::Idle);
            self.events.send(Event::ShutdownRequested { by });
        }
    }

    /// Acts on a supervisor command meant for this process.
    pub fn handle_command(&mut self, cmd: &SupervisorCommand, now_ns: u64, robot: &mut dyn Robot) {
        if self.stopping() {
            return;
        }
        match cmd.kind {
            CommandKind::Halt => {
                self.set_job(Job::Idle);
                self.status = JobStatus::default();
                self.events.send(Event::Command {
                    kind: cmd.kind,
                    job_id: 0,
                });
            }
            CommandKind::GoToPose => {
                if !cmd.pose.is_finite() {
                    return self.reject(cmd.kind, "the pose is not finite");
                }
                self.go_to(cmd.pose.to_isometry(), cmd.arg, now_ns);
            }
            CommandKind::VelocityMode => {
                self.twist_watchdog.arm(now_ns);
                self.twist_in = Vector6::zeros();
                self.start_job(Job::Velocity, cmd.arg, cmd.kind);
            }
            CommandKind::StartServo => {
                let Some(dof) = Dof::from_mode(cmd.mode) else {
                    return self.reject(cmd.kind, "mode must be 4 (x, y, z, yaw) or 6 (full pose)");
                };
                let servo = &self.cfg.servo;
                let mut watchdog = Watchdog::new(ms_to_ns(servo.estimate_timeout_ms));
                watchdog.arm_until_first(now_ns, ms_to_ns(servo.first_estimate_timeout_ms));
                let job = ServoJob {
                    goal_id: cmd.arg,
                    dof,
                    started_ns: now_ns,
                    target: None,
                    watchdog,
                    last_seq: 0,
                    converging: false,
                    refined: false,
                    ends_at_target: false,
                    rest: None,
                    settle_run: 0,
                    unsure_since_ns: None,
                    blind_since_ns: None,
                    out_of_reach_since_ns: None,
                    outside_since_ns: None,
                };
                self.start_job(Job::Servo(job), cmd.arg, cmd.kind);
            }
            CommandKind::StartReplay => {
                if cmd.path.is_empty() {
                    return self.reject(cmd.kind, "no trajectory path given");
                }
                self.start_job(Job::ReplayLoading, cmd.arg, cmd.kind);
                if let Err(f) = self.loader.request(cmd.arg, cmd.path) {
                    self.finish(Err(f));
                }
            }
            CommandKind::ResetArm => {
                if !cmd.pose.is_finite() {
                    return self.reject(cmd.kind, "the pose is not finite");
                }
                match robot.teleport(&cmd.pose.to_isometry()) {
                    Ok(()) => {
                        self.set_job(Job::Idle);
                        self.status = JobStatus::default();
                        self.limiter.set_current(Vector6::zeros());
                        self.events.send(Event::Command {
                            kind: cmd.kind,
                            job_id: 0,
                        });
                    }
                    Err(crate::robot::RobotError::Rejected(why)) => self.reject(cmd.kind, why),
                    Err(_) => self.reject(cmd.kind, "this robot backend cannot teleport"),
                }
            }
            CommandKind::Shutdown => self.request_shutdown("command", now_ns),
            // Meant for other processes when broadcast.
            CommandKind::None
            | CommandKind::SetGoal
            | CommandKind::ClearGoal
            | CommandKind::SetObjectPose => {}
        }
    }

    /// Takes in an external twist command (used in velocity mode).
    pub fn handle_twist(&mut self, cmd: &TwistCommand, now_ns: u64) {
        let finite = cmd.twist.iter().all(|v| v.is_finite()) && cmd.gripper.is_finite();
        if !finite {
            // Not fed to the watchdog: a garbage stream goes stale and stops the arm.
            return;
        }
        self.twist_in = Vector6::from_column_slice(&cmd.twist);
        self.twist_gripper = cmd.gripper.clamp(0.0, 1.0);
        let stamp = produced_at(&cmd.trace, [Stage::Published, Stage::Captured], now_ns);
        self.twist_watchdog.feed(stamp);
    }

    fn poll_loader(&mut self, now_ns: u64) {
        let Some(loaded) = self.loader.poll() else {
            return;
        };
        let loading = matches!(self.job, Job::ReplayLoading);
        match loaded {
            Loaded::Ready { job_id, buffer } if loading && job_id == self.status.id => {
                self.events.send(Event::ReplayLoaded {
                    job_id,
                    samples: buffer.samples().len(),
                    duration_s: buffer.duration(),
                });
                self.set_job(Job::Replay {
                    buffer,
                    started_ns: now_ns,
                    index: 0,
                });
            }
            // Superseded by a later command.
            Loaded::Ready { buffer, .. } => self.loader.give_back(buffer),
            Loaded::Failed { job_id, failure } if loading && job_id == self.status.id => {
                self.finish(Err(failure));
            }
            Loaded::Failed { .. } => {}
        }
    }

    fn watch(&self, freshness: Freshness, input: &'static str, timeout_ns: u64) {
        match freshness {
            Freshness::Tripped => self.events.send(Event::WatchdogTripped {
                input,
                timeout_ms: timeout_ns / 1_000_000,
            }),
            Freshness::Recovered => self.events.send(Event::WatchdogCleared { input }),
            Freshness::Fresh | Freshness::Stale => {}
        }
    }

    /// One control cycle: the twist to command given the robot's `reading` at `now_ns`, to
    /// hold for `dt` seconds.
    pub fn step(&mut self, reading: &RobotReading, now_ns: u64, dt: f64) -> Output {
        self.poll_loader(now_ns);
        if reading.workspace_clamped && !self.was_clamped {
            self.events.send(Event::WorkspaceClamped);
        }
        self.was_clamped = reading.workspace_clamped;
        // Braking is planned from the measured twist, so a slower robot is not outrun. A
        // stamped reading (a pose that came over a wire, its twist differenced from the last
        // ones) lags the commands it would replace: planning from it stretches every ramp by
        // that lag (a ROS 2 jog of 0.3 rad/s for 2 s turned 48 deg instead of 34), so the
        // limiter then keeps to what it commanded.
        if reading.measured_ns.is_none() && reading.ee_twist.iter().all(|v| v.is_finite()) {
            self.limiter.set_current(reading.ee_twist);
        }
        let desired = self.desired(reading, now_ns);
        if let Some(since) = self.stopping_since {
            let waited = now_ns.saturating_sub(since) as f64 * 1e-9;
            self.finished = is_settled(reading) || waited > self.cfg.stop_timeout_s;
        }
        Output {
            twist: self.limiter.apply(&desired, dt),
            gripper: self.gripper,
            applied: self.used_trace,
        }
    }

    /// The twist this cycle's job asks for, before the limits; it also sets the mode and ends
    /// the job when one of its rules says so.
    fn desired(&mut self, reading: &RobotReading, now_ns: u64) -> Vector6<f64> {
        self.used_trace = Trace::default();
        match self.job {
            Job::Idle => {
                self.mode = ControlMode::Idle;
                Vector6::zeros()
            }
            Job::Velocity => self.follow_twists(now_ns),
            Job::GoToPose { .. } => self.go_to_pose(reading, now_ns),
            Job::Servo(_) => self.servo(reading, now_ns),
            Job::ReplayLoading => {
                self.mode = ControlMode::Replay;
                Vector6::zeros()
            }
            Job::Replay { .. } => self.replay(now_ns),
            Job::ReplaySettling => {
                self.mode = ControlMode::Replay;
                if is_settled(reading) {
                    self.finish(Ok(()));
                }
                Vector6::zeros()
            }
        }
    }

    /// Velocity following: the newest twist command while the commands are fresh.
    fn follow_twists(&mut self, now_ns: u64) -> Vector6<f64> {
        let f = self.twist_watchdog.check(now_ns);
        self.watch(f, "twist commands", self.twist_watchdog.timeout_ns());
        if f.usable() {
            self.mode = ControlMode::Velocity;
            self.gripper = self.twist_gripper;
            self.twist_in
        } else {
            self.mode = ControlMode::WatchdogStop;
            Vector6::zeros()
        }
    }

    /// Go-to-pose: done once the arm has rested within tolerance for `goto.settle_ms`.
    fn go_to_pose(&mut self, reading: &RobotReading, now_ns: u64) -> Vector6<f64> {
        let Job::GoToPose {
            target,
            started_ns,
            settled_since,
        } = &mut self.job
        else {
            return Vector6::zeros();
        };
        self.mode = ControlMode::GoToPose;
        let (current, target) = (reading.world_from_ee, *target);
        let (lin, ang) = motion::geometry::pose_error(&current, &target);
        let within = lin.norm() * 1e3 < self.cfg.goto.tolerance_mm
            && ang.norm().to_degrees() < self.cfg.goto.tolerance_deg;
        let settled = within && is_settled(reading);
        *settled_since = match (*settled_since, settled) {
            (_, false) => None,
            (None, true) => Some(now_ns),
            (s, true) => s,
        };
        let held = settled_since.is_some_and(|s| now_ns - s >= ms_to_ns(self.cfg.goto.settle_ms));
        let elapsed = now_ns.saturating_sub(*started_ns) as f64 * 1e-9;
        if held {
            self.finish(Ok(()));
            return Vector6::zeros();
        }
        if elapsed > self.cfg.goto.timeout_s {
            self.finish(Err(JobFailure::GotoTimeout));
            return Vector6::zeros();
        }
        self.goto_law.twist(&current, &target)
    }

    /// Replay: the recorded sample due at this time since the start, then settling.
    fn replay(&mut self, now_ns: u64) -> Vector6<f64> {
        self.mode = ControlMode::Replay;
        let Job::Replay {
            buffer,
            started_ns,
            index,
        } = &mut self.job
        else {
            return Vector6::zeros();
        };
        let t = now_ns.saturating_sub(*started_ns) as f64 * 1e-9;
        match sample_at(buffer.samples(), *index, t) {
            Some(i) => {
                *index = i;
                let s = buffer.samples()[i];
                self.gripper = s.gripper;
                self.status.steps = i as u32 + 1;
                Vector6::from_column_slice(&s.twist)
            }
            None => {
                // The loop may step past the last sample's slot: the demo still ends in its
                // final gripper state (often the very command that ends it).
                if let Some(last) = buffer.samples().last() {
                    self.gripper = last.gripper;
                }
                self.set_job(Job::ReplaySettling);
                Vector6::zeros()
            }
        }
    }
}
