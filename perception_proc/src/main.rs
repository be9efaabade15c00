//! `perception_proc --config dinobot.toml [--name perception]`: DINOv2 perception on the
//! DINOBot bus. Takes the newest RGB-D frame, publishes its CLS embedding and, with a goal
//! set, the alignment estimate to the goal's bottleneck.
//!
//! Tool: `perception_proc prepare-model`. The benches and the match visualiser are
//! `supervisor bench perception|alignment` and `supervisor visualize`.

use anyhow::{Context as _, Result, anyhow};
use clap::{Parser, Subcommand};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use node::heartbeat::Rate;
use node::task::{Context, Health, Next, Node, Runner};
use perception_proc::config::PerceptionConfig;
use perception_proc::graph_edit::Heads;
use perception_proc::model::ModelError;
use perception_proc::pacing::{Pacing, StepCost};
use perception_proc::pipeline::{Perception, PerceptionError};
use perception_proc::worker::{self, Event, FrameResult, Job, LiveFrame};
use perception_proc::{affinity, align, model};
use shm_types::bus::{Audience, Ipc};
use shm_types::topics::{Alignments, Embeddings, Frames, RobotStates};
use shm_types::{
    AlignmentEstimate, CommandKind, EMBEDDING_MAX_DIM, Embedding, JobState, Pose, RgbdFrame,
    RobotState, Stage, SupervisorCommand,
};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Command line.
#[derive(Parser, Debug)]
#[command(about = "DINOv2 perception for DINOBot: embeddings and alignment estimates on the bus")]
struct Args {
    /// The process-graph file (`dinobot.toml`); reads `[perception]`.
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Process name: node name, heartbeat name and command address.
    #[arg(long, default_value = node::names::PERCEPTION)]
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
    node::logging::init();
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
    let dino = config.dino();
    let m = model::prepare_model(block, Heads::All, dino.frame_stride, dino.precision)?;
    let lean = model::prepare_model(block, Heads::Descriptors, dino.crop_stride, dino.precision)?;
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
    frames: Subscriber<Ipc, RgbdFrame, ()>,
    frames_ready: Listener<Ipc>,
    states: Subscriber<Ipc, RobotState, ()>,
    alignments: Publisher<Ipc, AlignmentEstimate, ()>,
    alignments_ready: Notifier<Ipc>,
    embeddings: Publisher<Ipc, Embedding, ()>,
    embeddings_ready: Notifier<Ipc>,
    /// Who subscribes to the embeddings: without a goal, frames are perceived only for them.
    embedding_audience: Audience<Embeddings>,
}

fn run(name: &str, path: &std::path::Path, config: PerceptionConfig) -> Result<()> {
    affinity::pin_process(&config.cpu_affinity)?;
    let mut runner = Runner::open(name)?;
    // Fetching (first use) and loading the model takes seconds to minutes: the runner beats
    // `Starting` meanwhile, so the supervisor sees a process preparing, not a hung one.
    let session = config.clone();
    let context = format!("perception `{name}` with config `{}`", path.display());
    let Some(mut perception) = runner.prepare("loading the model", move || {
        session.open_session().map_err(with_fix).context(context)
    })?
    else {
        return Ok(());
    };

    let bus = runner.bus();
    let ports = Ports {
        frames: bus.subscriber::<Frames>()?,
        frames_ready: bus.listener::<Frames>()?,
        states: bus.subscriber::<RobotStates>()?,
        alignments: bus.publisher::<Alignments>()?,
        alignments_ready: bus.notifier::<Alignments>()?,
        embeddings: bus.publisher::<Embeddings>()?,
        embeddings_ready: bus.notifier::<Embeddings>()?,
        embedding_audience: bus.audience::<Embeddings>()?,
    };
    let dino = perception.dino();
    tracing::info!(
        "perception `{name}`: {}px, {} threads, on `{}`, provider `{}`, {} (precision = \"{}\"; \
         VNNI: {}), patch stride {} / crop {}",
        config.input_size,
        config.threads,
        bus.service_name::<Frames>(),
        dino.provider().name(),
        dino.precision().name(),
        config.precision.name(),
        perception_proc::quantize::cpu_has_vnni(),
        dino.options().frame_stride,
        dino.options().crop_stride,
    );
    let mut node = PerceptionNode::new(perception, ports, &config);
    runner.run(&mut node)
}

/// The perception process between steps: the model runs on a worker thread; this one feeds
/// it the newest frame and publishes what it sends back.
struct PerceptionNode {
    ports: Ports,
    jobs: Option<Sender<Job>>,
    events: Receiver<Event>,
    worker: Option<JoinHandle<()>>,
    tag: u64,
    size: usize,
    provider: &'static str,
    /// The precision the model runs in (`fp32`, `int8`), said in every heartbeat.
    precision: &'static str,
    frame_timeout: Duration,
    busy: bool,
    pending: Option<Box<LiveFrame>>,
    servoing: bool,
    pacing: Pacing,
    health: worker::Health,
    goal: Option<u64>,
    /// Whether a goal or a listener asks for frames: otherwise the model is idle.
    wanted: bool,
    done: Rate,
    detail: String,
    last_error: Option<String>,
}

