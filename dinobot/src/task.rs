//! DINOBot's three phases against a running pipeline: record a demonstration, then for a
//! task retrieve the best demo, servo onto its bottleneck view, and replay it.

use crate::client::PipelineClient;
use crate::memory::{Demo, DemoStore, NewDemo};
use crate::retrieval::{self, Embedder, Ranked, RetrievalError};
use anyhow::{Context, Result, bail};
use iceoryx2::port::subscriber::Subscriber;
use motion::trajectory::{Trajectory, TrajectorySample};
use nalgebra::Isometry3;
use perception_proc::turns::Turned;
use shm_types::bus::Ipc;
use shm_types::topics::{Alignments, Heartbeats};
use shm_types::{
    AlignmentEstimate, CommandKind, ControlMode, EmbeddingKind, EstimateStatus, Heartbeat,
    JobFailure, JobState, RobotState, Stage, SupervisorCommand, monotonic_ns,
};
use sim::teacher::{self, GripperEdges, Skill, TeacherParams};
use std::time::{Duration, Instant};

/// The process that aligns (command address and heartbeat name).
use node::names::PERCEPTION;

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
            // Control's own `servo.timeout_s` ends a servo first; this only catches a
            // control that stopped answering, and leaves room for a perception restart.
            align: Duration::from_secs(90),
            replay: Duration::from_secs(60),
        }
    }
}

/// A recorded motion plus where the tool was at the gripper's edges during it.
pub struct Recording {
    /// The motion, as twists derived from the robot state.
    pub trajectory: Trajectory,
    /// Where the gripper first closed and first opened.
    pub gripper: GripperEdges,
    /// The gripper's measured opening at each sample (what it did, not what it was told).
    pub gripper_positions: Vec<f32>,
}

/// Turns the robot states of a running job into trajectory samples.
#[derive(Default)]
pub(crate) struct Recorder {
    t0: Option<u64>,
    samples: Vec<TrajectorySample>,
    gripper: GripperEdges,
    gripper_positions: Vec<f32>,
}

impl Recorder {
    pub(crate) fn take(&mut self, s: &RobotState) {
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
        self.gripper
            .observe(s.gripper_command, s.world_from_ee.to_isometry());
        self.gripper_positions.push(s.gripper);
    }

