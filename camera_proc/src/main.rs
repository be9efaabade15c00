//! `camera_proc --config dinobot.toml [--name camera]`: publishes RGB-D frames at a fixed
//! rate from the configured source, rendered or loaded straight into loaned shared memory.

use anyhow::{Context, Result, anyhow};
use camera_proc::config::Config;
use camera_proc::{FrameSource, RobotView};
use clap::Parser;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use shm_types::bus::Ipc;
use shm_types::topics::{Commands, Frames, Heartbeats, RobotStates};
use shm_types::{Bus, CommandKind, FixedStr, Heartbeat, ProcessState, RgbdFrame, Stage, Trace};
use std::collections::VecDeque;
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
    #[arg(long, default_value = "camera")]
    name: String,
}

const HEARTBEAT_PERIOD: Duration = Duration::from_millis(100);

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let args = Args::parse();
    let config = Config::load(&args.config)?;
    let bus = Bus::new(&args.name, true)?;
    // iceoryx2 installs its SIGINT/SIGTERM handler on the first wait: do one now, so a stop
    // request during the slow part of start-up (scene textures) still ends us cleanly.
    if !bus.sleep(Duration::ZERO) {
        return Ok(());
    }
    let mut source = config.build_source()?;
    source.start()?;

    let ports = Ports {
        frames: bus.publisher::<Frames>()?,
        frames_ready: bus.notifier::<Frames>()?,
        heartbeats: bus.publisher::<Heartbeats>()?,
    };
    let robot_states = bus.subscriber::<RobotStates>()?;
    let commands = bus.subscriber::<Commands>()?;
    tracing::info!(
        "camera `{}`: source `{}` at {} Hz on `{}`",
        args.name,
        source.name(),
        config.camera.rate_hz,
        bus.service_name::<Frames>()
    );

    let period = Duration::from_secs_f64(1.0 / config.camera.rate_hz);
    let mut cam = Camera::new(&args.name, source.as_mut());
    let mut next_frame = Instant::now();
    let mut next_beat = Instant::now();
    loop {
        let mut shutdown = false;
        while let Some(sample) = commands.receive().map_err(|e| anyhow!("commands: {e:?}"))? {
            shutdown |= cam.handle_command(sample.payload());
        }
        if shutdown {
            tracing::info!("shutdown command received");
            break;
        }
        while let Some(sample) = robot_states
            .receive()
            .map_err(|e| anyhow!("robot state: {e:?}"))?
        {
            cam.take_robot_state(sample.payload());
        }
        let now = Instant::now();
        if now >= next_frame {
            cam.publish_frame(&ports);
            next_frame = next_deadline(next_frame, period, now);
        }
        if now >= next_beat {
            cam.publish_heartbeat(&ports);
            next_beat = next_deadline(next_beat, HEARTBEAT_PERIOD, now);
        }
        let wake = next_frame.min(next_beat);
        if !bus.sleep(wake.saturating_duration_since(Instant::now())) {
            tracing::info!("termination signal received");
            break;
        }
    }
    cam.state = ProcessState::Stopping;
    cam.detail = "stopping".into();
    cam.publish_heartbeat(&ports);
    source.stop();
    Ok(())
}

/// The next deadline of a fixed-rate loop: one period after the last, so the rate does not
/// drift; after a stall, one period from now instead of a burst of catch-up cycles.
fn next_deadline(last: Instant, period: Duration, now: Instant) -> Instant {
    let next = last + period;
    if next <= now { now + period } else { next }
}

struct Ports {
    frames: Publisher<Ipc, RgbdFrame, ()>,
    frames_ready: Notifier<Ipc>,
    heartbeats: Publisher<Ipc, Heartbeat, ()>,
}

/// The camera process's state between cycles.
struct Camera<'a> {
    name: String,
    source: &'a mut dyn FrameSource,
    robot: Option<RobotView>,
    robot_at: Instant,
    seq: u64,
    beat_seq: u64,
    sent: VecDeque<Instant>,
    state: ProcessState,
    detail: String,
    last_error: Option<String>,
}

