//! DINOBot's three phases against a running pipeline: record a demonstration, then for a
//! task retrieve the best demo, servo onto its bottleneck view, and replay it.

use crate::client::PipelineClient;
use crate::memory::{Demo, DemoStore, NewDemo};
use crate::retrieval::{self, Ranked};
use crate::teacher::{self, Skill, TeacherParams};
use anyhow::{Context, Result, bail};
use control_proc::trajectory::{Trajectory, TrajectorySample};
use nalgebra::Isometry3;
use shm_types::{CommandKind, ControlMode, JobState, RobotState, Stage, SupervisorCommand};
use std::time::Duration;

/// How long to wait for each phase.
#[derive(Debug, Clone, Copy)]
pub struct Timeouts {
    /// Perception's first embedding (the model may be preparing on first use).
    pub perception: Duration,
    /// Servoing onto the bottleneck.
    pub align: Duration,
    /// Replaying a demo.
    pub replay: Duration,
}

impl Default for Timeouts {
    fn default() -> Self {
        Self {
            perception: Duration::from_secs(180),
            align: Duration::from_secs(40),
            replay: Duration::from_secs(60),
        }
    }
}

/// A recorded motion plus, when the gripper closed during it, the tool pose at that moment.
pub struct Recording {
    /// The motion, as twists derived from the robot state.
    pub trajectory: Trajectory,
    /// World-from-ee when the gripper command first closed.
    pub ee_at_close: Option<Isometry3<f64>>,
}

/// Turns the robot states of a running job into trajectory samples.
#[derive(Default)]
struct Recorder {
    t0: Option<u64>,
    samples: Vec<TrajectorySample>,
    ee_at_close: Option<Isometry3<f64>>,
    was_open: bool,
}

impl Recorder {
    fn take(&mut self, s: &RobotState) {
        if s.job_state != JobState::Running {
            return;
        }
        let stamp = s.trace.at(Stage::Captured).unwrap_or(0);
        let t0 = *self.t0.get_or_insert(stamp);
        self.samples.push(TrajectorySample {
            t: stamp.saturating_sub(t0) as f64 * 1e-9,
            twist: s.ee_twist,
            gripper: s.gripper_command.clamp(0.0, 1.0),
        });
        // The closing edge, not the level: a gripper left closed by an earlier job reads
        // closed in the first states of this one.
        let closed = s.gripper_command > 0.5;
        if closed && self.was_open && self.ee_at_close.is_none() {
            self.ee_at_close = Some(s.world_from_ee.to_isometry());
        }
        self.was_open = !closed;
    }

    fn finish(self) -> Recording {
        Recording {
            trajectory: Trajectory {
                samples: self.samples,
            },
            ee_at_close: self.ee_at_close,
        }
    }
}

/// Plays `trajectory_file` on the arm and records what the arm did (twists from the robot
/// state, as on a real arm), returning the recording and how the replay ended.
pub fn replay_and_record(
    client: &mut PipelineClient,
    trajectory_file: &std::path::Path,
    timeout: Duration,
) -> Result<(Recording, JobState)> {
    let mut cmd = SupervisorCommand::new("control", CommandKind::StartReplay);
    cmd.path = shm_types::FixedStr::new(&trajectory_file.to_string_lossy());
    if cmd.path.as_str().len() != trajectory_file.as_os_str().len() {
        bail!(
            "trajectory path {} is too long for a command",
            trajectory_file.display()
        );
    }
    let mut rec = Recorder::default();
    let out = client.run_job(cmd, false, timeout, |s| {
        if s.mode == ControlMode::Replay {
            rec.take(s);
        }
    })?;
    Ok((rec.finish(), out.state))
}

/// What the simulator's teacher needs to know about the object.
pub struct SimObject {
    /// World pose of the object.
    pub pose: Isometry3<f64>,
    /// Height of its top face, metres.
    pub height: f64,
    /// Its class name.
    pub class: String,
}

/// A stored demo and the ground truth of its grasp.
pub struct RecordedDemo {
    /// The stored demo.
    pub demo: Demo,
    /// Object-relative tool pose when the gripper closed (sim ground truth).
    pub grasp_relative: Option<Isometry3<f64>>,
}

/// Records a demonstration with the simulator's scripted teacher: moves to the bottleneck
/// pose over `object`, takes the bottleneck frame (and its embedding from perception),
/// performs the task, and stores frame, recorded motion and embedding atomically.
pub fn record_sim_demo(
    client: &mut PipelineClient,
    store: &DemoStore,
    task: &str,
    object: &SimObject,
    params: &TeacherParams,
    timeouts: &Timeouts,
) -> Result<RecordedDemo> {
    let skill = Skill::from_task(task).with_context(|| {
        format!("the simulator's teacher knows `grasp` and `insert`, not `{task}`")
    })?;
    let bottleneck = teacher::bottleneck_pose(&object.pose, params);
    client.reset_arm(&bottleneck)?;
    client.wait_at_rest(Duration::from_secs(10))?;
    let (image, embedding) =
        client.frame_with_embedding(shm_types::monotonic_ns(), timeouts.perception)?;
    let script = teacher::script(skill, object.height, params);
    let script_file = tempfile::Builder::new()
        .prefix("teacher-")
        .suffix(".traj")
        .tempfile()?;
    script.save(script_file.path())?;
    let (recording, state) = replay_and_record(client, script_file.path(), timeouts.replay)?;
    if state != JobState::Done {
        bail!("the teacher's motion ended {state:?}; nothing was stored");
    }
    let demo = store.save(&NewDemo {
        task,
        object_class: Some(&object.class),
        bottleneck: &image,
        trajectory: &recording.trajectory,
        control_rate_hz: params.rate_hz,
    })?;
    demo.cache_embedding(embedding.model_tag, embedding.as_slice())?;
    Ok(RecordedDemo {
        demo,
        grasp_relative: teacher::grasp_relative_pose(&object.pose, recording.ee_at_close),
    })
}

