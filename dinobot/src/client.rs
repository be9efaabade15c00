//! A tool's connection to a running pipeline: send commands, follow the robot state, take
//! frames and embeddings. Used by the demo recorder, the task runner and the main demo.

use anyhow::{Context, Result, bail};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use nalgebra::Isometry3;
use shm_types::RgbdImage;
use shm_types::bus::Ipc;
use shm_types::topics::{Commands, Embeddings, Frames, RobotStates};
use shm_types::{
    Bus, CommandKind, Embedding, JobState, Pose, RgbdFrame, RobotState, Stage, SupervisorCommand,
    monotonic_ns,
};
use std::time::{Duration, Instant};

/// How a control job ended.
#[derive(Debug, Clone, Copy)]
pub struct JobOutcome {
    /// Done or Failed (or Running when the wait timed out).
    pub state: JobState,
    /// Steps the job reported (servo: estimates applied; replay: samples played).
    pub steps: u32,
    /// Wall time from the command to the end.
    pub elapsed: Duration,
    /// The robot state that ended it.
    pub last: RobotState,
}

/// Commands out, robot state / frames / embeddings in.
pub struct PipelineClient {
    bus: Bus,
    commands: Publisher<Ipc, SupervisorCommand, ()>,
    states: Subscriber<Ipc, RobotState, ()>,
    frames: Subscriber<Ipc, RgbdFrame, ()>,
    embeddings: Subscriber<Ipc, Embedding, ()>,
    latest: Option<RobotState>,
    next_job: u64,
}

/// How often waits look at shared memory. Robot states arrive at the control rate into an
/// 8-deep buffer, so anything that records them must drain faster than every 16 ms.
const POLL: Duration = Duration::from_millis(1);

impl PipelineClient {
    /// Connects to the pipeline in `namespace` as node `name`.
    pub fn connect(namespace: &str, name: &str) -> Result<Self> {
        let bus = Bus::with_namespace(name, namespace, false)?;
        Ok(Self {
            commands: bus.publisher::<Commands>()?,
            states: bus.subscriber::<RobotStates>()?,
            frames: bus.subscriber::<Frames>()?,
            embeddings: bus.subscriber::<Embeddings>()?,
            bus,
            latest: None,
            // Job ids only need to be unique among this pipeline's recent jobs.
            next_job: (monotonic_ns() / 1000) % 1_000_000_000 + 1,
        })
    }

    /// The bus (for extra subscriptions).
    pub fn bus(&self) -> &Bus {
        &self.bus
    }

    /// A fresh job id.
    pub fn job_id(&mut self) -> u64 {
        self.next_job += 1;
        self.next_job
    }

    /// Sends a command.
    pub fn send(&self, cmd: SupervisorCommand) -> Result<()> {
        let mut cmd = cmd;
        cmd.trace.stamp(Stage::Published);
        self.commands
            .send_copy(cmd)
            .map(|_| ())
            .map_err(|e| anyhow::anyhow!("sending {:?}: {e:?}", cmd.kind))
    }

    /// Drains the robot-state buffer, calling `each` on every state in order, and returns the
    /// newest state seen so far.
    pub fn drain_states(
        &mut self,
        mut each: impl FnMut(&RobotState),
    ) -> Result<Option<RobotState>> {
        while let Some(s) = self.states.receive()? {
            each(&s);
            self.latest = Some(*s);
        }
        Ok(self.latest)
    }

    /// Waits for a robot state that satisfies `ok`.
    pub fn wait_state(
        &mut self,
        what: &str,
        timeout: Duration,
        mut ok: impl FnMut(&RobotState) -> bool,
    ) -> Result<RobotState> {
        let end = Instant::now() + timeout;
        loop {
            let mut hit = None;
            self.drain_states(|s| {
                if hit.is_none() && ok(s) {
                    hit = Some(*s);
                }
            })?;
            if let Some(s) = hit {
                return Ok(s);
            }
            if Instant::now() > end {
                bail!("timed out after {timeout:?} waiting for {what}");
            }
            std::thread::sleep(POLL);
        }
    }

    /// The newest robot state (waits for the first one).
    pub fn robot_state(&mut self) -> Result<RobotState> {
        self.drain_states(|_| {})?;
        match self.latest {
            Some(s) => Ok(s),
            None => {
                let ns = self.bus.namespace().to_string();
                self.wait_state("the first robot state", Duration::from_secs(10), |_| true)
                    .with_context(|| {
                        format!(
                            "no robot state in namespace `{ns}`: is the pipeline running \
                             (`supervisor run`)?"
                        )
                    })
            }
        }
    }

