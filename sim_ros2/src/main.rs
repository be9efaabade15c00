//! `sim_ros2 --config dinobot.toml [--name sim]`: the simulated arm and wrist camera on ROS 2
//! topics, supervised like the pipeline's processes (heartbeats, Shutdown).

use anyhow::{Result, anyhow};
use clap::Parser;
use node::heartbeat::Rate;
use node::task::{Context, Health, Next, Node, Runner};
use shm_types::ProcessState;
use sim::{RenderOptions, Scene};
use sim_ros2::arm::{self, ArmNow, ArmPorts, ArmShared};
use sim_ros2::camera::{self, CameraPorts};
use sim_ros2::config::Config;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Command line.
#[derive(Parser, Debug)]
#[command(
    about = "Plays the robot arm and its wrist RGB-D camera on ROS 2 topics with the DINOBot simulator"
)]
struct Args {
    /// The process-graph file (`dinobot.toml`); reads `[sim_ros2]`, `[sim] scene`, `[ros2]`.
    #[arg(long)]
    config: PathBuf,
    /// Process name: heartbeat name and command address.
    #[arg(long, default_value = "sim")]
    name: String,
}

fn main() -> Result<()> {
    node::logging::init();
    let args = Args::parse();
    let config = Config::load(&args.config)?;
    let mut runner = Runner::open(&args.name)?;
    // The scene's clip-art may be fetched on first use: the runner beats `Starting` meanwhile.
    let Some(mut simulator) = runner.prepare("loading the scene and opening ROS 2", move || {
        Simulator::start(config)
    })?
    else {
        return Ok(());
    };
    runner.run(&mut simulator)
}

/// The two threads and what the heartbeat reports of them.
struct Simulator {
    arm: Arc<ArmShared>,
    frames: Arc<AtomicU64>,
    threads: Vec<JoinHandle<()>>,
    arm_rate: (u64, Instant),
    frame_rate: Rate,
    frames_seen: u64,
    _wire: ros2_io::Wire,
}

impl Simulator {
    fn start(config: Config) -> Result<Self> {
        let scene = Scene::load(&config.scene)?;
        let spec = config.arm.sim_spec();
        let arm = sim::SimArm::new(&spec);
        let mut wire = ros2_io::Wire::open(&config.wire, "sim")?;
        let arm_ports = ArmPorts::open(&mut wire)?;
        let camera_ports = CameraPorts::open(&mut wire)?;
        let shared = Arc::new(ArmShared {
            now: Mutex::new(ArmNow {
                world_from_tool: arm.pose(),
                stamp: ros2_io::msg::builtin_interfaces::Time::now(),
            }),
            cycles: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        });
        let frames = Arc::new(AtomicU64::new(0));
        let s = config.sim.clone();
        tracing::info!(
            "sim_ros2: arm at {} Hz, camera {}x{} at {} Hz, scene {}",
            s.arm_rate_hz,
            scene.camera.width,
            scene.camera.height,
            s.camera_rate_hz,
            config.scene.display()
        );
        let arm_thread = {
            let shared = shared.clone();
            std::thread::Builder::new()
                .name("sim-arm".into())
                .spawn(move || arm::run(arm, arm_ports, s, shared))?
        };
        let camera_thread = {
            let (shared, frames) = (shared.clone(), frames.clone());
            let options = RenderOptions {
                supersample: config.sim.supersample,
            };
            let rate = config.sim.camera_rate_hz;
            std::thread::Builder::new()
                .name("sim-camera".into())
                .spawn(move || {
                    camera::run(
                        scene,
                        spec.ee_from_camera,
                        options,
                        rate,
                        camera_ports,
                        shared,
                        frames,
                    )
                })?
        };
        Ok(Simulator {
            arm: shared,
            frames,
            threads: vec![arm_thread, camera_thread],
            arm_rate: (0, Instant::now()),
            frame_rate: Rate::default(),
            frames_seen: 0,
            _wire: wire,
        })
    }
}

impl Node for Simulator {
    fn step(&mut self, _ctx: &Context, until: Instant) -> Result<Next> {
        if self.threads.iter().any(|t| t.is_finished()) {
            return Err(anyhow!("a simulator thread ended"));
        }
        let frames = self.frames.load(Ordering::Relaxed);
        for _ in self.frames_seen..frames {
            self.frame_rate.tick();
        }
        self.frames_seen = frames;
        Ok(Next::At(
            until.min(Instant::now() + Duration::from_millis(100)),
        ))
    }

    fn health(&mut self) -> Health {
        let cycles = self.arm.cycles.load(Ordering::Relaxed);
        let (before, at) = self.arm_rate;
        let arm_hz = (cycles - before) as f64 / at.elapsed().as_secs_f64().max(1e-3);
        self.arm_rate = (cycles, Instant::now());
        let detail = format!("arm {arm_hz:.0} Hz, {} frames", self.frames_seen);
        Health {
            state: ProcessState::Running,
            rate_hz: self.frame_rate.hz(),
            detail,
        }
    }

    fn stop(&mut self) {
        self.arm.stop.store(true, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
