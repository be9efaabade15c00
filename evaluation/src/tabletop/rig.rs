//! The closed loop in-process, in simulated time: the simulator's world (scene, arm, wrist
//! camera, clock) and the same `Controller` control_proc runs, stepped at the control rate. Nothing here sleeps:
//! time advances by control periods, and perception latency is modelled by the caller
//! advancing the clock by the measured step time before handing an estimate over.

use super::TabletopError;
use control_proc::events::EventSink;
use control_proc::{ControlConfig, Controller, Robot};
use motion::{Trajectory, TrajectorySample};
use nalgebra::{Isometry3, Vector6};
use perception_proc::pacing::{Pacing, StepCost};
use perception_proc::pipeline::StepOutput;
use shm_types::RgbdImage;
use shm_types::{AlignmentEstimate, CommandKind, JobState, Stage, SupervisorCommand};
use sim::Scene;
use sim::teacher::GripperEdges;
use sim::world::World;

/// Simulated seconds to hold still with the gripper commanded open after a reset (the sim
/// gripper moves at 2 strokes per second).
const OPEN_GRIPPER_S: f64 = 0.6;

/// Simulated seconds a go-to or replay may take before it counts as hung.
const JOB_LIMIT_S: f64 = 120.0;

/// What a motion did: the twists the arm executed and where the tool was at the gripper's
/// edges.
#[derive(Debug, Clone, Default)]
pub struct Motion {
    /// Executed twists, one per control period (for storing as a demo).
    pub samples: Vec<TrajectorySample>,
    /// Where the gripper first closed and opened during the motion (as in the pipeline's
    /// recorder: edges within the motion, not levels).
    pub gripper: GripperEdges,
}

/// The simulated world + controller.
pub struct Rig {
    /// The simulated world: scene, arm, camera and clock (object poses are ground truth).
    pub sim: World,
    controller: Controller,
    cfg: ControlConfig,
    job_id: u64,
    frames: Option<FrameRecorder>,
}

/// Wrist frames taken at a fixed simulated interval while a motion is recorded.
struct FrameRecorder {
    period_ns: u64,
    next_ns: u64,
    taken: Vec<(RgbdImage, usize)>,
}

impl Rig {
    /// A world at rest with the arm at the scene's start pose.
    pub fn new(
        scene: Scene,
        arm: &control_proc::ArmParams,
        cfg: &ControlConfig,
    ) -> Result<Self, TabletopError> {
        let sim = World::new(scene, &arm.sim_spec());
        let controller = Controller::new(
            cfg,
            arm.limits(),
            sim.ee_from_camera(),
            EventSink::discarding(),
        )
        .map_err(|e| TabletopError::Invalid(format!("starting the controller: {e}")))?;
        Ok(Self {
            sim,
            controller,
            cfg: cfg.clone(),
            job_id: 0,
            frames: None,
        })
    }

    /// Renders the wrist camera's view from the arm's current pose.
    pub fn capture(&mut self) -> Result<RgbdImage, TabletopError> {
        self.sim
            .capture()
            .map_err(|e| TabletopError::Invalid(format!("rendering the wrist view: {e}")))
    }

    /// The controller's job.
    pub fn job(&self) -> control_proc::JobStatus {
        self.controller.job()
    }

    fn period_s(&self) -> f64 {
        1.0 / self.cfg.rate_hz
    }

    fn next_job(&mut self) -> u64 {
        self.job_id += 1;
        self.job_id
    }

    /// Puts the arm at `pose` at rest, gripper open (the simulator's reset).
    pub fn reset_arm(&mut self, pose: &Isometry3<f64>) -> Result<(), TabletopError> {
        let mut cmd = SupervisorCommand::new(node::names::CONTROL, CommandKind::ResetArm);
        cmd.pose = pose.into();
        self.controller
            .handle_command(&cmd, self.sim.now_ns(), &mut self.sim.arm);
        let at = self.sim.arm.pose();
        if (at.translation.vector - pose.translation.vector).norm() > 1e-9 {
            return Err(TabletopError::Invalid(format!(
                "the arm cannot be put at {:?} (outside the scene's [arm] workspace?)",
                pose.translation.vector.as_slice()
            )));
        }
        // Open the gripper a previous run left closed (the controller keeps its last gripper
        // command across jobs): a zero twist with the gripper open, held until it is open.
        self.start_velocity();
        let end = self.sim.now_ns() + (OPEN_GRIPPER_S * 1e9) as u64;
        while self.sim.now_ns() < end {
            self.send_twist(&[0.0; 6], 0.0);
            self.tick(None);
        }
        self.halt();
        Ok(())
    }