impl Node for PerceptionNode {
    fn step(&mut self, _ctx: &Context, until: Instant) -> Result<Next> {
        // Only the newest frame matters: drain, keep the last.
        while let Some(sample) = self
            .ports
            .frames
            .receive()
            .map_err(|e| anyhow!("frames: {e:?}"))?
        {
            self.pending = Some(Box::new(copy_frame(sample.payload())));
            self.health.frame_arrived(Instant::now());
        }
        while let Some(sample) = self
            .ports
            .states
            .receive()
            .map_err(|e| anyhow!("states: {e:?}"))?
        {
            self.servoing = is_servoing(sample.payload());
        }
        // Idle is idle: with no goal and nobody subscribed to the embeddings, the model does
        // not run (a frame waits as `pending` for the next goal or subscriber).
        self.wanted = self.goal.is_some() || self.ports.embedding_audience.subscribers() > 0;
        // While control servos, a frame the arm has not yet moved on from is dropped (see
        // `pacing`); otherwise (no robot, another job) every frame is perceived.
        if !self.busy
            && self.wanted
            && let Some(frame) = self.pending.take()
            && (!self.servoing
                || self
                    .pacing
                    .worth_perceiving(&frame.world_from_camera, shm_types::monotonic_ns()))
        {
            self.send(Job::Frame(frame))?;
            self.busy = true;
        }
        let wait = until
            .saturating_duration_since(Instant::now())
            .min(self.frame_timeout);
        if self.busy {
            match self.events.recv_timeout(wait) {
                Ok(event) => self.handle_event(event),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(anyhow!("perception worker died"));
                }
            }
        } else {
            // A zero timeout is no wait: only `try_wait` returns at once without a frame.
            let woken = if wait.is_zero() {
                self.ports.frames_ready.try_wait(|_| {})
            } else {
                self.ports.frames_ready.timed_wait(|_| {}, wait)
            };
            match woken {
                Ok(_) => {}
                // Any handled signal (a SIGCONT after a SIGSTOP) cuts the wait short; the
                // runner's sleep tells a real stop request apart.
                Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(anyhow!("frames listener: {e:?}")),
            }
        }
        while let Ok(event) = self.events.try_recv() {
            self.handle_event(event);
        }
        Ok(Next::Now)
    }

    fn on_command(&mut self, _ctx: &Context, cmd: &SupervisorCommand) -> Result<()> {
        let job = match cmd.kind {
            CommandKind::SetGoal => {
                tracing::info!("goal {} <- `{}`", cmd.arg, cmd.path);
                Job::SetGoal {
                    id: cmd.arg,
                    dir: PathBuf::from(cmd.path.as_str()),
                }
            }
            CommandKind::ClearGoal => {
                tracing::info!("goal cleared");
                self.goal = None;
                Job::ClearGoal
            }
            _ => return Ok(()),
        };
        // The last estimate's move belongs to the old goal.
        self.pacing.reset();
        self.send(job)
    }

    fn health(&mut self) -> Health {
        let rate = self.done.hz();
        let (provider, precision) = (self.provider, self.precision);
        if !self.wanted && !self.busy {
            let detail = format!(
                "{provider}: {precision} {}px idle: no goal, no embedding subscriber",
                self.size
            );
            return Health::running(rate, detail);
        }
        match self.health.degraded(Instant::now()) {
            Some(why) => Health::degraded(rate, format!("{provider}: {precision} {why}")),
            None => Health::running(rate, format!("{provider}: {precision} {}", self.detail)),
        }
    }

    fn stop(&mut self) {
        // Dropping the job sender ends the worker after its current frame.
        self.jobs = None;
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
    }
}

impl PerceptionNode {
    fn new(mut perception: Perception, ports: Ports, config: &PerceptionConfig) -> Self {
        let tag = perception.model_tag();
        let provider = perception.dino().provider().name();
        let precision = perception.dino().precision().name();
        let (jobs, events, worker) = worker::spawn(
            perception,
            Duration::from_millis(config.artificial_delay_ms),
            // A patch set does not fit the payload: the mean goes out (the supervisor
            // embeds the set itself).
            config.embedding.published(),
        );
        Self {
            ports,
            jobs: Some(jobs),
            events,
            worker: Some(worker),
            tag,
            size: config.input_size,
            provider,
            precision,
            frame_timeout: Duration::from_millis(config.frame_timeout_ms.max(1)),
            busy: false,
            pending: None,
            servoing: false,
            pacing: Pacing::new(config.pacing()),
            health: worker::Health::new(FRAME_STALL, Instant::now()),
            goal: None,
            wanted: false,
            done: Rate::default(),
            detail: format!("{}px, no goal, waiting for frames", config.input_size),
            last_error: None,
        }
    }

    fn send(&self, job: Job) -> Result<()> {
        self.jobs
            .as_ref()
            .and_then(|jobs| jobs.send(job).ok())
            .ok_or_else(|| anyhow!("perception worker stopped"))
    }

    /// Publishes what the worker reports.
    fn handle_event(&mut self, event: Event) {
        match event {
            Event::Goal { id, error: None } => self.goal = Some(id),
            Event::Goal { id, error: Some(e) } => {
                tracing::warn!("goal {id} rejected: {e}");
                self.goal = None;
                self.last_error = Some(format!("goal {id}: {e}"));
            }
            Event::Frame(result) => {
                publish(&result, &self.ports, self.tag);
                let asked = result.alignment.as_ref().ok().map(|a| &a.camera_delta);
                let cost = StepCost::of(&result.timing, result.next_passes);
                let now = shm_types::monotonic_ns();
                self.pacing
                    .perceived(&result.world_from_camera, asked, now, cost);
                self.frame_done(&result);
                self.health.frame_done(&result);
                self.busy = false;
            }
        }
    }

    fn frame_done(&mut self, r: &FrameResult) {
        self.done.tick();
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
            "{}px {goal} {result} | {:.0}ms (inf {:.0})",
            self.size, t.total_ms, t.inference_ms
        );
        if let Err((_, e)) = &r.alignment {
            self.last_error = Some(e.clone());
        }
    }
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
