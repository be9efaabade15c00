//! `perception_proc --config dinobot.toml [--name perception]`: DINOv2 perception on the
//! DINOBot bus. Takes the newest RGB-D frame, publishes its CLS embedding and, with a goal
//! set, the alignment estimate to the goal's bottleneck.
//!
//! Tool: `perception_proc prepare-model`. The benches and the match visualiser are
//! `supervisor bench perception|alignment` and `supervisor visualize`.

use anyhow::{Context, Result, anyhow};
use clap::{Parser, Subcommand};
use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use perception_proc::config::PerceptionConfig;
use perception_proc::graph_edit::Heads;
use perception_proc::model::ModelError;
use perception_proc::pacing::{Pacing, StepCost};
use perception_proc::pipeline::PerceptionError;
use perception_proc::worker::{self, Event, FrameResult, Health, Job, LiveFrame};
use perception_proc::{affinity, align, model};
use shm_types::bus::Ipc;
use shm_types::topics::{Alignments, Commands, Embeddings, Frames, Heartbeats, RobotStates};
use shm_types::{
    AlignmentEstimate, Bus, CommandKind, EMBEDDING_MAX_DIM, Embedding, FixedStr, Heartbeat,
    JobState, Pose, ProcessState, RgbdFrame, RobotState, Stage, SupervisorCommand,
};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::mpsc::RecvTimeoutError;
use std::time::{Duration, Instant};

/// Command line.
#[derive(Parser, Debug)]
#[command(about = "DINOv2 perception for DINOBot: embeddings and alignment estimates on the bus")]
struct Args {
    /// The process-graph file (`dinobot.toml`); reads `[perception]`.
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Process name: node name, heartbeat name and command address.
    #[arg(long, default_value = "perception")]
    name: String,
    #[command(subcommand)]
    command: Option<Tool>,
}

#[derive(Subcommand, Debug)]
enum Tool {
    /// Fetch (first use) and prepare the ONNX model and runtime, then print their paths.
    PrepareModel {
        /// Descriptor block.
        #[arg(long)]
        block: Option<usize>,
    },
}

const HEARTBEAT_PERIOD: Duration = Duration::from_millis(100);
/// Without a camera frame for this long perception reports Degraded: at 30 Hz that is
/// 15 frames, far beyond scheduling hiccups on a loaded machine.
const FRAME_STALL: Duration = Duration::from_millis(500);

fn main() -> ExitCode {
    match run_cli() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line with the cause chain: a backtrace helps nobody fixing a config or cache.
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run_cli() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let args = Args::parse();
    let config = match &args.config {
        Some(path) => PerceptionConfig::load(path)?,
        None => PerceptionConfig::default(),
    };
    match args.command {
        Some(Tool::PrepareModel { block }) => prepare(&config, block),
        None => {
            let path = args
                .config
                .context("--config dinobot.toml is required to run the process")?;
            run(&args.name, &path, config)
        }
    }
}

fn prepare(config: &PerceptionConfig, block: Option<usize>) -> Result<()> {
    let block = block.unwrap_or(config.block);
    let m = model::prepare_model(block, Heads::All)?;
    let lean = model::prepare_model(block, Heads::Descriptors)?;
    let lib = model::onnxruntime_library(config.ort_library.as_deref())?;
    println!(
        "model   {}\nsha256  {}\nlean    {} (crop passes: up to block {block})\nruntime {}",
        m.path.display(),
        m.sha256,
        lean.path.display(),
        lib.display()
    );
    Ok(())
}

struct Ports {
    alignments: Publisher<Ipc, AlignmentEstimate, ()>,
    alignments_ready: Notifier<Ipc>,
    embeddings: Publisher<Ipc, Embedding, ()>,
    embeddings_ready: Notifier<Ipc>,
    heartbeats: Publisher<Ipc, Heartbeat, ()>,
}

