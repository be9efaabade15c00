//! `camera_proc --config dinobot.toml [--name camera]`: publishes RGB-D frames at a fixed
//! rate from the configured source, rendered or loaded straight into loaned shared memory.

use anyhow::{Context as _, Result, anyhow};
use camera_proc::FrameSource;
use camera_proc::arm_poses::{ArmPoses, Label, PoseAt};
use camera_proc::config::Config;
use clap::Parser;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use node::heartbeat::Rate;
use node::task::{Context, Health, Next, Node, Runner, next_deadline};
use shm_types::bus::Ipc;
use shm_types::topics::{Frames, RobotStates};
use shm_types::{
    CommandKind, ProcessState, RgbdFrame, RobotState, Stage, SupervisorCommand, monotonic_ns,
};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Command line.
#[derive(Parser, Debug)]
#[command(about = "Publishes RGB-D frames (simulator or recorded folder) on the DINOBot bus")]
struct Args {
    /// The process-graph file (`dinobot.toml`); reads `[camera]` and `[sim] scene`.
    #[arg(long)]
    config: PathBuf,
    /// Process name: iceoryx2 node name, heartbeat name and command address.
    #[arg(long, default_value = node::names::CAMERA)]
    name: String,
}

fn main() -> Result<()> {
    node::logging::init();
    let args = Args::parse();
    let config = Config::load(&args.config)?;
    let rate_hz = config.camera.rate_hz;
    let pose_at = config.camera.pose_at;
    let mut runner = Runner::open(&args.name)?;
    // Loading a scene's textures (and fetching the clip-art on first use) takes a while: the
    // runner beats `Starting` meanwhile.
    let Some(source) = runner.prepare("loading the frame source", move || {
        let mut source = config.build_source()?;
        source.start()?;
        Ok(source)
    })?
    else {
        return Ok(());
    };

    let bus = runner.bus();
    let ports = Ports {
        frames: bus.publisher::<Frames>()?,
        frames_ready: bus.notifier::<Frames>()?,
        robot_states: bus.subscriber::<RobotStates>()?,
    };
    tracing::info!(
        "camera `{}`: source `{}` at {rate_hz} Hz on `{}`",
        args.name,
        source.name(),
        bus.service_name::<Frames>()
    );
    let period = source.poll_period(Duration::from_secs_f64(1.0 / rate_hz));
    let mut camera = Camera::new(source, ports, period, pose_at);
    runner.run(&mut camera)
}

/// How often robot states are drained between frames: within the time the subscriber's
/// buffer of 8 states covers at the fastest control rate the pipeline runs (1 kHz).
const DRAIN_PERIOD: Duration = Duration::from_millis(5);

/// A source fed from outside that has sent nothing this long is `Degraded`, with the reason.
const QUIET: Duration = Duration::from_secs(1);

struct Ports {
    frames: Publisher<Ipc, RgbdFrame, ()>,
    frames_ready: Notifier<Ipc>,
    robot_states: Subscriber<Ipc, RobotState, ()>,
}

/// The camera process's state between cycles.
struct Camera {
    source: Box<dyn FrameSource>,
    ports: Ports,
    period: Duration,
    next_frame: Instant,
    arm: ArmPoses,
    pose_at: PoseAt,
    /// Frames whose capture stamp lay outside the pose history (labelled with the newest).
    outside_history: u64,
    robot_at: Instant,
    last_frame_at: Instant,
    seq: u64,
    sent: Rate,
    state: ProcessState,
    detail: String,
    last_error: Option<String>,
}

impl Node for Camera {
    fn step(&mut self, _ctx: &Context, _until: Instant) -> Result<Next> {
        while let Some(sample) = self
            .ports
            .robot_states
            .receive()
            .map_err(|e| anyhow!("robot state: {e:?}"))?
        {
            self.take_robot_state(sample.payload());
        }
        let now = Instant::now();
        if now >= self.next_frame {
            self.publish_frame();
            self.next_frame = next_deadline(self.next_frame, self.period, now);
        }
        // Wake between frames too: the subscriber buffers only a few states, and the pose
        // history needs all of them.
        Ok(Next::At(self.next_frame.min(now + DRAIN_PERIOD)))
    }

