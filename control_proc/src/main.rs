//! `control_proc`: the real-time control process, and its loop-jitter benchmark.

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use control_proc::block_pool::BlockPool;
use control_proc::controller::Controller;
use control_proc::events::EventSink;
use control_proc::process::{ControlLoop, Ports};
use control_proc::robot::Robot;
use control_proc::ros2_robot::Ros2Robot;
use control_proc::{bench, config, realtime, stop_signal, timing};
use motion::geometry;
use shm_types::{Bus, monotonic_ns};
use std::alloc::System;
use std::path::PathBuf;

/// iceoryx2 0.10 heap-allocates per published sample; the pool serves those blocks to the
/// loop thread from static memory, so a cycle never calls the system allocator (see
/// `control_proc::block_pool`).
#[global_allocator]
static ALLOCATOR: BlockPool<System> = BlockPool::new(System);

#[derive(Parser, Debug)]
#[command(
    version,
    about = "DINOBot-rs control process: fixed-rate velocity loop, watchdog, sim or ROS 2 arm"
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// The pipeline config (dinobot.toml); reads [control] and the scene's [arm].
    #[arg(long)]
    config: Option<PathBuf>,
    /// Process name: heartbeats carry it and commands are addressed to it.
    #[arg(long, default_value = node::names::CONTROL)]
    name: String,
    /// Move to this world-from-ee pose at start: x,y,z (m),roll,pitch,yaw (deg).
    #[arg(long, value_name = "X,Y,Z,ROLL,PITCH,YAW", allow_hyphen_values = true)]
    goal_pose: Option<String>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Measure loop period jitter and missed deadlines.
    Bench {
        /// The pipeline config; built-in defaults and scenes/tabletop.toml's arm otherwise.
        #[arg(long)]
        config: Option<PathBuf>,
        /// How long to run.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// Loop rate, overriding [control] rate_hz.
        #[arg(long)]
        rate_hz: Option<f64>,
        /// Also write the figures as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

fn parse_goal(text: &str) -> anyhow::Result<nalgebra::Isometry3<f64>> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--goal-pose `{text}`: every value must be a number"))?;
    let [x, y, z, roll, pitch, yaw] = values[..] else {
        bail!(
            "--goal-pose `{text}`: need 6 values x,y,z,roll,pitch,yaw (metres, degrees), got {}",
            values.len()
        );
    };
    if !values.iter().all(|v| v.is_finite()) {
        bail!("--goal-pose `{text}`: values must be finite");
    }
    Ok(geometry::pose_from_xyz_rpy_deg(
        [x, y, z],
        [roll, pitch, yaw],
    ))
}

fn run_process(config_path: PathBuf, name: &str, goal: Option<&str>) -> anyhow::Result<()> {
    let settings = config::load(&config_path)?;
    let goal = goal.map(parse_goal).transpose()?;
    let cfg = &settings.control;
    tracing::info!(
        "{name}: {} Hz, watchdog {} ms, backend {}, arm limits from {}",
        cfg.rate_hz,
        cfg.watchdog_ms,
        cfg.backend,
        settings.scene_path.display()
    );
    match cfg.backend.as_str() {
        "ros2" => {
            let arm = Ros2Robot::new(
                &cfg.ros2,
                &settings.wire,
                settings.arm.limits(),
                settings.ee_from_camera,
            );
            run_loop(&settings, arm, name, goal)
        }
        _ => run_loop(&settings, settings.sim_arm(), name, goal),
    }
}

/// Starts `arm` and runs the loop on it until a shutdown.
fn run_loop<R: Robot>(
    settings: &config::Settings,
    mut arm: R,
    name: &str,
    goal: Option<nalgebra::Isometry3<f64>>,
) -> anyhow::Result<()> {
    let cfg = &settings.control;
    arm.start()
        .with_context(|| format!("starting the {} arm", arm.backend()))?;
    if let Some(g) = &goal
        && !arm.limits().contains(&g.translation.vector)
    {
        bail!(
            "--goal-pose lies outside the workspace box of {}",
            settings.scene_path.display()
        );
    }
    let (events, log_thread) = EventSink::to_log();
    let controller = Controller::new(cfg, arm.limits(), arm.ee_from_camera(), events)
        .context("starting the replay loader thread")?;
    // SIGINT/SIGTERM come to the loop through `stop_signal`, not iceoryx2's handler.
    stop_signal::install()?;
    let bus = Bus::new(name, false)?;
    let ports = Ports::open(&bus)?;
    // Helper threads exist now and keep the normal policy; only this thread goes real-time.
    let rt = realtime::apply(cfg.sched_fifo_priority, cfg.lock_memory, cfg.cpu);
    if rt.any_refused() {
        tracing::warn!(
            "loop thread: {rt}; spins {} us before each deadline",
            cfg.spin_us
        );
    } else {
        tracing::info!(
            "loop thread: {rt}; spins {} us before each deadline",
            cfg.spin_us
        );
    }
    let mut control = ControlLoop::new(
        name,
        ports,
        arm,
        controller,
        cfg.period_ns(),
        cfg.heartbeat_hz,
        rt.tag(),
    );
    control.spin_before_deadline(cfg.spin_us * 1_000);
    if let Some(g) = goal {
        control.controller().go_to(g, 0, monotonic_ns());
    }
    control.restart_schedule();
    control.run(None);
    let t = control.stats().snapshot();
    let pool = ALLOCATOR.stats();
    if pool.overflowed > 0 {
        tracing::warn!("{name}: loop block pool: {pool}");
    } else {
        tracing::info!("{name}: loop block pool: {pool}");
    }
    // Dropping the loop drops the last event sink: the log thread drains and ends.
    drop(control);
    let _ = log_thread.join();
    tracing::info!("{name} stopped: {}", timing::describe(&t));
    Ok(())
}

fn bench_settings(
    config_path: Option<PathBuf>,
    rate_hz: Option<f64>,
) -> anyhow::Result<config::Settings> {
    let mut settings = match config_path {
        Some(p) => config::load(&p)?,
        None => {
            let scene = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scenes/tabletop.toml");
            let text = std::fs::read_to_string(&scene)
                .with_context(|| format!("no --config given and {} unreadable", scene.display()))?;
            let arm = config::parse_arm(&scene, &text)?;
            config::Settings::new(config::ControlConfig::default(), arm, scene.clone(), &scene)?
        }
    };
    if let Some(r) = rate_hz {
        settings.control.rate_hz = r;
        settings
            .control
            .validate(std::path::Path::new("--rate-hz"))?;
    }
    Ok(settings)
}

fn main() -> anyhow::Result<()> {
    ALLOCATOR.prefault();
    node::logging::init();
    let cli = Cli::parse();
    match cli.command {
        None => {
            let config = cli
                .config
                .context("--config PATH is required (the dinobot.toml graph file)")?;
            run_process(config, &cli.name, cli.goal_pose.as_deref())
        }
        Some(Command::Bench {
            config,
            seconds,
            rate_hz,
            json,
        }) => {
            if !(seconds.is_finite() && seconds > 0.0) {
                bail!("--seconds must be positive");
            }
            let settings = bench_settings(config, rate_hz)?;
            let report = bench::run(&settings, seconds)?;
            println!("{report}");
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&report)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            Ok(())
        }
    }
}
