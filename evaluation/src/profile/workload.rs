//! The profile's workload on the simulator: every stage busy. A demo of the task (recorded
//! with the scripted teacher when the memory has none), then, until told to stop: displace the
//! object, put the arm back at the demo's start, set the goal and servo onto the bottleneck.

use anyhow::{Context, Result};
use dinobot::client::PipelineClient;
use dinobot::memory::{Demo, DemoStore};
use dinobot::retrieval;
use dinobot::task::{self, SimObject, Timeouts};
use nalgebra::{Isometry3, Vector3};
use perception_proc::turns::Turned;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use shm_types::{CommandKind, FixedStr, JobState, SupervisorCommand};
use sim::scene::SceneObject;
use sim::teacher::{self, TeacherParams};
use std::time::{Duration, Instant};

/// How the object is displaced between servos.
#[derive(Debug, Clone)]
pub struct WorkloadOptions {
    /// Task whose demo is servoed to.
    pub task: String,
    /// Alignment degrees of freedom (4 or 6).
    pub dof: u32,
    /// Largest shift of the object, metres (uniform in a square).
    pub max_shift_m: f64,
    /// Largest rotation, degrees.
    pub max_yaw_deg: f64,
    /// Random seed of the displacements.
    pub seed: u64,
}

/// What ran, for the report.
#[derive(Debug, Clone, Default, Serialize)]
pub struct WorkloadSummary {
    /// One line saying what the pipeline did.
    pub description: String,
    /// Demo servoed to.
    pub demo_id: String,
    /// Whether it was recorded for this profile (the memory had none for the task).
    pub recorded_demo: bool,
    /// Servos started.
    pub servos: u32,
    /// Servos that converged.
    pub converged: u32,
    /// Servos that ended without success.
    pub failed: u32,
    /// Servos cut short (the profile ended, or the align timeout passed).
    pub cut_short: u32,
    /// Estimates the servos applied, summed.
    pub estimates_applied: u64,
}

/// Intervals between consecutive robot states (by their `Captured` stamps), as the
/// workload's own subscription sees them: a windowed view of the control period that exists
/// with or without the recorder, since the workload follows the states either way.
#[derive(Debug, Default)]
pub struct StateIntervals {
    /// (capture stamp of the later state, interval) pairs, ns.
    pub samples: Vec<(u64, u64)>,
    last: Option<(u64, u64)>,
}

impl StateIntervals {
    /// Takes one state; only consecutive sequence numbers make an interval.
    pub fn note(&mut self, s: &shm_types::RobotState) {
        let Some(at) = s.trace.at(shm_types::Stage::Captured) else {
            return;
        };
        if let Some((seq, prev)) = self.last
            && s.trace.seq == seq + 1
            && at >= prev
        {
            self.samples.push((at, at - prev));
        }
        self.last = Some((s.trace.seq, at));
    }
}

/// The demo to servo to and the object pose it was taught on.
pub struct Prepared {
    demo: Demo,
    object_pose: Isometry3<f64>,
    recorded: bool,
}

/// Finds a demo of `task` in `store` that matches the live view, or records one with the
/// teacher on `object` (object 0 of the scene, put back at its scene pose first).
pub fn prepare(
    client: &mut PipelineClient,
    store: &DemoStore,
    task: &str,
    object: &SceneObject,
    say: &dyn Fn(&str),
) -> Result<Prepared> {
    let pose = object.world_pose();
    client.set_object_pose(
        0,
        pose.translation.x,
        pose.translation.y,
        pose.rotation.euler_angles().2,
    )?;
    let params = TeacherParams::default();
    let timeouts = Timeouts::default();
    let (demos, _) = store.for_task(task)?;
    if !demos.is_empty() {
        client.reset_arm(&teacher::bottleneck_pose(&pose, &params))?;
        let live = client.embedding_after(shm_types::monotonic_ns(), timeouts.perception)?;
        // The embedding cached at recording, as the demo lay: the workload needs a demo to
        // servo to, not the best ranking.
        let usable: Vec<(Demo, Turned)> = demos
            .into_iter()
            .filter_map(|d| {
                d.cached_embedding(live.model_tag, live.kind)
                    .map(|e| (d, Turned::one(e)))
            })
            .collect();
        let ranked = retrieval::rank(live.as_slice(), live.kind, usable);
        if let Some(best) = ranked.into_iter().next() {
            say(&format!(
                "workload: servoing to stored demo `{}` (cosine {:.3})",
                best.demo.meta.id, best.score
            ));
            return Ok(Prepared {
                demo: best.demo,
                object_pose: pose,
                recorded: false,
            });
        }
    }
    say(&format!(
        "workload: no usable `{task}` demo in {}; the scripted teacher records one",
        store.root().display()
    ));
    let sim = SimObject {
        pose,
        height: object.height,
        class: object.class.clone(),
    };
    let rec = task::record_sim_demo(client, store, task, &sim, &params, &timeouts)?;
    say(&format!("workload: recorded demo `{}`", rec.demo.meta.id));
    Ok(Prepared {
        demo: rec.demo,
        object_pose: pose,
        recorded: true,
    })
}