    /// Sends `cmd` with a fresh job id in `arg` (unless `keep_arg`), then waits for the job
    /// to end, calling `each` on every robot state meanwhile.
    pub fn run_job(
        &mut self,
        cmd: SupervisorCommand,
        keep_arg: bool,
        timeout: Duration,
        each: impl FnMut(&RobotState),
    ) -> Result<JobOutcome> {
        self.run_job_watched(cmd, keep_arg, timeout, each, |_| Ok(()))
    }

    /// [`Self::run_job`], also calling `tick` with the client at every poll (about once a
    /// millisecond), so a watcher can send commands while the job runs (e.g. re-send a goal to
    /// a restarted perception). An error from `tick` halts the arm and ends the wait.
    pub fn run_job_watched(
        &mut self,
        mut cmd: SupervisorCommand,
        keep_arg: bool,
        timeout: Duration,
        mut each: impl FnMut(&RobotState),
        mut tick: impl FnMut(&Self) -> Result<()>,
    ) -> Result<JobOutcome> {
        if !keep_arg {
            cmd.arg = self.job_id();
        }
        let id = cmd.arg;
        self.drain_states(|_| {})?;
        let start = Instant::now();
        self.send(cmd)?;
        let mut ended = None;
        let mut seen_running = false;
        while start.elapsed() < timeout {
            self.drain_states(|s| {
                if s.job_id != id || ended.is_some() {
                    return;
                }
                each(s);
                match s.job_state {
                    JobState::Running => seen_running = true,
                    state if state.ended() => ended = Some(*s),
                    _ => {}
                }
            })?;
            if let Some(last) = ended {
                return Ok(JobOutcome {
                    state: last.job_state,
                    steps: last.job_steps,
                    elapsed: start.elapsed(),
                    last,
                });
            }
            if let Err(e) = tick(self) {
                let _ = self.halt();
                return Err(e);
            }
            std::thread::sleep(POLL);
        }
        let last = self.robot_state()?;
        self.halt()?;
        if !seen_running {
            bail!(
                "control never started {:?} job {id} within {timeout:?} (is control_proc running?)",
                cmd.kind
            );
        }
        Ok(JobOutcome {
            state: JobState::Running,
            steps: last.job_steps,
            elapsed: start.elapsed(),
            last,
        })
    }

    /// Sends `cmd` (a job that runs until it is told to stop, such as velocity mode) with a
    /// fresh job id, calls `each` on its robot states until `stop` returns true, then halts
    /// the arm. Fails, halting too, when the job ends or another job takes its place first,
    /// or when control does not start it within `start_timeout`.
    pub fn run_open_job(
        &mut self,
        mut cmd: SupervisorCommand,
        start_timeout: Duration,
        mut each: impl FnMut(&RobotState),
        mut stop: impl FnMut() -> bool,
    ) -> Result<()> {
        cmd.arg = self.job_id();
        let id = cmd.arg;
        self.drain_states(|_| {})?;
        let start = Instant::now();
        self.send(cmd)?;
        let (mut started, mut lost) = (false, None);
        let outcome = loop {
            self.drain_states(|s| {
                if lost.is_some() {
                    return;
                }
                if s.job_id == id && s.job_state == JobState::Running {
                    started = true;
                    each(s);
                } else if started {
                    lost = Some((s.job_id, s.job_state));
                }
            })?;
            if let Some((job, state)) = lost {
                break Err(anyhow::anyhow!(
                    "control left {:?} job {id} (now job {job}, {state:?})",
                    cmd.kind
                ));
            }
            if !started && start.elapsed() > start_timeout {
                break Err(anyhow::anyhow!(
                    "control never started {:?} job {id} within {start_timeout:?} (is \
                     control_proc running?)",
                    cmd.kind
                ));
            }
            if started && stop() {
                break Ok(());
            }
            std::thread::sleep(POLL);
        };
        self.halt()?;
        outcome
    }

    /// Commands zero velocity and drops any job.
    pub fn halt(&self) -> Result<()> {
        self.send(SupervisorCommand::new(
            node::names::CONTROL,
            CommandKind::Halt,
        ))
    }

    /// Moves the arm to `world_from_ee` with the scripted law.
    pub fn go_to(&mut self, world_from_ee: &Isometry3<f64>, timeout: Duration) -> Result<()> {
        let mut cmd = SupervisorCommand::new(node::names::CONTROL, CommandKind::GoToPose);
        cmd.pose = Pose::from(world_from_ee);
        let out = self.run_job(cmd, false, timeout, |_| {})?;
        match out.state {
            JobState::Done => Ok(()),
            s => bail!("go-to-pose ended {s:?}"),
        }
    }

