//! The loop body never calls the system allocator. The global allocator here is the binary's
//! [`BlockPool`] in front of a counting system allocator, which counts only on the test's loop
//! thread while a cycle runs:
//!
//! - the controller and the sim arm, through every mode and a replay hand-over: zero;
//! - the full loop with shared memory: iceoryx2 0.10 heap-allocates one 48-byte `Rc` per
//!   loaned sample (`ChunkMutSharedState::new`) and frees it in `send`. Without the pool the
//!   cycles allocate exactly that, one per published sample; with the pool serving the loop
//!   thread, zero system allocations and frees over thousands of cycles, every sample's block
//!   back in the pool.

use control_proc::block_pool::{self, BlockPool};
use control_proc::config::{self, ControlConfig};
use control_proc::events::EventSink;
use control_proc::process::{ControlLoop, Ports};
use control_proc::{Controller, Robot};
use motion::{Trajectory, TrajectorySample};
use shm_types::topics::{Alignments, Commands, Heartbeats, RobotStates, TwistCommands};
use shm_types::{
    AlignmentEstimate, Bus, CommandKind, ControlMode, EstimateStatus, FixedStr, JobState, Pose,
    Stage, SupervisorCommand, Trace, TwistCommand,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

/// The system allocator, counting what reaches it on counting threads.
struct Counting;

/// What one thread allocated while counting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Counts {
    allocs: u64,
    frees: u64,
    min_size: usize,
    max_size: usize,
}

const ZERO: Counts = Counts {
    allocs: 0,
    frees: 0,
    min_size: usize::MAX,
    max_size: 0,
};

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNTS: Cell<Counts> = const { Cell::new(ZERO) };
}

fn on_alloc(size: usize) {
    if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
        let _ = COUNTS.try_with(|c| {
            let mut n = c.get();
            n.allocs += 1;
            n.min_size = n.min_size.min(size);
            n.max_size = n.max_size.max(size);
            c.set(n);
        });
    }
}

fn on_free() {
    if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
        let _ = COUNTS.try_with(|c| {
            let mut n = c.get();
            n.frees += 1;
            c.set(n);
        });
    }
}

/// Runs `f` with counting on (this thread only), adding to this thread's counts.
fn counted<T>(f: impl FnOnce() -> T) -> T {
    COUNTING.with(|c| c.set(true));
    let out = f();
    COUNTING.with(|c| c.set(false));
    out
}