    fn on_command(&mut self, _ctx: &Context, cmd: &SupervisorCommand) -> Result<()> {
        if cmd.kind == CommandKind::SetObjectPose {
            let pose = cmd.pose.to_isometry();
            let (x, y) = (pose.translation.x, pose.translation.y);
            let yaw = pose.rotation.euler_angles().2;
            let index = usize::try_from(cmd.arg).unwrap_or(usize::MAX);
            match self.source.set_object_pose(index, x, y, yaw) {
                Ok(()) => tracing::info!(
                    "object {index} -> x={x:.3} y={y:.3} yaw={:.1} deg",
                    yaw.to_degrees()
                ),
                Err(e) => tracing::warn!("SetObjectPose rejected: {e}"),
            }
        }
        Ok(())
    }

    fn health(&mut self) -> Health {
        Health {
            state: self.state,
            rate_hz: self.sent.hz(),
            detail: self.detail.clone(),
        }
    }

    fn stop(&mut self) {
        self.source.stop();
    }
}

impl Camera {
    fn new(source: Box<dyn FrameSource>, ports: Ports, period: Duration, pose_at: PoseAt) -> Self {
        Self {
            source,
            ports,
            period,
            next_frame: Instant::now(),
            arm: ArmPoses::new(),
            pose_at,
            outside_history: 0,
            robot_at: Instant::now(),
            last_frame_at: Instant::now(),
            seq: 0,
            sent: Rate::default(),
            state: ProcessState::Starting,
            detail: "starting".into(),
            last_error: None,
        }
    }

    /// Keeps every valid robot state's pose (a non-finite pose is dropped, not rendered).
    fn take_robot_state(&mut self, state: &shm_types::RobotState) {
        if !self.arm.take(state) {
            tracing::warn!(
                "robot state #{} has a non-finite pose; ignored",
                state.trace.seq
            );
            return;
        }
        self.robot_at = Instant::now();
    }

    /// Captures into a loaned sample and sends it; a failure degrades the process instead of
    /// ending it, so the supervisor sees why in the heartbeat.
    fn publish_frame(&mut self) {
        match self.try_publish_frame() {
            Ok(()) => {
                self.state = ProcessState::Running;
                let name = self.source.name();
                let age = self.robot_at.elapsed().as_secs_f32();
                // Frames keep coming with the last known pose; the detail says how old it is.
                self.detail = match self.arm.latest() {
                    Some(r) if age > 0.5 => format!(
                        "{name} frame #{}, robot state #{} is {age:.1} s old",
                        self.seq, r.seq
                    ),
                    Some(r) => format!("{name} frame #{}, robot state #{}", self.seq, r.seq),
                    None => format!("{name} frame #{}, no robot state yet", self.seq),
                };
                if self.outside_history > 0 {
                    let _ = write!(
                        self.detail,
                        "; {} frames captured outside the pose history",
                        self.outside_history
                    );
                }
                self.last_error = None;
            }
            Err(e) if is_waiting(&e) => {
                if self.last_frame_at.elapsed() > QUIET {
                    self.state = ProcessState::Degraded;
                    self.detail = format!("{e:#}");
                }
            }
            Err(e) => {
                let msg = format!("{e:#}");
                if self.last_error.as_deref() != Some(msg.as_str()) {
                    tracing::error!("frame not published: {msg}");
                }
                self.state = ProcessState::Degraded;
                self.detail = msg.clone();
                self.last_error = Some(msg);
            }
        }
    }

    fn try_publish_frame(&mut self) -> Result<()> {
        let mut sample = self
            .ports
            .frames
            .loan_uninit()
            .map_err(|e| anyhow!("loan frame: {e:?}"))?;
        let frame = RgbdFrame::init_in_place(sample.payload_mut(), self.seq + 1);
        let exposed_ns = monotonic_ns().saturating_sub(self.source.exposure_delay_ns());
        let view = self.arm.view_at(exposed_ns);
        self.source
            .capture(view.as_ref(), frame)
            .context("capture")?;
        if self.source.on_live_arm() && self.arm.label(frame, self.pose_at) == Label::OutsideHistory
        {
            self.outside_history += 1;
        }
        frame.trace.stamp(Stage::Published);
        // SAFETY: `init_in_place` wrote the header and `capture` every used pixel; the
        // unused tail of the pixel arrays is plain integers (see `init_in_place`).
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| anyhow!("send frame: {e:?}"))?;
        self.seq += 1;
        self.sent.tick();
        self.last_frame_at = Instant::now();
        self.ports
            .frames_ready
            .notify()
            .map_err(|e| anyhow!("notify: {e:?}"))?;
        Ok(())
    }
}

/// A source with no new frame this cycle: nothing is published, nothing is wrong yet.
fn is_waiting(e: &anyhow::Error) -> bool {
    matches!(
        e.downcast_ref::<camera_proc::SourceError>(),
        Some(camera_proc::SourceError::Waiting(_))
    )
}