    /// One control period: controller step, arm step, clock forward. Returns the executed
    /// twist and gripper command.
    pub fn tick(&mut self, motion: Option<&mut Motion>) -> (Vector6<f64>, f32) {
        let dt = self.period_s();
        let reading = match self.sim.arm.read() {
            Ok(r) => r,
            Err(_) => unreachable!("the sim arm always reads"),
        };
        let out = self.controller.step(&reading, self.sim.now_ns(), dt);
        let _ = self.sim.arm.command(&out.twist, out.gripper, dt);
        let executed = self.sim.arm.twist();
        if self
            .frames
            .as_ref()
            .is_some_and(|f| self.sim.now_ns() >= f.next_ns)
        {
            let at = motion.as_ref().map_or(0, |m| m.samples.len());
            if let Ok(image) = self.capture() {
                let f = self.frames.as_mut().expect("checked above");
                f.next_ns = self.sim.now_ns() + f.period_ns;
                f.taken.push((image, at));
            }
        }
        if let Some(m) = motion {
            let t = m.samples.len() as f64 * dt;
            m.samples.push(TrajectorySample {
                t,
                twist: std::array::from_fn(|i| executed[i]),
                gripper: out.gripper,
            });
            m.gripper.observe(out.gripper, self.sim.arm.pose());
        }
        self.sim.advance_clock(self.cfg.period_ns());
        (out.twist, out.gripper)
    }

    /// Ticks for `seconds` of simulated time.
    pub fn advance(&mut self, seconds: f64, mut motion: Option<&mut Motion>) {
        let n = (seconds / self.period_s()).ceil().max(0.0) as u64;
        for _ in 0..n {
            self.tick(motion.as_deref_mut());
        }
    }

    fn run_job(&mut self, mut motion: Option<&mut Motion>) -> JobState {
        let end = self.sim.now_ns() + (JOB_LIMIT_S * 1e9) as u64;
        while self.controller.job().state == JobState::Running && self.sim.now_ns() < end {
            self.tick(motion.as_deref_mut());
            // The replay loader is a real thread: give it the core while it reads the file.
            if self.controller.mode() == shm_types::ControlMode::Replay
                && self.controller.job().steps == 0
            {
                std::thread::yield_now();
            }
        }
        self.controller.job().state
    }

    /// Moves to `target` with the controller's go-to law; returns how the job ended.
    pub fn go_to(&mut self, target: Isometry3<f64>, motion: Option<&mut Motion>) -> JobState {
        let id = self.next_job();
        if !self.controller.go_to(target, id, self.sim.now_ns()) {
            return JobState::Failed;
        }
        self.run_job(motion)
    }

    /// Replays the trajectory file through the controller's replay job.
    pub fn replay(
        &mut self,
        path: &std::path::Path,
        motion: Option<&mut Motion>,
    ) -> Result<JobState, TabletopError> {
        let mut cmd = SupervisorCommand::new(node::names::CONTROL, CommandKind::StartReplay);
        cmd.arg = self.next_job();
        cmd.path = shm_types::FixedStr::new(&path.to_string_lossy());
        if cmd.path.as_str().len() != path.as_os_str().len() {
            return Err(TabletopError::Invalid(format!(
                "trajectory path {} is too long for a command",
                path.display()
            )));
        }
        self.controller
            .handle_command(&cmd, self.sim.now_ns(), &mut self.sim.arm);
        Ok(self.run_job(motion))
    }

    /// Starts a servo job on `goal_id` in `dof` (4 or 6).
    pub fn start_servo(&mut self, goal_id: u64, dof: u32) {
        let mut cmd = SupervisorCommand::new(node::names::CONTROL, CommandKind::StartServo);
        cmd.arg = goal_id;
        cmd.mode = dof;
        self.controller
            .handle_command(&cmd, self.sim.now_ns(), &mut self.sim.arm);
    }

    /// Lets the arm move one camera frame at a time until `pacing` finds the wrist view worth
    /// a forward pass; false when the job ended meanwhile.
    pub fn wait_for_view(&mut self, pacing: &Pacing) -> bool {
        let period_s = 1.0 / camera_proc::config::CameraConfig::default().rate_hz;
        while self.job().state == JobState::Running {
            if pacing.worth_perceiving(&self.sim.camera_pose(), self.sim.now_ns()) {
                return true;
            }
            self.advance(period_s, None);
        }
        false
    }