fn run(name: &str, path: &std::path::Path, config: PerceptionConfig) -> Result<()> {
    affinity::pin_process(&config.cpu_affinity)?;
    let bus = Bus::new(name, true)?;
    let ports = Ports {
        alignments: bus.publisher::<Alignments>()?,
        alignments_ready: bus.notifier::<Alignments>()?,
        embeddings: bus.publisher::<Embeddings>()?,
        embeddings_ready: bus.notifier::<Embeddings>()?,
        heartbeats: bus.publisher::<Heartbeats>()?,
    };
    let frames = bus.subscriber::<Frames>()?;
    let frames_ready = bus.listener::<Frames>()?;
    let commands = bus.subscriber::<Commands>()?;
    let states = bus.subscriber::<RobotStates>()?;
    let mut servoing = false;
    let mut status = Status::new(name);
    status.beat(&ports, ProcessState::Starting, "loading model");

    let perception = config
        .open_session()
        .map_err(with_fix)
        .with_context(|| format!("perception `{name}` with config `{}`", path.display()))?;
    let tag = perception.model_tag();
    let (jobs, events, worker) = worker::spawn(
        perception,
        Duration::from_millis(config.artificial_delay_ms),
    );
    tracing::info!(
        "perception `{name}`: {}px, {} threads, on `{}`",
        config.input_size,
        config.threads,
        bus.service_name::<Frames>()
    );
    status.detail = format!("{}px, no goal, waiting for frames", config.input_size);

    let mut busy = false;
    let mut pending: Option<Box<LiveFrame>> = None;
    let mut pacing = Pacing::new(config.pacing());
    let mut health = Health::new(FRAME_STALL, Instant::now());
    let mut next_beat = Instant::now();
    let frame_timeout = Duration::from_millis(config.frame_timeout_ms.max(1));
    'main: loop {
        if !bus.sleep(Duration::ZERO) {
            tracing::info!("termination signal received");
            break;
        }
        while let Some(sample) = commands.receive().map_err(|e| anyhow!("commands: {e:?}"))? {
            match command_job(name, sample.payload()) {
                Some(Ok(job)) => {
                    // The last estimate's move belongs to the old goal.
                    pacing.reset();
                    jobs.send(job)
                        .map_err(|_| anyhow!("perception worker stopped"))?
                }
                Some(Err(())) => break 'main,
                None => {}
            }
        }
        // Only the newest frame matters: drain, keep the last.
        while let Some(sample) = frames.receive().map_err(|e| anyhow!("frames: {e:?}"))? {
            pending = Some(Box::new(copy_frame(sample.payload())));
            health.frame_arrived(Instant::now());
        }
        while let Some(sample) = states.receive().map_err(|e| anyhow!("states: {e:?}"))? {
            servoing = is_servoing(sample.payload());
        }
        // While control servos, a frame the arm has not yet moved on from is dropped (see
        // `pacing`); otherwise (no robot, another job) every frame is perceived.
        if !busy
            && let Some(frame) = pending.take()
            && (!servoing
                || pacing.worth_perceiving(&frame.world_from_camera, shm_types::monotonic_ns()))
        {
            jobs.send(Job::Frame(frame))
                .map_err(|_| anyhow!("perception worker stopped"))?;
            busy = true;
        }
        if Instant::now() >= next_beat {
            match health.degraded(Instant::now()) {
                Some(why) => status.beat(&ports, ProcessState::Degraded, &why),
                None => status.beat(&ports, ProcessState::Running, ""),
            }
            next_beat = Instant::now() + HEARTBEAT_PERIOD;
        }
        let wait = next_beat
            .saturating_duration_since(Instant::now())
            .min(frame_timeout);
        if busy {
            match events.recv_timeout(wait) {
                Ok(event) => {
                    busy &= !handle_event(
                        event,
                        &ports,
                        &mut status,
                        &mut health,
                        &mut pacing,
                        tag,
                        config.input_size,
                    )
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(anyhow!("perception worker died"));
                }
            }
        } else {
            match frames_ready.timed_wait(|_| {}, wait) {
                Ok(_) => {}
                // Any handled signal (a SIGCONT after a SIGSTOP) cuts the wait short; the
                // loop's `bus.sleep` check tells a real stop request apart, as for the camera.
                Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(anyhow!("frames listener: {e:?}")),
            }
        }
        while let Ok(event) = events.try_recv() {
            busy &= !handle_event(
                event,
                &ports,
                &mut status,
                &mut health,
                &mut pacing,
                tag,
                config.input_size,
            );
        }
    }
    status.beat(&ports, ProcessState::Stopping, "stopping");
    drop(jobs);
    let _ = worker.join();
    Ok(())
}

/// Adds what to do to the one failure whose message comes from ONNX Runtime alone: a model
/// file it cannot parse is a damaged cache, and preparing it again is the fix.
fn with_fix(e: PerceptionError) -> anyhow::Error {
    match &e {
        PerceptionError::Model(ModelError::Ort { context, .. })
            if context.starts_with("loading") =>
        {
            anyhow!(
                "{e}. Fix: the cached model file is damaged or not an ONNX model; delete it and \
                 its .sha256 beside it, and the next start prepares it again"
            )
        }
        _ => e.into(),
    }
}

/// The job a command asks for: `None` to ignore, `Err` for shutdown.
fn command_job(name: &str, cmd: &SupervisorCommand) -> Option<Result<Job, ()>> {
    if !cmd.is_for(name) {
        return None;
    }
    match cmd.kind {
        CommandKind::Shutdown => Some(Err(())),
        CommandKind::SetGoal => {
            tracing::info!("goal {} <- `{}`", cmd.arg, cmd.path);
            Some(Ok(Job::SetGoal {
                id: cmd.arg,
                dir: PathBuf::from(cmd.path.as_str()),
            }))
        }
        CommandKind::ClearGoal => {
            tracing::info!("goal cleared");
            Some(Ok(Job::ClearGoal))
        }
        _ => None,
    }
}