fn counts() -> Counts {
    COUNTS.with(|c| c.get())
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        on_alloc(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        on_alloc(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        on_alloc(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        on_free();
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: BlockPool<Counting> = BlockPool::new(Counting);

const ARM: &str = r#"
[arm]
start_pose = { xyz = [0.0, 0.0, 0.43], rpy_deg = [180.0, 0.0, 0.0] }
ee_from_camera = { xyz = [0.0, 0.06, 0.0], rpy_deg = [0.0, 0.0, 0.0] }
workspace = { min = [-0.45, -0.35, 0.12], max = [0.45, 0.35, 0.60] }
limits = { linear_mps = 0.25, angular_dps = 60.0 }
"#;

fn command(kind: CommandKind, arg: u64, mode: u32, pose: Pose, path: &str) -> SupervisorCommand {
    let mut c = SupervisorCommand::new("control", kind);
    c.arg = arg;
    c.mode = mode;
    c.pose = pose;
    c.path = FixedStr::new(path);
    c
}

#[test]
fn ipc_cycles_make_no_system_allocations_once_the_pool_serves_the_loop() {
    let dir = tempfile::tempdir().unwrap();
    let traj_path = dir.path().join("demo.traj");
    Trajectory {
        samples: (0..200)
            .map(|i| TrajectorySample {
                t: i as f64 * 0.002,
                twist: [0.02, 0.0, 0.0, 0.0, 0.0, 0.1],
                gripper: 1.0,
            })
            .collect(),
    }
    .save(&traj_path)
    .unwrap();
    let traj = traj_path.to_str().unwrap().to_string();

    let namespace = format!("noalloc{}", std::process::id());
    let bus = Bus::with_namespace("control", &namespace, true).unwrap();
    let tester = Bus::with_namespace("tester", &namespace, true).unwrap();
    let commands = tester.publisher::<Commands>().unwrap();
    let twists = tester.publisher::<TwistCommands>().unwrap();
    let alignments = tester.publisher::<Alignments>().unwrap();
    let states = tester.subscriber::<RobotStates>().unwrap();
    let heartbeats = tester.subscriber::<Heartbeats>().unwrap();

    let params = config::parse_arm(Path::new("scene.toml"), ARM).unwrap();
    let arm = params.sim_arm();
    let cfg = ControlConfig {
        rate_hz: 1000.0,
        replay_max_samples: 1000,
        ..ControlConfig::default()
    };
    let ctl = Controller::new(
        &cfg,
        arm.limits(),
        arm.ee_from_camera(),
        EventSink::channel().0,
    )
    .unwrap();
    let ports = Ports::open(&bus).unwrap();
    let mut control = ControlLoop::new("control", ports, arm, ctl, cfg.period_ns(), 10.0, "test");
    // Subscribers connect inside their first receive.
    let _ = states.receive();
    let _ = heartbeats.receive();

    let target = motion::geometry::pose_from_xyz_rpy_deg([0.05, 0.0, 0.4], [180.0, 0.0, 5.0]);
    // (cycle, command) script, one mode after another.
    let script = [
        (
            10,
            command(CommandKind::VelocityMode, 0, 0, Pose::IDENTITY, ""),
        ),
        (
            400,
            command(CommandKind::GoToPose, 1, 0, Pose::from(target), ""),
        ),
        (
            900,
            command(CommandKind::StartServo, 2, 4, Pose::IDENTITY, ""),
        ),
        (
            1400,
            command(CommandKind::StartReplay, 3, 0, Pose::IDENTITY, &traj),
        ),
        (2200, command(CommandKind::Halt, 0, 0, Pose::IDENTITY, "")),
    ];
    // The first cycles run without the pool, to show what it takes away.
    const UNPOOLED: u64 = 200;
    let (mut seen_states, mut seen_heartbeats) = (0u64, 0u64);
    let mut unpooled = (ZERO, 0u64);
    let mut pool_before = GLOBAL.stats();
    let mut states_seen = Vec::with_capacity(4096);
    control.restart_schedule();
    for i in 0..2500u64 {
        if i == UNPOOLED {
            unpooled = (counts(), seen_states + seen_heartbeats);
            COUNTS.with(|c| c.set(ZERO));
            (seen_states, seen_heartbeats) = (0, 0);
            block_pool::serve_this_thread(true);
            pool_before = GLOBAL.stats();
        }
        let tick = control.wait();
        if let Some((_, c)) = script.iter().find(|(at, _)| *at == i) {
            commands.send_copy(*c).unwrap();
        }
        if (10..400).contains(&i) {
            twists
                .send_copy(TwistCommand::now(i, [0.01, 0.0, 0.0, 0.0, 0.0, 0.05], 0.5))
                .unwrap();
        }
        if (900..1400).contains(&i) && i % 20 == 0 {
            let mut trace = Trace::new(i);
            trace.stamp(Stage::Captured);
            trace.stamp(Stage::ResultPublished);
            let cam = control.robot().pose() * control.robot().ee_from_camera();
            alignments
                .send_copy(AlignmentEstimate {
                    trace,
                    goal_id: 2,
                    status: EstimateStatus::Valid,
                    camera_delta: Pose::from(nalgebra::Isometry3::translation(0.01, 0.0, 0.0)),
                    world_from_camera: Pose::from(cam),
                    residual_m: 0.001,
                    confidence: 1.0,
                    stage: 1,
                    ..Default::default()
                })
                .unwrap();
        }

        counted(|| control.cycle(tick));

        while let Ok(Some(s)) = states.receive() {
            seen_states += 1;
            states_seen.push((s.mode, s.job_state, s.applied));
        }
        while let Ok(Some(_)) = heartbeats.receive() {
            seen_heartbeats += 1;
        }
        // Let the loader thread have the CPU during the replay hand-over.
        if i == 1400 {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }
    block_pool::serve_this_thread(false);
    let pool_after = GLOBAL.stats();
    drop((
        control, commands, twists, alignments, states, heartbeats, tester, bus,
    ));
    shm_types::bus::remove_namespace_files(&namespace);
    // Without the pool: iceoryx2's per-loan `Rc`, one per published sample, freed by `send`.
    let (c, published) = unpooled;
    assert!(
        published >= UNPOOLED,
        "{published} samples published before the pool"
    );
    assert_eq!((c.allocs, c.frees), (published, published), "{c:?}");
    assert_eq!((c.min_size, c.max_size), (48, 48), "{c:?}");
    // With it: not one system allocation or free in thousands of cycles, every published
    // sample's block served by the pool and back in it.
    let c = counts();
    assert_eq!((c.allocs, c.frees), (0, 0), "{c:?}");
    assert_eq!(pool_after.overflowed, pool_before.overflowed);
    assert!(
        pool_after.served - pool_before.served >= seen_states + seen_heartbeats,
        "{pool_before:?} -> {pool_after:?}"
    );
    assert_eq!(pool_after.in_use, pool_before.in_use, "{pool_after:?}");
    // And the cycles did what they should.
    assert!(seen_states >= 2200, "{seen_states} states");
    assert!(seen_heartbeats >= 15, "{seen_heartbeats} heartbeats");
    for mode in [
        ControlMode::Velocity,
        ControlMode::GoToPose,
        ControlMode::Servo,
        ControlMode::Replay,
    ] {
        assert!(
            states_seen.iter().any(|(m, ..)| *m == mode),
            "never in {mode:?}"
        );
    }
    assert!(
        states_seen
            .iter()
            .any(|(m, s, _)| *m == ControlMode::Idle && *s == JobState::Done)
    );
    // The servo's estimates came back in the states, stamped in order.
    let mut applied_seqs: Vec<u64> = Vec::new();
    for (mode, _, applied) in &states_seen {
        if *applied == Trace::default() {
            continue;
        }
        assert_eq!(*mode, ControlMode::Servo, "{applied:?}");
        let published = applied.at(Stage::ResultPublished).unwrap();
        let received = applied.at(Stage::ControlReceived).unwrap();
        let commanded = applied.at(Stage::Commanded).unwrap();
        assert!(
            published <= received && received <= commanded,
            "{applied:?}"
        );
        if applied_seqs.last() != Some(&applied.seq) {
            applied_seqs.push(applied.seq);
        }
    }
    assert!(applied_seqs.len() >= 20, "{applied_seqs:?}");
    assert!(applied_seqs.windows(2).all(|w| w[0] < w[1]));
}

#[test]
fn controller_and_sim_arm_cycles_do_not_allocate() {
    let dir = tempfile::tempdir().unwrap();
    let traj_path = dir.path().join("demo.traj");
    Trajectory {
        samples: (0..100)
            .map(|i| TrajectorySample {
                t: i as f64 * 0.002,
                twist: [0.02, 0.0, 0.0, 0.0, 0.0, 0.1],
                gripper: 1.0,
            })
            .collect(),
    }
    .save(&traj_path)
    .unwrap();
    let traj = traj_path.to_str().unwrap().to_string();
    let params = config::parse_arm(Path::new("scene.toml"), ARM).unwrap();
    let mut arm = params.sim_arm();
    let cfg = ControlConfig {
        replay_max_samples: 1000,
        ..ControlConfig::default()
    };
    let (sink, events) = EventSink::channel();
    let mut ctl = Controller::new(&cfg, arm.limits(), arm.ee_from_camera(), sink).unwrap();
    let target = motion::geometry::pose_from_xyz_rpy_deg([0.05, 0.0, 0.4], [180.0, 0.0, 5.0]);
    let script = [
        (
            10,
            command(CommandKind::VelocityMode, 0, 0, Pose::IDENTITY, ""),
        ),
        (
            400,
            command(CommandKind::GoToPose, 1, 0, Pose::from(target), ""),
        ),
        (
            3000,
            command(CommandKind::StartServo, 2, 6, Pose::IDENTITY, ""),
        ),
        (
            3500,
            command(CommandKind::StartReplay, 3, 0, Pose::IDENTITY, &traj),
        ),
        (
            4500,
            command(CommandKind::ResetArm, 0, 0, Pose::from(target), ""),
        ),
        (
            4600,
            command(
                CommandKind::GoToPose,
                4,
                0,
                Pose::from(target * nalgebra::Isometry3::translation(0.5, 0.0, 0.0)),
                "",
            ),
        ),
        (
            4700,
            command(CommandKind::Shutdown, 0, 0, Pose::IDENTITY, ""),
        ),
    ];
    let mut now = 1_000_000_000u64;
    let mut modes = Vec::with_capacity(8192);
    for i in 0..6000u64 {
        let cmd = script.iter().find(|(at, _)| *at == i).map(|(_, c)| *c);
        let mut trace = Trace::new(i + 1);
        trace.stamps_ns[Stage::Published as usize] = now;
        trace.stamps_ns[Stage::Captured as usize] = now;
        trace.stamps_ns[Stage::ResultPublished as usize] = now;
        let twist = TwistCommand {
            trace,
            twist: [0.01, 0.0, 0.0, 0.0, 0.0, 0.05],
            gripper: 0.5,
        };
        let cam = arm.pose() * arm.ee_from_camera();
        let est = AlignmentEstimate {
            trace,
            goal_id: 2,
            status: if i % 40 == 0 {
                EstimateStatus::TooFewMatches
            } else {
                EstimateStatus::Valid
            },
            camera_delta: Pose::from(nalgebra::Isometry3::translation(0.01, 0.0, 0.0)),
            world_from_camera: Pose::from(cam),
            residual_m: 0.001,
            confidence: 1.0,
            ..Default::default()
        };
        counted(|| {
            if let Some(c) = cmd {
                ctl.handle_command(&c, now, &mut arm);
            }
            if (10..300).contains(&i) {
                ctl.handle_twist(&twist, now);
            }
            if (3000..3500).contains(&i) && i % 20 == 0 {
                ctl.handle_estimate(&est, now);
            }
            let reading = arm.read().unwrap();
            let out = ctl.step(&reading, now, 0.002);
            arm.command(&out.twist, out.gripper, 0.002).unwrap();
        });
        modes.push((ctl.mode(), ctl.job().state));
        now += 2_000_000;
        if i == 3500 {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }
    let c = counts();
    assert_eq!((c.allocs, c.frees), (0, 0), "{c:?}");
    for mode in [
        ControlMode::Velocity,
        ControlMode::WatchdogStop,
        ControlMode::GoToPose,
        ControlMode::Servo,
        ControlMode::Replay,
    ] {
        assert!(modes.iter().any(|(m, _)| *m == mode), "never in {mode:?}");
    }
    assert!(ctl.finished());
    let events: Vec<_> = events.try_iter().collect();
    assert!(events.len() >= 10, "{events:?}");
}

#[test]
fn loop_stats_record_and_snapshot_do_not_allocate() {
    let mut stats = control_proc::timing::LoopStats::new(2_000_000);
    let mut metronome = control_proc::timing::Metronome::starting_at(2_000_000, 0);
    counted(|| {
        for i in 0..100_000u64 {
            // Errors from 0 to far beyond the histogram's top, which must saturate.
            let start = metronome.started(i * 2_000_000 + (i * 7919) % 50_000_000);
            stats.record(&start);
            if i % 1000 == 0 {
                let _ = std::hint::black_box(stats.snapshot());
            }
        }
        stats.record(&control_proc::timing::CycleStart {
            ideal_ns: 0,
            actual_ns: u64::MAX / 2,
            skipped: 0,
        });
    });
    let c = counts();
    assert_eq!((c.allocs, c.frees), (0, 0), "{c:?}");
    assert_eq!(stats.cycles(), 100_001);
    assert!(stats.snapshot().missed_deadlines > 0);
}

/// The arm peer of [`ros2_backend_cycles_make_no_system_allocations`]: a simulated arm on
/// ROS 2 on its own thread, stepped by the twists it receives, its pose published every
/// 4 ms except while `paused` (the robot lost).
fn ros2_arm_peer(
    params: control_proc::ArmParams,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    paused: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<u64> {
    use ros2_io::msg::builtin_interfaces::Time;
    use ros2_io::msg::geometry_msgs::{PoseStamped, TwistStamped};
    use ros2_io::msg::std_msgs::Header;
    use ros2_io::{Qos, Wire, WireConfig, topics};
    use std::sync::atomic::Ordering;
    std::thread::spawn(move || {
        let mut arm = params.sim_arm();
        let mut wire = Wire::open(&WireConfig::default(), "arm_peer").unwrap();
        let twists = wire
            .subscription::<TwistStamped>(topics::TWIST_COMMAND, &Qos::reliable())
            .unwrap();
        let poses = wire
            .publisher::<PoseStamped>(topics::TOOL_POSE, &Qos::sensor_data())
            .unwrap();
        let (mut twist, mut received) = ([0.0; 6], 0u64);
        while !stop.load(Ordering::Relaxed) {
            for t in twists.take_all().unwrap() {
                twist = t.message.twist.to_array();
                received += 1;
            }
            arm.step(&nalgebra::Vector6::from(twist), 0.0, 0.004);
            if !paused.load(Ordering::Relaxed) {
                let p = arm.pose();
                let (t, q) = (p.translation.vector, p.rotation.coords);
                let pose =
                    ros2_io::msg::geometry_msgs::Pose::new([t.x, t.y, t.z], [q.x, q.y, q.z, q.w]);
                poses
                    .publish(PoseStamped {
                        header: Header::new(Time::now(), topics::BASE_FRAME),
                        pose,
                    })
                    .unwrap();
            }
            std::thread::sleep(std::time::Duration::from_millis(4));
        }
        received
    })
}

#[test]
fn ros2_backend_cycles_make_no_system_allocations() {
    use control_proc::ros2_robot::Ros2Robot;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    if ros2_io::netns::isolate("ros2_backend_cycles_make_no_system_allocations") {
        return;
    }
    let namespace = format!("noallocros{}", std::process::id());
    let bus = Bus::with_namespace("control", &namespace, true).unwrap();
    let tester = Bus::with_namespace("tester", &namespace, true).unwrap();
    let commands = tester.publisher::<Commands>().unwrap();
    let twists = tester.publisher::<TwistCommands>().unwrap();
    let states = tester.subscriber::<RobotStates>().unwrap();
    let heartbeats = tester.subscriber::<Heartbeats>().unwrap();

    let params = config::parse_arm(Path::new("scene.toml"), ARM).unwrap();
    let (stop, paused) = (
        Arc::new(AtomicBool::new(false)),
        Arc::new(AtomicBool::new(false)),
    );
    let peer = ros2_arm_peer(params.clone(), stop.clone(), paused.clone());
    let cfg = ControlConfig {
        backend: "ros2".into(),
        replay_max_samples: 1000,
        ..ControlConfig::default()
    };
    let mut robot = Ros2Robot::new(
        &cfg.ros2,
        &ros2_io::WireConfig::default(),
        params.limits(),
        params.ee_from_camera.isometry(),
    );
    robot.start().unwrap();
    let ctl = Controller::new(
        &cfg,
        robot.limits(),
        robot.ee_from_camera(),
        EventSink::channel().0,
    )
    .unwrap();
    let ports = Ports::open(&bus).unwrap();
    let mut control = ControlLoop::new("control", ports, robot, ctl, cfg.period_ns(), 10.0, "test");
    let _ = states.receive();
    let _ = heartbeats.receive();
    // Uncounted: until the peer's poses arrive (discovery), the loop holds the arm.
    let t0 = std::time::Instant::now();
    let mut seen_states = 0u64;
    while seen_states == 0 {
        assert!(t0.elapsed().as_secs() < 30, "no pose from the peer in 30 s");
        let tick = control.wait();
        control.cycle(tick);
        while let Ok(Some(_)) = states.receive() {
            seen_states += 1;
        }
    }
    commands
        .send_copy(command(CommandKind::VelocityMode, 0, 0, Pose::IDENTITY, ""))
        .unwrap();
    block_pool::serve_this_thread(true);
    let pool_before = GLOBAL.stats();
    COUNTS.with(|c| c.set(ZERO));
    let (mut modes, mut beats) = (Vec::with_capacity(4096), Vec::with_capacity(256));
    for i in 0..2000u64 {
        let tick = control.wait();
        twists
            .send_copy(TwistCommand::now(i, [0.02, 0.0, 0.0, 0.0, 0.0, 0.0], 0.0))
            .unwrap();
        // The robot lost for 300 ms: the stale-pose path is counted too.
        if i == 800 {
            paused.store(true, Ordering::Relaxed);
        }
        if i == 950 {
            paused.store(false, Ordering::Relaxed);
        }
        counted(|| control.cycle(tick));
        while let Ok(Some(s)) = states.receive() {
            modes.push((s.mode, s.ee_twist[0]));
        }
        while let Ok(Some(h)) = heartbeats.receive() {
            beats.push((h.state, h.detail));
        }
    }
    block_pool::serve_this_thread(false);
    let pool_after = GLOBAL.stats();
    stop.store(true, Ordering::Relaxed);
    let received = peer.join().unwrap();
    drop((control, commands, twists, states, heartbeats, tester, bus));
    shm_types::bus::remove_namespace_files(&namespace);
    let c = counts();
    assert_eq!((c.allocs, c.frees), (0, 0), "{c:?}");
    assert_eq!(pool_after.overflowed, pool_before.overflowed);
    assert_eq!(pool_after.in_use, pool_before.in_use, "{pool_after:?}");
    // And the cycles did what they should: the peer moved the arm, the stale poses
    // degraded the heartbeat with the topic named, and the arm moved again after.
    assert!(received > 1000, "{received} twists reached the peer");
    assert!(
        modes
            .iter()
            .filter(|(m, v)| *m == ControlMode::Velocity && *v > 0.01)
            .count()
            > 500,
        "the arm did not follow the jog"
    );
    let degraded = beats
        .iter()
        .filter(|(s, d)| {
            *s == shm_types::ProcessState::Degraded && d.as_str().contains("/dinobot/tool_pose")
        })
        .count();
    assert!(
        degraded >= 1,
        "{:?}",
        beats
            .iter()
            .map(|(s, d)| (s, d.as_str()))
            .collect::<Vec<_>>()
    );
    assert!(
        modes[modes.len() - 100..]
            .iter()
            .all(|(m, v)| *m == ControlMode::Velocity && *v > 0.01),
        "not moving again at the end"
    );
}