    /// Simulator only: teleports the arm to `world_from_ee` at rest, and waits until the
    /// state says it is there.
    pub fn reset_arm(&mut self, world_from_ee: &Isometry3<f64>) -> Result<()> {
        let mut cmd = SupervisorCommand::new(node::names::CONTROL, CommandKind::ResetArm);
        cmd.pose = Pose::from(world_from_ee);
        self.send(cmd)?;
        let goal = *world_from_ee;
        self.wait_state("the arm reset", Duration::from_secs(5), |s| {
            let p = s.world_from_ee.to_isometry();
            (p.translation.vector - goal.translation.vector).norm() < 1e-4
                && p.rotation.angle_to(&goal.rotation) < 1e-4
        })
        .map(|_| ())
    }

    /// Simulator only: places object `index` at (`x`, `y`) with `yaw` (radians).
    pub fn set_object_pose(&self, index: usize, x: f64, y: f64, yaw: f64) -> Result<()> {
        let mut cmd = SupervisorCommand::new(node::names::CAMERA, CommandKind::SetObjectPose);
        cmd.arg = index as u64;
        cmd.pose = Pose::from(Isometry3::new(
            nalgebra::Vector3::new(x, y, 0.0),
            nalgebra::Vector3::z() * yaw,
        ));
        self.send(cmd)
    }

    /// The first frame captured after `after_ns` (CLOCK_MONOTONIC), as an owned image.
    pub fn frame_after(&mut self, after_ns: u64, timeout: Duration) -> Result<RgbdImage> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            while let Some(f) = self.frames.receive()? {
                if f.trace.at(Stage::Captured).unwrap_or(0) > after_ns && f.width > 0 {
                    return Ok(RgbdImage::from_frame(&f));
                }
            }
            std::thread::sleep(POLL);
        }
        bail!("no camera frame within {timeout:?} (is camera_proc running?)")
    }

    /// A frame captured after `after_ns` together with the embedding perception published
    /// for that very frame. Perception skips frames to stay current, so frames are kept
    /// until the embedding of one of them arrives, or until an embedding of a later frame
    /// shows perception has passed them (it takes frames in capture order).
    pub fn frame_with_embedding(
        &mut self,
        after_ns: u64,
        timeout: Duration,
    ) -> Result<(RgbdImage, Embedding)> {
        // 1.6 s of frames at 30 Hz (about 72 MB, only ever while perception lags): a frame's
        // embedding can take that long on a shared 2-core machine, where perception's two
        // passes get under half a core. 16 frames (0.5 s) matched none there, ever.
        const KEEP: usize = 48;
        let mut kept: std::collections::VecDeque<RgbdImage> = std::collections::VecDeque::new();
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            while let Some(f) = self.frames.receive()? {
                if f.trace.at(Stage::Captured).unwrap_or(0) > after_ns && f.width > 0 {
                    if kept.len() == KEEP {
                        kept.pop_front();
                    }
                    kept.push_back(RgbdImage::from_frame(&f));
                }
            }
            while let Some(e) = self.embeddings.receive()? {
                if let Some(i) = kept.iter().position(|f| f.seq == e.trace.seq && e.dim > 0) {
                    let image = kept.remove(i).expect("index from position");
                    return Ok((image, *e));
                }
                kept.retain(|f| f.seq > e.trace.seq);
            }
            std::thread::sleep(POLL);
        }
        bail!(
            "no frame with its embedding within {timeout:?} (are camera_proc and perception_proc up?)"
        )
    }

    /// The embedding of the first frame captured after `after_ns`.
    pub fn embedding_after(&mut self, after_ns: u64, timeout: Duration) -> Result<Embedding> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            while let Some(e) = self.embeddings.receive()? {
                if e.trace.at(Stage::Captured).unwrap_or(0) > after_ns && e.dim > 0 {
                    return Ok(*e);
                }
            }
            std::thread::sleep(POLL);
        }
        bail!("perception published no embedding within {timeout:?} (is perception_proc up?)")
    }

    /// Waits until the arm is at rest (twist under 1 mm/s and 0.01 rad/s).
    pub fn wait_at_rest(&mut self, timeout: Duration) -> Result<RobotState> {
        self.wait_state("the arm at rest", timeout, at_rest)
            .context("arm did not come to rest")
    }
}

/// Whether a state's twist is at rest.
pub fn at_rest(s: &RobotState) -> bool {
    twist_at_rest(&s.ee_twist)
}

/// Whether a twist `[vx, vy, vz, wx, wy, wz]` is rest: under 1 mm/s and 0.01 rad/s (the
/// judgement of [`at_rest`], and of what an operator's recording trims).
pub fn twist_at_rest(twist: &[f64; 6]) -> bool {
    let (v, w) = shm_types::convert::twist_parts(twist);
    v.norm() < 1e-3 && w.norm() < 1e-2
}