/// Whether control is running a servo job (on perception's estimates).
fn is_servoing(state: &RobotState) -> bool {
    state.job_kind == CommandKind::StartServo && state.job_state == JobState::Running
}

fn copy_frame(frame: &RgbdFrame) -> LiveFrame {
    let mut trace = frame.trace;
    trace.stamp(Stage::Received);
    LiveFrame {
        trace,
        image: shm_types::RgbdImage::from_frame(frame),
        world_from_camera: frame.world_from_camera.to_isometry(),
    }
}

/// Publishes what the worker reports; returns true when it finished a frame.
fn handle_event(
    event: Event,
    ports: &Ports,
    status: &mut Status,
    health: &mut Health,
    pacing: &mut Pacing,
    tag: u64,
    size: usize,
) -> bool {
    match event {
        Event::Goal { id, error: None } => {
            status.goal = Some(id);
            false
        }
        Event::Goal { id, error: Some(e) } => {
            tracing::warn!("goal {id} rejected: {e}");
            status.goal = None;
            status.last_error = Some(format!("goal {id}: {e}"));
            false
        }
        Event::Frame(result) => {
            publish(&result, ports, tag);
            let asked = result.alignment.as_ref().ok().map(|a| &a.camera_delta);
            let cost = StepCost::of(&result.timing, result.next_passes);
            let now = shm_types::monotonic_ns();
            pacing.perceived(&result.world_from_camera, asked, now, cost);
            status.frame_done(&result, size);
            health.frame_done(&result);
            true
        }
    }
}

fn publish(r: &FrameResult, ports: &Ports, tag: u64) {
    if let Some(cls) = &r.cls {
        let mut e = Embedding {
            trace: r.trace,
            model_tag: tag,
            kind: r.kind,
            dim: cls.len().min(EMBEDDING_MAX_DIM) as u32,
            ..Embedding::default()
        };
        e.values[..e.dim as usize].copy_from_slice(&cls[..e.dim as usize]);
        e.trace.stamp(Stage::ResultPublished);
        if let Err(err) = ports.embeddings.send_copy(e) {
            tracing::warn!("embedding not sent: {err:?}");
        }
        let _ = ports.embeddings_ready.notify();
    }
    let est = align::estimate_of(r.alignment.as_ref().map_err(|(status, _)| *status));
    let mut est = AlignmentEstimate {
        trace: r.trace,
        goal_id: r.goal_id,
        world_from_camera: Pose::from(&r.world_from_camera),
        ..est
    };
    est.trace.stamp(Stage::ResultPublished);
    if let Err(err) = ports.alignments.send_copy(est) {
        tracing::warn!("alignment not sent: {err:?}");
    }
    let _ = ports.alignments_ready.notify();
}

/// Heartbeat bookkeeping.
struct Status {
    name: String,
    seq: u64,
    done: VecDeque<Instant>,
    goal: Option<u64>,
    detail: String,
    last_error: Option<String>,
}

impl Status {
    fn new(name: &str) -> Self {
        Self {
            name: name.into(),
            seq: 0,
            done: VecDeque::new(),
            goal: None,
            detail: String::new(),
            last_error: None,
        }
    }

    fn frame_done(&mut self, r: &FrameResult, size: usize) {
        self.done.push_back(Instant::now());
        let t = &r.timing;
        let goal = self
            .goal
            .map_or("no goal".to_string(), |g| format!("goal {g}"));
        let result = match &r.alignment {
            Ok(a) => format!(
                "{}/{} inl {:.1}mm",
                a.inliers,
                a.pairs.len(),
                a.residual_m * 1e3
            ),
            Err((s, _)) => format!("{s:?}"),
        };
        self.detail = format!(
            "{size}px {goal} {result} | {:.0}ms (inf {:.0})",
            t.total_ms, t.inference_ms
        );
        if let Err((_, e)) = &r.alignment {
            self.last_error = Some(e.clone());
        }
    }

    fn beat(&mut self, ports: &Ports, state: ProcessState, detail: &str) {
        let now = Instant::now();
        while self
            .done
            .front()
            .is_some_and(|t| now.duration_since(*t) > Duration::from_secs(1))
        {
            self.done.pop_front();
        }
        self.seq += 1;
        let mut hb = Heartbeat {
            trace: shm_types::Trace::new(self.seq),
            process: FixedStr::new(&self.name),
            pid: std::process::id(),
            state,
            rate_hz: self.done.len() as f32,
            detail: FixedStr::new(if detail.is_empty() {
                &self.detail
            } else {
                detail
            }),
            ..Heartbeat::default()
        };
        hb.trace.stamp(Stage::Published);
        if let Err(e) = ports.heartbeats.send_copy(hb) {
            tracing::warn!("heartbeat not sent: {e:?}");
        }
    }
}