/// Displaces the object and servos onto the demo's bottleneck, over and over, until `stop`
/// says so; the arm is halted and the goal cleared before returning. The summary covers the
/// servos run even when an error ended the loop (returned beside it).
pub fn servo_loop(
    client: &mut PipelineClient,
    prepared: &Prepared,
    opts: &WorkloadOptions,
    intervals: &mut StateIntervals,
    stop: &dyn Fn() -> bool,
) -> (WorkloadSummary, Result<()>) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(opts.seed);
    let params = TeacherParams::default();
    let start_pose = teacher::bottleneck_pose(&prepared.object_pose, &params);
    let align_timeout = Timeouts::default().align;
    let mut summary = WorkloadSummary {
        demo_id: prepared.demo.meta.id.clone(),
        recorded_demo: prepared.recorded,
        ..WorkloadSummary::default()
    };
    let result = (|| {
        while !stop() {
            let moved = displaced(&prepared.object_pose, opts, &mut rng);
            client.set_object_pose(
                0,
                moved.translation.x,
                moved.translation.y,
                moved.rotation.euler_angles().2,
            )?;
            client.reset_arm(&start_pose)?;
            let (state, steps) = servo_once(
                client,
                &prepared.demo,
                opts.dof,
                align_timeout,
                intervals,
                stop,
            )?;
            summary.servos += 1;
            summary.estimates_applied += u64::from(steps);
            match state {
                JobState::Done => summary.converged += 1,
                JobState::Failed | JobState::Settled => summary.failed += 1,
                _ => summary.cut_short += 1,
            }
        }
        Ok(())
    })();
    let halted = client.halt();
    let cleared = client.send(SupervisorCommand::new(
        node::names::PERCEPTION,
        CommandKind::ClearGoal,
    ));
    summary.description = format!(
        "simulator: demo `{}`{}; object displaced up to +-{:.0} cm / +-{:.0} deg (seed {}), arm \
         reset to the demo's start, {}-DOF servo to the bottleneck, repeated: {} servos \
         ({} converged, {} failed, {} cut short), {} estimates applied",
        summary.demo_id,
        if summary.recorded_demo {
            " (recorded by the scripted teacher for this profile)"
        } else {
            " (from the demo memory)"
        },
        opts.max_shift_m * 100.0,
        opts.max_yaw_deg,
        opts.seed,
        opts.dof,
        summary.servos,
        summary.converged,
        summary.failed,
        summary.cut_short,
        summary.estimates_applied
    );
    (summary, result.and(halted).and(cleared))
}

fn displaced(
    pose: &Isometry3<f64>,
    opts: &WorkloadOptions,
    rng: &mut rand::rngs::StdRng,
) -> Isometry3<f64> {
    let dx = rng.random_range(-opts.max_shift_m..=opts.max_shift_m);
    let dy = rng.random_range(-opts.max_shift_m..=opts.max_shift_m);
    let dyaw = rng
        .random_range(-opts.max_yaw_deg..=opts.max_yaw_deg)
        .to_radians();
    Isometry3::new(
        pose.translation.vector + Vector3::new(dx, dy, 0.0),
        Vector3::z() * (pose.rotation.euler_angles().2 + dyaw),
    )
}

/// One goal and servo; returns how the job ended (Running when cut short) and its steps.
fn servo_once(
    client: &mut PipelineClient,
    demo: &Demo,
    dof: u32,
    timeout: Duration,
    intervals: &mut StateIntervals,
    stop: &dyn Fn() -> bool,
) -> Result<(JobState, u32)> {
    let goal = client.job_id();
    let mut set_goal = SupervisorCommand::new(node::names::PERCEPTION, CommandKind::SetGoal);
    set_goal.arg = goal;
    set_goal.path = FixedStr::new(&demo.dir.to_string_lossy());
    if set_goal.path.as_str().len() != demo.dir.as_os_str().len() {
        anyhow::bail!(
            "demo folder {} is too long for a command",
            demo.dir.display()
        );
    }
    client.send(set_goal)?;
    let mut servo = SupervisorCommand::new(node::names::CONTROL, CommandKind::StartServo);
    servo.arg = goal;
    servo.mode = dof;
    client.drain_states(|_| {})?;
    client.send(servo).context("starting the servo")?;
    let start = Instant::now();
    let mut last = (JobState::Running, 0);
    while !stop() && start.elapsed() < timeout {
        let mut ended = None;
        client.drain_states(|s| {
            intervals.note(s);
            if s.job_id == goal {
                last = (s.job_state, s.job_steps);
                if s.job_state.ended() {
                    ended.get_or_insert(last);
                }
            }
        })?;
        if let Some(end) = ended {
            return Ok(end);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    client.halt()?;
    Ok((JobState::Running, last.1))
}