    /// Tells `pacing` that `image` was perceived into `out` in `took_s` simulated seconds
    /// (None: its measured time), the next step expected to run `next_passes` forward
    /// passes (the clock already moved on by the step's time, so the estimate is published
    /// now).
    pub fn paced(
        &self,
        pacing: &mut Pacing,
        (image, out): (&RgbdImage, &StepOutput),
        took_s: Option<f64>,
        next_passes: u32,
    ) {
        if let Some(from) = image.world_from_camera.as_ref() {
            let asked = out.alignment.as_ref().ok().map(|a| &a.camera_delta);
            let mut cost = StepCost::of(&out.timing, next_passes);
            cost.took_s = took_s.unwrap_or(cost.took_s);
            pacing.perceived(from, asked, self.sim.now_ns(), cost);
        }
    }

    /// Hands an estimate of a frame captured at `captured_ns` to the controller, stamped as
    /// published now (after the caller advanced the clock by the perception time).
    pub fn deliver_estimate(&mut self, mut est: AlignmentEstimate, captured_ns: u64) {
        est.trace.seq = self.sim.frame_seq();
        est.trace.stamps_ns[Stage::Captured as usize] = captured_ns;
        est.trace.stamps_ns[Stage::Processed as usize] = self.sim.now_ns();
        est.trace.stamps_ns[Stage::ResultPublished as usize] = self.sim.now_ns();
        self.controller.handle_estimate(&est, self.sim.now_ns());
    }

    /// Starts velocity mode (twists streamed by a policy).
    pub fn start_velocity(&mut self) {
        let mut cmd = SupervisorCommand::new(node::names::CONTROL, CommandKind::VelocityMode);
        cmd.arg = self.next_job();
        self.controller
            .handle_command(&cmd, self.sim.now_ns(), &mut self.sim.arm);
    }

    /// Streams one twist command, stamped now.
    pub fn send_twist(&mut self, twist: &[f64; 6], gripper: f32) {
        let mut cmd = shm_types::TwistCommand {
            trace: shm_types::Trace::new(self.sim.now_ns()),
            twist: *twist,
            gripper,
        };
        cmd.trace.stamps_ns[Stage::Published as usize] = self.sim.now_ns();
        self.controller.handle_twist(&cmd, self.sim.now_ns());
    }

    /// Stops any job (zero velocity from the next tick).
    pub fn halt(&mut self) {
        let cmd = SupervisorCommand::new(node::names::CONTROL, CommandKind::Halt);
        self.controller
            .handle_command(&cmd, self.sim.now_ns(), &mut self.sim.arm);
    }

    /// From now on, takes a wrist frame every `period_s` of simulated time while ticking.
    pub fn record_frames(&mut self, period_s: f64) {
        self.frames = Some(FrameRecorder {
            period_ns: (period_s.max(1e-3) * 1e9) as u64,
            next_ns: self.sim.now_ns(),
            taken: Vec::new(),
        });
    }

    /// Stops taking frames; returns each frame with the index of the motion sample it was
    /// taken before.
    pub fn take_frames(&mut self) -> Vec<(RgbdImage, usize)> {
        self.frames.take().map(|f| f.taken).unwrap_or_default()
    }
}

/// A trajectory from a recorded motion.
pub fn trajectory(motion: &Motion) -> Trajectory {
    Trajectory {
        samples: motion.samples.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, Vector3};
    use sim::teacher::{self, TeacherParams};
    use std::path::Path;

    fn world() -> Rig {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
        let scene = Scene::load(&repo.join("scenes/tabletop.toml")).unwrap();
        let control = control_proc::config::load(&repo.join("dinobot.toml")).unwrap();
        Rig::new(scene, &control.arm, &control.control).unwrap()
    }

    #[test]
    fn the_object_is_in_view_above_it_and_out_of_view_far_from_it() {
        let mut w = world();
        let above = teacher::bottleneck_pose(
            &w.sim.scene.objects[0].world_pose(),
            &TeacherParams::default(),
        );
        w.reset_arm(&above).unwrap();
        assert_eq!(w.sim.object_in_view(0), 1.0);
        // The camera sits 6 cm off the tool axis, towards world -y (the tool looks down):
        // 9 cm more that way puts the apple 15 cm off the image centre, where the view
        // (12.5 cm each side of it, 0.32 m above the apple) cuts it.
        let edge = Translation3::from(Vector3::new(0.0, -0.09, 0.0)) * above;
        w.reset_arm(&edge).unwrap();
        let part = w.sim.object_in_view(0);
        assert!(part > 0.05 && part < 0.95, "partly in view: {part}");
        let far = Translation3::from(Vector3::new(0.0, 0.30, 0.0)) * above;
        w.reset_arm(&far).unwrap();
        assert_eq!(w.sim.object_in_view(0), 0.0);
        assert_eq!(w.sim.object_in_view(7), 0.0, "no such object");
    }
}