/// The outcome of one stage (retrieve, align, replay).
#[derive(Debug)]
pub struct StageReport {
    /// Task name of the stage.
    pub task: String,
    /// Retrieved demo and its score.
    pub retrieved: Ranked,
    /// Runner-up, if any.
    pub runner_up: Option<Ranked>,
    /// How the servo ended.
    pub align_state: JobState,
    /// Estimates the servo applied.
    pub align_steps: u32,
    /// Servo wall time.
    pub align_time: Duration,
    /// How the replay ended (None when alignment failed and replay was skipped).
    pub replay_state: Option<JobState>,
    /// World-from-ee when the gripper closed during replay.
    pub ee_at_close: Option<Isometry3<f64>>,
    /// World-from-ee when alignment ended.
    pub ee_aligned: Isometry3<f64>,
}

impl StageReport {
    /// Whether the stage ran to the end.
    pub fn completed(&self) -> bool {
        self.align_state == JobState::Done && self.replay_state == Some(JobState::Done)
    }
}

/// How to align.
#[derive(Debug, Clone, Copy)]
pub struct AlignOptions {
    /// 4 (x, y, z, yaw) or 6 degrees of freedom.
    pub dof: u32,
}

/// Runs retrieve, align and replay for `task` on what the camera sees now, calling
/// `progress` with a line at each milestone.
pub fn run_stage(
    client: &mut PipelineClient,
    store: &DemoStore,
    task: &str,
    align: &AlignOptions,
    timeouts: &Timeouts,
    progress: &mut dyn FnMut(&str),
) -> Result<StageReport> {
    let (retrieved, runner_up) = retrieve(client, store, task, timeouts, progress)?;
    let goal = client.job_id();
    let mut set_goal = SupervisorCommand::new("perception", CommandKind::SetGoal);
    set_goal.arg = goal;
    set_goal.path = shm_types::FixedStr::new(&retrieved.demo.dir.to_string_lossy());
    client.send(set_goal)?;
    let mut servo = SupervisorCommand::new("control", CommandKind::StartServo);
    servo.arg = goal;
    servo.mode = align.dof;
    progress(&format!(
        "align: servoing to `{}` ({}-DOF)",
        retrieved.demo.meta.id, align.dof
    ));
    let mut last_steps = 0;
    let aligned = client.run_job(servo, true, timeouts.align, |s| {
        if s.job_steps >= last_steps + 10 {
            last_steps = s.job_steps;
            progress(&format!("align: {} estimates applied", s.job_steps));
        }
    });
    let _ = client.send(SupervisorCommand::new("perception", CommandKind::ClearGoal));
    let aligned = aligned?;
    progress(&format!(
        "align: {:?} after {} estimates in {:.1} s",
        aligned.state,
        aligned.steps,
        aligned.elapsed.as_secs_f64()
    ));
    let mut report = StageReport {
        task: task.to_string(),
        retrieved,
        runner_up,
        align_state: aligned.state,
        align_steps: aligned.steps,
        align_time: aligned.elapsed,
        replay_state: None,
        ee_at_close: None,
        ee_aligned: aligned.last.world_from_ee.to_isometry(),
    };
    if aligned.state != JobState::Done {
        client.halt()?;
        return Ok(report);
    }
    progress("replay: streaming the demo's twists");
    let (recording, state) = replay_and_record(
        client,
        &report.retrieved.demo.trajectory_path(),
        timeouts.replay,
    )?;
    progress(&format!("replay: {state:?}"));
    report.replay_state = Some(state);
    report.ee_at_close = recording.ee_at_close;
    Ok(report)
}

/// Ranks the demos of `task` against the live view; returns the best and the runner-up.
fn retrieve(
    client: &mut PipelineClient,
    store: &DemoStore,
    task: &str,
    timeouts: &Timeouts,
    progress: &mut dyn FnMut(&str),
) -> Result<(Ranked, Option<Ranked>)> {
    let (demos, skipped) = store.for_task(task)?;
    for s in &skipped {
        progress(&format!(
            "memory: skipped {}: {}",
            s.dir.display(),
            s.reason
        ));
    }
    if demos.is_empty() {
        bail!(
            "no usable demonstration of task `{task}` in {} (record one with `supervisor demo record --task {task}`)",
            store.root().display()
        );
    }
    client.wait_at_rest(Duration::from_secs(10))?;
    let live = client.embedding_after(shm_types::monotonic_ns(), timeouts.perception)?;
    let with_embeddings: Vec<(Demo, Vec<f32>)> = demos
        .into_iter()
        .filter_map(|d| match d.cached_embedding(live.model_tag) {
            Some(e) => Some((d, e)),
            None => {
                progress(&format!(
                    "memory: {} has no embedding for model {:016x}; re-record it",
                    d.meta.id, live.model_tag
                ));
                None
            }
        })
        .collect();
    let mut ranked = retrieval::rank(live.as_slice(), with_embeddings).into_iter();
    let best = ranked
        .next()
        .with_context(|| format!("no demonstration of `{task}` has an embedding for this model"))?;
    let runner_up = ranked.next();
    progress(&format!(
        "retrieve: `{}` (cosine {:.3}){}",
        best.demo.meta.id,
        best.score,
        runner_up
            .as_ref()
            .map(|r| format!(", runner-up `{}` ({:.3})", r.demo.meta.id, r.score))
            .unwrap_or_default()
    ));
    Ok((best, runner_up))
}