    pub(crate) fn finish(self) -> Recording {
        Recording {
            trajectory: Trajectory {
                samples: self.samples,
            },
            gripper: self.gripper,
            gripper_positions: self.gripper_positions,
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
    let mut cmd = SupervisorCommand::new(node::names::CONTROL, CommandKind::StartReplay);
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

/// A stored demo and the ground truth its repetitions are judged against.
pub struct RecordedDemo {
    /// The stored demo.
    pub demo: Demo,
    /// Object-relative tool pose at the skill's judged moment ([`Skill::judged_pose`]: the
    /// grasp, or an insert's release), from the simulator's ground truth.
    pub judged_relative: Option<Isometry3<f64>>,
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
    demo.cache_embedding(embedding.model_tag, embedding.kind, embedding.as_slice())?;
    Ok(RecordedDemo {
        demo,
        judged_relative: teacher::object_relative_pose(
            &object.pose,
            skill.judged_pose(&recording.gripper),
        ),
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
    /// Why, when it failed.
    pub align_failure: JobFailure,
    /// Estimates the servo applied.
    pub align_steps: u32,
    /// Servo wall time.
    pub align_time: Duration,
    /// How the replay ended (None when alignment failed and replay was skipped).
    pub replay_state: Option<JobState>,
    /// Where the tool was at the gripper's edges during replay.
    pub gripper: GripperEdges,
    /// World-from-ee when alignment ended.
    pub ee_aligned: Isometry3<f64>,
    /// For each perception restart during the servo: the time from its last estimate (or
    /// the restart, if it had none) to the restarted one's first valid estimate.
    pub perception_back_after: Vec<Duration>,
}

impl StageReport {
    /// How alignment ended, with the controller's reason when it failed.
    pub fn alignment(&self) -> String {
        match self.align_state {
            JobState::Running => "not ended within the task's time limit".into(),
            state => format!("{state:?}{}", failure_suffix(state, self.align_failure)),
        }
    }

    /// Whether the stage ran to the end (the alignment verified, or settled unverified).
    pub fn completed(&self) -> bool {
        self.align_state.went_through() && self.replay_state == Some(JobState::Done)
    }
}

/// `": <the controller's reason>"` after a job that failed; nothing otherwise.
fn failure_suffix(state: JobState, failure: JobFailure) -> String {
    if state == JobState::Failed {
        format!(": {failure}")
    } else {
        String::new()
    }
}

/// How to align.
#[derive(Debug, Clone, Copy)]
pub struct AlignOptions {
    /// 4 (x, y, z, yaw) or 6 degrees of freedom.
    pub dof: u32,
}

/// Runs retrieve, align and replay for `task` on what the camera sees now, calling
/// `progress` with a line at each milestone. `embedder` embeds demos that lack the live
/// embedding's kind (it opens a model only then).
pub fn run_stage(
    client: &mut PipelineClient,
    store: &DemoStore,
    task: &str,
    align: &AlignOptions,
    timeouts: &Timeouts,
    embedder: &mut Embedder,
    progress: &mut dyn FnMut(&str),
) -> Result<StageReport> {
    let (retrieved, runner_up) = retrieve(client, store, task, timeouts, embedder, progress)?;
    let goal = client.job_id();
    let mut set_goal = SupervisorCommand::new(PERCEPTION, CommandKind::SetGoal);
    set_goal.arg = goal;
    set_goal.path = shm_types::FixedStr::new(&retrieved.demo.dir.to_string_lossy());
    let mut keeper = GoalKeeper::new(client, set_goal)?;
    keeper.send(client)?;
    let mut servo = SupervisorCommand::new(node::names::CONTROL, CommandKind::StartServo);
    servo.arg = goal;
    servo.mode = align.dof;
    progress(&format!(
        "align: servoing to `{}` ({}-DOF)",
        retrieved.demo.meta.id, align.dof
    ));
    let mut last_steps = 0;
    // Both the state callback and the goal keeper report progress.
    let progress = std::cell::RefCell::new(progress);
    let aligned = client.run_job_watched(
        servo,
        true,
        timeouts.align,
        |s| {
            if s.job_steps >= last_steps + 10 {
                last_steps = s.job_steps;
                (progress.borrow_mut())(&format!("align: {} estimates applied", s.job_steps));
            }
        },
        |c| keeper.tick(c, &mut |m| (progress.borrow_mut())(m)),
    );
    let progress = progress.into_inner();
    let _ = client.send(SupervisorCommand::new(PERCEPTION, CommandKind::ClearGoal));
    let aligned = aligned?;
    let failure = aligned.last.job_failure;
    progress(&format!(
        "align: {:?} after {} estimates in {:.1} s{}",
        aligned.state,
        aligned.steps,
        aligned.elapsed.as_secs_f64(),
        failure_suffix(aligned.state, failure)
    ));
    let mut report = StageReport {
        task: task.to_string(),
        retrieved,
        runner_up,
        align_state: aligned.state,
        align_failure: failure,
        align_steps: aligned.steps,
        align_time: aligned.elapsed,
        replay_state: None,
        gripper: GripperEdges::default(),
        ee_aligned: aligned.last.world_from_ee.to_isometry(),
        perception_back_after: keeper.recoveries,
    };
    if !aligned.state.went_through() {
        client.halt()?;
        return Ok(report);
    }
    if aligned.state == JobState::Settled {
        progress(
            "align: settled without a confident estimate (control.servo.settle_estimates): the pose is \
             the features' best, unverified",
        );
    }
    progress("replay: streaming the demo's twists");
    let (recording, state) = replay_and_record(
        client,
        &report.retrieved.demo.trajectory_path(),
        timeouts.replay,
    )?;
    progress(&format!("replay: {state:?}"));
    report.replay_state = Some(state);
    report.gripper = recording.gripper;
    Ok(report)
}

/// The live view's retrieval embedding, wherever it was computed.
struct Live {
    values: Vec<f32>,
    kind: EmbeddingKind,
    model_tag: u64,
}

/// The live object's patch set, embedded in this process from the next camera frame: a set
/// is longer than perception's embedding payload holds (perception publishes its mean).
/// One whole-frame and one crop pass here, once per retrieval (twice when the arm rises to
/// look wider, as for a published embedding without an object crop: [`look_wider`]).
fn live_set(
    client: &mut PipelineClient,
    embedder: &mut Embedder,
    here: &Isometry3<f64>,
    timeouts: &Timeouts,
    progress: &mut dyn FnMut(&str),
) -> Result<Live> {
    let kind = EmbeddingKind::ObjectPatchSet;
    let live = set_of_next_frame(client, embedder, timeouts)?;
    if live.kind == kind {
        return Ok(live);
    }
    let first = client.embedding_after(monotonic_ns(), timeouts.perception)?;
    let wider = look_wider(client, here, first, kind.published(), timeouts, progress)?;
    if wider.kind != kind.published() {
        return Ok(live);
    }
    set_of_next_frame(client, embedder, timeouts)
}

fn set_of_next_frame(
    client: &mut PipelineClient,
    embedder: &mut Embedder,
    timeouts: &Timeouts,
) -> Result<Live> {
    let frame = client.frame_after(monotonic_ns(), timeouts.perception)?;
    let e = embedder.embed(&frame, EmbeddingKind::ObjectPatchSet)?;
    Ok(Live {
        values: e.values,
        kind: e.kind,
        model_tag: embedder.perception()?.model_tag(),
    })
}

/// Ranks the demos of `task` against the live view; returns the best and the runner-up.
fn retrieve(
    client: &mut PipelineClient,
    store: &DemoStore,
    task: &str,
    timeouts: &Timeouts,
    embedder: &mut Embedder,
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
    let here = client
        .wait_at_rest(Duration::from_secs(10))?
        .world_from_ee
        .to_isometry();
    // The kind `[perception] embedding` sets: a live embedding of another kind fell back.
    let wanted = embedder.kind()?;
    let live = if wanted == EmbeddingKind::ObjectPatchSet {
        live_set(client, embedder, &here, timeouts, progress)?
    } else {
        let mut live = client.embedding_after(shm_types::monotonic_ns(), timeouts.perception)?;
        if live.kind != wanted {
            live = look_wider(client, &here, live, wanted, timeouts, progress)?;
        }
        Live {
            values: live.as_slice().to_vec(),
            kind: live.kind,
            model_tag: live.model_tag,
        }
    };
    if live.kind != wanted {
        progress(&format!(
            "retrieve: perception sent a `{}` embedding (no object crop in view), ranking by it",
            live.kind.name()
        ));
    }
    let mut with_embeddings: Vec<(Demo, Turned)> = Vec::new();
    for d in demos {
        match retrieval::demo_embedding(&d, live.model_tag, live.kind, embedder) {
            Ok((e, computed)) => {
                if computed {
                    progress(&format!(
                        "memory: {} embedded (`{}`) from its bottleneck and cached",
                        d.meta.id,
                        live.kind.name()
                    ));
                }
                with_embeddings.push((d, e));
            }
            // A model mismatch or a broken model holds for every demo: say it once.
            Err(
                e @ (RetrievalError::OtherModel { .. }
                | RetrievalError::Perception(_)
                | RetrievalError::Config(_)),
            ) => {
                return Err(e.into());
            }
            Err(e) => progress(&format!("memory: skipped {}: {e}", d.meta.id)),
        }
    }
    let mut ranked = retrieval::rank(&live.values, live.kind, with_embeddings).into_iter();
    let best = ranked
        .next()
        .with_context(|| format!("no demonstration of `{task}` has a usable bottleneck"))?;
    let runner_up = ranked.next();
    progress(&format!(
        "retrieve: `{}` ({} score {:.3}){}",
        best.demo.meta.id,
        live.kind.name(),
        best.score,
        runner_up
            .as_ref()
            .map(|r| format!(", runner-up `{}` ({:.3})", r.demo.meta.id, r.score))
            .unwrap_or_default()
    ));
    Ok((best, runner_up))
}

/// How far the arm rises to look again when the view holds no object crop to embed: from
/// the demo's start height (camera 0.43 m above the table) to perception's default
/// `search_height_m` (0.65 m), where the view on the table is half as wide again.
pub const LOOK_WIDER_RISE_M: f64 = 0.22;

/// The embedding of a wider view, the arm raised from `here` (at rest) by
/// [`LOOK_WIDER_RISE_M`], for a `first` embedding that fell back from the object's crop
/// (nothing above the table in view, or the object filling it): ranking an empty table
/// against the demos picks one at random. The first embedding when the arm cannot rise (the
/// workspace's top).
///
/// When the wider view shows the object the arm stays up, and the servo starts from there:
/// matching brings the camera down over the object in steps (`align::MATCH_MAX_STEP_M`).
/// Going back down first, to where the demo started, cost 2.2-3.4 s more per far start with
/// the same grasps (measured: `supervisor demo`, seeds 1, 2, 3, 5, 7 at 26 cm and 3 at 35 cm,
/// 6/6 either way), since the servo's own search then raised the camera again. When even
/// the wider view shows nothing the arm goes back down, where the servo's seek and search
/// take over as for any start.
fn look_wider(
    client: &mut PipelineClient,
    here: &Isometry3<f64>,
    first: shm_types::Embedding,
    wanted: shm_types::EmbeddingKind,
    timeouts: &Timeouts,
    progress: &mut dyn FnMut(&str),
) -> Result<shm_types::Embedding> {
    let mut up = *here;
    up.translation.vector.z += LOOK_WIDER_RISE_M;
    progress(&format!(
        "retrieve: no object crop in view (`{}` embedding): raising the arm {LOOK_WIDER_RISE_M:.2} m to look wider",
        first.kind.name()
    ));
    if let Err(e) = client.go_to(&up, Duration::from_secs(10)) {
        progress(&format!(
            "retrieve: the arm did not rise ({e:#}); ranking on the first view"
        ));
        client.halt()?;
        return Ok(first);
    }
    let wider = client.embedding_after(monotonic_ns(), timeouts.perception)?;
    if wider.kind != wanted {
        client.go_to(here, Duration::from_secs(10))?;
    }
    Ok(wider)
}

/// Keeps perception aligning to the servo's goal through a restart of perception.
///
/// A restarted perception starts without a goal, and the commands sent while it loads its
/// model reach nobody, so the goal is sent again whenever perception shows it lost it: its
/// heartbeat comes from a new pid, or it publishes `NoGoal` for a frame captured well after
/// the goal was sent. Re-sends are spaced by [`GoalKeeper::RESEND_EVERY`], so a goal that
/// perception rejects is not hammered.
pub struct GoalKeeper {
    set_goal: SupervisorCommand,
    heartbeats: Subscriber<Ipc, Heartbeat, ()>,
    alignments: Subscriber<Ipc, AlignmentEstimate, ()>,
    pid: Option<u32>,
    sent_ns: u64,
    last_sent: Option<Instant>,
    last_valid: Option<Instant>,
    outage: Option<Outage>,
    /// One entry per recovered restart: last old estimate to first new valid estimate.
    pub recoveries: Vec<Duration>,
}

/// Perception has lost the goal since `since`; estimates captured before `noticed_ns` are the
/// old run's.
struct Outage {
    since: Instant,
    noticed_ns: u64,
    resends: u32,
}

impl GoalKeeper {
    /// NoGoal estimates of frames captured within this long after a SetGoal may predate it.
    const GOAL_GRACE: Duration = Duration::from_millis(300);
    /// Shortest spacing of re-sends.
    const RESEND_EVERY: Duration = Duration::from_millis(500);

    /// Watches perception for the goal `set_goal` (a `SetGoal` command).
    pub fn new(client: &PipelineClient, set_goal: SupervisorCommand) -> Result<Self> {
        Ok(Self {
            set_goal,
            heartbeats: client.bus().subscriber::<Heartbeats>()?,
            alignments: client.bus().subscriber::<Alignments>()?,
            pid: None,
            sent_ns: 0,
            last_sent: None,
            last_valid: None,
            outage: None,
            recoveries: Vec::new(),
        })
    }

    /// Sends the goal (again).
    pub fn send(&mut self, client: &PipelineClient) -> Result<()> {
        self.sent_ns = monotonic_ns();
        self.last_sent = Some(Instant::now());
        client.send(self.set_goal)
    }

    /// Reads what perception published since the last call; re-sends the goal when it was
    /// lost, and reports through `progress` when perception is back.
    pub fn tick(&mut self, client: &PipelineClient, progress: &mut dyn FnMut(&str)) -> Result<()> {
        while let Some(hb) = self.heartbeats.receive()? {
            if hb.process.as_str() != PERCEPTION {
                continue;
            }
            match self.pid.replace(hb.pid) {
                Some(old) if old != hb.pid => {
                    progress(&format!(
                        "align: perception restarted (pid {old} -> {}); re-sending the goal",
                        hb.pid
                    ));
                    self.lost();
                }
                _ => {}
            }
        }
        while let Some(est) = self.alignments.receive()? {
            self.estimate(&est, progress);
        }
        let due = self
            .last_sent
            .is_none_or(|t| t.elapsed() >= Self::RESEND_EVERY);
        if due && let Some(outage) = &mut self.outage {
            outage.resends += 1;
            self.send(client)?;
        }
        Ok(())
    }

    fn lost(&mut self) {
        if self.outage.is_none() {
            self.outage = Some(Outage {
                since: self.last_valid.unwrap_or_else(Instant::now),
                noticed_ns: monotonic_ns(),
                resends: 0,
            });
            // The first re-send goes out at once.
            self.last_sent = None;
        }
    }

    fn estimate(&mut self, est: &AlignmentEstimate, progress: &mut dyn FnMut(&str)) {
        let captured = est.trace.at(Stage::Captured).unwrap_or(0);
        let grace = Self::GOAL_GRACE.as_nanos() as u64;
        if est.status == EstimateStatus::NoGoal && captured > self.sent_ns + grace {
            if self.outage.is_none() {
                progress("align: perception reports no goal; re-sending it");
            }
            self.lost();
            return;
        }
        if est.status != EstimateStatus::Valid || est.goal_id != self.set_goal.arg {
            return;
        }
        if let Some(outage) = &self.outage {
            if captured <= outage.noticed_ns {
                // Still the old run's backlog.
                return;
            }
            let back = outage.since.elapsed();
            progress(&format!(
                "align: perception back after {:.2} s (goal re-sent {} time{})",
                back.as_secs_f64(),
                outage.resends,
                if outage.resends == 1 { "" } else { "s" }
            ));
            tracing::info!(
                back_after_s = back.as_secs_f64(),
                "perception back after {:.2} s",
                back.as_secs_f64()
            );
            self.recoveries.push(back);
            self.outage = None;
        }
        self.last_valid = Some(Instant::now());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::topics::Commands;
    use shm_types::{Bus, FixedStr};

    fn beat(pid: u32) -> Heartbeat {
        Heartbeat {
            process: FixedStr::new(PERCEPTION),
            pid,
            ..Heartbeat::default()
        }
    }

    fn estimate(goal_id: u64, status: EstimateStatus) -> AlignmentEstimate {
        let mut e = AlignmentEstimate {
            goal_id,
            status,
            ..AlignmentEstimate::default()
        };
        e.trace.stamp(Stage::Captured);
        e
    }

    /// The SetGoal commands for `goal` that reached the fake perception so far.
    fn goals_received(
        commands: &iceoryx2::port::subscriber::Subscriber<Ipc, SupervisorCommand, ()>,
        goal: u64,
    ) -> usize {
        let mut n = 0;
        while let Some(c) = commands.receive().unwrap() {
            n += usize::from(
                c.kind == CommandKind::SetGoal && c.arg == goal && c.is_for(PERCEPTION),
            );
        }
        n
    }

    #[test]
    fn a_restarted_perception_gets_the_goal_again_and_its_return_is_timed() {
        let ns = format!("keeper{}", std::process::id());
        let _purge = shm_types::bus::PurgeOnDrop(ns.clone());
        let client = PipelineClient::connect(&ns, "task").unwrap();
        let fake = Bus::with_namespace("fake-perception", &ns, false).unwrap();
        let beats = fake.publisher::<Heartbeats>().unwrap();
        let estimates = fake.publisher::<Alignments>().unwrap();
        let commands = fake.subscriber::<Commands>().unwrap();
        let mut set_goal = SupervisorCommand::new(PERCEPTION, CommandKind::SetGoal);
        set_goal.arg = 42;
        let mut keeper = GoalKeeper::new(&client, set_goal).unwrap();
        let mut lines = Vec::new();
        let tick = |k: &mut GoalKeeper, lines: &mut Vec<String>| {
            k.tick(&client, &mut |m| lines.push(m.to_string())).unwrap()
        };
        // Subscribers connect on their first receive.
        assert_eq!(goals_received(&commands, 42), 0);
        tick(&mut keeper, &mut lines);
        keeper.send(&client).unwrap();
        assert_eq!(goals_received(&commands, 42), 1);

        // The first run aligns: nothing to do.
        beats.send_copy(beat(100)).unwrap();
        estimates
            .send_copy(estimate(42, EstimateStatus::Valid))
            .unwrap();
        tick(&mut keeper, &mut lines);
        assert_eq!(goals_received(&commands, 42), 0);

        // A new pid: the goal goes out again at once, and once more per spacing until the
        // new run aligns; its first valid estimate ends the outage.
        std::thread::sleep(Duration::from_millis(50));
        beats.send_copy(beat(101)).unwrap();
        tick(&mut keeper, &mut lines);
        assert_eq!(goals_received(&commands, 42), 1);
        tick(&mut keeper, &mut lines);
        assert_eq!(goals_received(&commands, 42), 0, "re-sends are spaced");
        estimates
            .send_copy(estimate(42, EstimateStatus::Valid))
            .unwrap();
        tick(&mut keeper, &mut lines);
        assert_eq!(keeper.recoveries.len(), 1);
        assert!(keeper.recoveries[0] >= Duration::from_millis(50));
        assert!(
            lines.iter().any(|l| l.contains("perception back after")),
            "{lines:?}"
        );

        // NoGoal for a frame taken well after the goal was sent: perception lost it.
        std::thread::sleep(GoalKeeper::GOAL_GRACE + GoalKeeper::RESEND_EVERY);
        estimates
            .send_copy(estimate(0, EstimateStatus::NoGoal))
            .unwrap();
        tick(&mut keeper, &mut lines);
        assert_eq!(goals_received(&commands, 42), 1);
        // Estimates for another goal do not end it; this goal's do.
        estimates
            .send_copy(estimate(7, EstimateStatus::Valid))
            .unwrap();
        tick(&mut keeper, &mut lines);
        assert_eq!(keeper.recoveries.len(), 1);
        estimates
            .send_copy(estimate(42, EstimateStatus::Valid))
            .unwrap();
        tick(&mut keeper, &mut lines);
        assert_eq!(keeper.recoveries.len(), 2);
    }

    #[test]
    fn no_goal_estimates_that_may_predate_the_goal_are_not_a_loss() {
        let ns = format!("keeperb{}", std::process::id());
        let _purge = shm_types::bus::PurgeOnDrop(ns.clone());
        let client = PipelineClient::connect(&ns, "task").unwrap();
        let fake = Bus::with_namespace("fake-perception", &ns, false).unwrap();
        let estimates = fake.publisher::<Alignments>().unwrap();
        let commands = fake.subscriber::<Commands>().unwrap();
        let mut set_goal = SupervisorCommand::new(PERCEPTION, CommandKind::SetGoal);
        set_goal.arg = 9;
        let mut keeper = GoalKeeper::new(&client, set_goal).unwrap();
        assert_eq!(goals_received(&commands, 9), 0);
        keeper.tick(&client, &mut |_| {}).unwrap();
        keeper.send(&client).unwrap();
        assert_eq!(goals_received(&commands, 9), 1);
        // Perception still working through frames from before the goal arrived.
        estimates
            .send_copy(estimate(0, EstimateStatus::NoGoal))
            .unwrap();
        std::thread::sleep(GoalKeeper::RESEND_EVERY);
        keeper.tick(&client, &mut |_| {}).unwrap();
        assert_eq!(goals_received(&commands, 9), 0);
    }
}