impl<'a> Camera<'a> {
    fn new(name: &str, source: &'a mut dyn FrameSource) -> Self {
        Self {
            name: name.to_string(),
            source,
            robot: None,
            robot_at: Instant::now(),
            seq: 0,
            beat_seq: 0,
            sent: VecDeque::new(),
            state: ProcessState::Starting,
            detail: "starting".into(),
            last_error: None,
        }
    }

    /// Acts on a command addressed to this process; returns true for `Shutdown`.
    fn handle_command(&mut self, cmd: &shm_types::SupervisorCommand) -> bool {
        if !cmd.is_for(&self.name) {
            return false;
        }
        match cmd.kind {
            CommandKind::Shutdown => return true,
            CommandKind::SetObjectPose => {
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
            _ => {}
        }
        false
    }

    /// Keeps the newest valid robot state (a non-finite pose is dropped, not rendered).
    fn take_robot_state(&mut self, state: &shm_types::RobotState) {
        if !(state.world_from_ee.is_finite() && state.ee_from_camera.is_finite()) {
            tracing::warn!(
                "robot state #{} has a non-finite pose; ignored",
                state.trace.seq
            );
            return;
        }
        self.robot = Some(RobotView {
            world_from_ee: state.world_from_ee.to_isometry(),
            ee_from_camera: state.ee_from_camera.to_isometry(),
            seq: state.trace.seq,
        });
        self.robot_at = Instant::now();
    }

    /// Captures into a loaned sample and sends it; a failure degrades the process instead of
    /// ending it, so the supervisor sees why in the heartbeat.
    fn publish_frame(&mut self, ports: &Ports) {
        match self.try_publish_frame(ports) {
            Ok(()) => {
                self.state = ProcessState::Running;
                let name = self.source.name();
                let age = self.robot_at.elapsed().as_secs_f32();
                // Frames keep coming with the last known pose; the detail says how old it is.
                self.detail = match &self.robot {
                    Some(r) if age > 0.5 => format!(
                        "{name} frame #{}, robot state #{} is {age:.1} s old",
                        self.seq, r.seq
                    ),
                    Some(r) => format!("{name} frame #{}, robot state #{}", self.seq, r.seq),
                    None => format!("{name} frame #{}, no robot state yet", self.seq),
                };
                self.last_error = None;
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

    fn try_publish_frame(&mut self, ports: &Ports) -> Result<()> {
        let mut sample = ports
            .frames
            .loan_uninit()
            .map_err(|e| anyhow!("loan frame: {e:?}"))?;
        let frame = RgbdFrame::init_in_place(sample.payload_mut(), self.seq + 1);
        self.source
            .capture(self.robot.as_ref(), frame)
            .context("capture")?;
        frame.trace.stamp(Stage::Published);
        // SAFETY: `init_in_place` wrote the header and `capture` every used pixel; the
        // unused tail of the pixel arrays is plain integers (see `init_in_place`).
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| anyhow!("send frame: {e:?}"))?;
        self.seq += 1;
        let now = Instant::now();
        self.sent.push_back(now);
        while self
            .sent
            .front()
            .is_some_and(|t| now.duration_since(*t) > Duration::from_secs(1))
        {
            self.sent.pop_front();
        }
        ports
            .frames_ready
            .notify()
            .map_err(|e| anyhow!("notify: {e:?}"))?;
        Ok(())
    }

    fn publish_heartbeat(&mut self, ports: &Ports) {
        self.beat_seq += 1;
        let mut trace = Trace::new(self.beat_seq);
        trace.stamp(Stage::Published);
        let now = Instant::now();
        let recent = self
            .sent
            .iter()
            .filter(|t| now.duration_since(**t) <= Duration::from_secs(1))
            .count();
        let beat = Heartbeat {
            trace,
            process: FixedStr::new(&self.name),
            pid: std::process::id(),
            state: self.state,
            rate_hz: recent as f32,
            // Loop timing is the control process's field; the camera reports its rate.
            timing: shm_types::LoopTiming::default(),
            detail: FixedStr::new(&self.detail),
        };
        if let Err(e) = ports.heartbeats.send_copy(beat) {
            tracing::warn!("heartbeat not sent: {e:?}");
        }
    }
}
