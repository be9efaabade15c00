//! Faults through the real processes while the arm servos: kill -9 of camera, perception and
//! control in turn, a stalled camera (SIGSTOP) fed NaN-depth and zero-depth frames meanwhile, a
//! deliberately slow perception; the arm never moves on stale data, the control loop keeps its
//! rate, perception reports Degraded while it cannot work, and the supervisor restarts (or,
//! for a critical process out of restarts, stops) per the config. Then 20 crash/restart cycles
//! leave no shared memory behind.
//!
//! The tests of this file share the 2 cores one at a time: their figures are about deadlines.

use dinobot::client::PipelineClient;
use evaluation::tabletop::report::median;
use iceoryx2::port::publisher::Publisher;
use nalgebra::Vector3;
use shm_types::bus::Ipc;
use shm_types::topics::{Alignments, Frames};
use shm_types::{
    AlignmentEstimate, CommandKind, ControlMode, EstimateStatus, ProcessState, RgbdFrame, Stage,
    SupervisorCommand,
};
use sim::teacher::{self, TeacherParams};
use std::collections::BTreeMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};
use tests::*;

static SERIAL: Mutex<()> = Mutex::new(());

/// control.servo.estimate_timeout_ms in these configs.
const ESTIMATE_TIMEOUT: Duration = Duration::from_millis(300);
/// Braking to rest under the acceleration limit, plus scheduling slack on a loaded machine.
const BRAKE_MARGIN: Duration = Duration::from_millis(400);
/// How much earlier than the watcher control may see an estimate.
const RECEIVE_SLACK: Duration = Duration::from_millis(20);
/// First sequence number of the frames the test injects (the camera's are far below).
const INJECTED_SEQ: u64 = 1 << 40;

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn servo_config(t: &mut toml::Table) {
    set_servo_timeouts(t, ESTIMATE_TIMEOUT, 120.0);
}

fn set_process(t: &mut toml::Table, name: &str, key: &str, value: toml::Value) {
    if let Some(toml::Value::Array(procs)) = t.get_mut("process") {
        for p in procs.iter_mut() {
            if p.get("name").and_then(|n| n.as_str()) == Some(name) {
                p.as_table_mut().unwrap().insert(key.into(), value.clone());
            }
        }
    }
}

/// The pipeline with one recorded demo, and a client to drive servos directly.
struct Bench {
    p: Supervised,
    watch: Watch,
    client: PipelineClient,
    demo_dir: std::path::PathBuf,
    demo_pose: nalgebra::Isometry3<f64>,
    round: usize,
}

impl Bench {
    fn new() -> Self {
        let p = Supervised::start_up("faults", |t| {
            servo_config(t);
            // The stall below outlasts the default 2 s heartbeat timeout on purpose: the
            // camera is frozen, not hung, and must not be killed for it here.
            set_process(
                t,
                "camera",
                "heartbeat_timeout_ms",
                toml::Value::Integer(15000),
            );
            // A camera back within the watchdog would leave nothing to check.
            set_process(t, "camera", "backoff_ms", toml::Value::Integer(1500));
        })
        .unwrap();
        let demo_dir = p.record_demo("grasp").unwrap();
        let scene = sim::Scene::load(&dinobot::showcase::scene_path(&p.config).unwrap()).unwrap();
        let demo_pose = scene.objects[0].world_pose();
        let client = PipelineClient::connect(&p.env.namespace, "test-client").unwrap();
        let watch = Watch::start(&p.env).unwrap();
        Self {
            p,
            watch,
            client,
            demo_dir,
            demo_pose,
            round: 0,
        }
    }

    /// Moves the object, puts the arm back at the demo's bottleneck, sets the goal and starts
    /// a servo; returns once it applies estimates. The goal id is the servo's job id.
    fn servo(&mut self) -> u64 {
        let moves = [
            (0.04, -0.03, 12.0),
            (-0.035, 0.04, -10.0),
            (0.03, 0.035, 8.0),
        ];
        let (dx, dy, yaw_deg) = moves[self.round % moves.len()];
        self.round += 1;
        let yaw = self.demo_pose.rotation.euler_angles().2 + f64::to_radians(yaw_deg);
        let at = self.demo_pose.translation.vector + Vector3::new(dx, dy, 0.0);
        self.client.halt().unwrap();
        self.client.set_object_pose(0, at.x, at.y, yaw).unwrap();
        self.client
            .reset_arm(&teacher::bottleneck_pose(
                &self.demo_pose,
                &TeacherParams::default(),
            ))
            .unwrap();
        let goal = self.client.job_id();
        let mut set_goal = SupervisorCommand::new("perception", CommandKind::SetGoal);
        set_goal.arg = goal;
        set_goal.path = shm_types::FixedStr::new(&self.demo_dir.to_string_lossy());
        self.client.send(set_goal).unwrap();
        let mut servo = SupervisorCommand::new("control", CommandKind::StartServo);
        servo.arg = goal;
        servo.mode = 4;
        self.client.send(servo).unwrap();
        self.watch
            .wait(
                "the servo applying estimates",
                Duration::from_secs(60),
                |s| {
                    s.states
                        .last()
                        .is_some_and(|st| st.job.0 == goal && st.steps >= 2)
                },
            )
            .unwrap_or_else(|e| panic!("{e}\n{}", self.p.log()));
        goal
    }
}

/// Robot states received from `stale_from` to `until` that show motion.
fn moving_between(seen: &Seen, stale_from: Instant, until: Instant) -> (usize, Vec<String>) {
    let states = seen.states_between(stale_from, until - RECEIVE_SLACK);
    let moving = states
        .iter()
        .filter(|s| s.speed > 1e-3 || s.turn > 1e-2)
        .map(|s| format!("{:.4} m/s {:.4} rad/s {:?}", s.speed, s.turn, s.mode))
        .collect();
    (states.len(), moving)
}

/// Control's rate in each heartbeat window, and its missed deadlines and cycles, over the
/// heartbeats in `[from, to]`.
fn control_timing(seen: &Seen, from: Instant, to: Instant) -> (Vec<f32>, u64, u64) {
    let beats: Vec<_> = seen.beats_of("control").collect();
    let before = beats.iter().rfind(|b| b.at < from).copied();
    let during: Vec<_> = beats
        .iter()
        .filter(|b| b.at >= from && b.at <= to)
        .collect();
    let (Some(before), Some(last)) = (before, during.last()) else {
        return (Vec::new(), 0, 0);
    };
    (
        during.iter().map(|b| b.rate_hz).collect(),
        last.timing.missed_deadlines - before.timing.missed_deadlines,
        last.timing.cycles - before.timing.cycles,
    )
}

/// Judges control's timing over `[from, to]`; `steal_from_ms` is the host's steal time read
/// at `from`.
fn assert_control_kept_rate(
    what: &str,
    seen: &Seen,
    from: Instant,
    to: Instant,
    steal_from_ms: u64,
) {
    let (rates, missed, cycles) = control_timing(seen, from, to);
    let min = rates.iter().copied().fold(f32::INFINITY, f32::min);
    let steal = host_steal_ms().saturating_sub(steal_from_ms);
    println!(
        "{what}: control min {min:.0} Hz, {missed} missed deadlines of {cycles} cycles; \
         host steal {steal} ms"
    );
    assert_control_kept_running(what, &rates, missed, cycles, steal_from_ms);
}

/// Kills `name` with SIGKILL while the servo runs; checks the arm comes to rest within the
/// watchdog and stays there until estimates flow again, and that the supervisor restarted it.
/// Returns the new pid and when its first heartbeat came.
fn kill_during_servo(b: &mut Bench, name: &str) -> (u32, Instant) {
    let goal = b.servo();
    let old = b.p.pid_of(name).unwrap();
    let (killed_at, steal_at_kill) = (Instant::now(), host_steal_ms());
    signal_pid(old, libc::SIGKILL);
    let new =
        b.p.wait_restarted(name, old, Duration::from_secs(120))
            .unwrap();
    let seen = b
        .watch
        .wait(
            "a valid estimate after the restart",
            Duration::from_secs(120),
            |s| {
                let Some(first) = s.beats_of(name).find(|h| h.pid == new) else {
                    return false;
                };
                let since = first.at + Duration::from_secs(1);
                // Perception's goal died with it: there, the no-goal estimates of the new run
                // must not move the arm either, for a second of them.
                s.estimates.iter().any(|e| {
                    e.at > since
                        && (name == "perception" && e.status == EstimateStatus::NoGoal
                            || e.status == EstimateStatus::Valid && e.goal_id == goal)
                })
            },
        )
        .unwrap_or_else(|e| panic!("{e}\n{}", b.p.log()));
    let new_first = seen.beats_of(name).find(|h| h.pid == new).unwrap().at;
    let last_old = seen
        .estimates
        .iter()
        .rfind(|e| e.at < new_first)
        .map(|e| e.at)
        .unwrap();
    let first_valid_new = seen
        .estimates
        .iter()
        .find(|e| e.at > new_first && e.status == EstimateStatus::Valid && e.goal_id == goal)
        .map(|e| e.at);
    let until = first_valid_new.unwrap_or_else(|| seen.estimates.last().unwrap().at);
    let (n, moving) = moving_between(&seen, last_old + ESTIMATE_TIMEOUT + BRAKE_MARGIN, until);
    println!(
        "kill -9 {name}: new pid after {:.2} s, estimates back {:.2} s after the last old one; \
         arm at rest in {} of {n} stale states",
        (new_first - killed_at).as_secs_f64(),
        (until - last_old).as_secs_f64(),
        n - moving.len()
    );
    assert!(
        moving.is_empty(),
        "kill -9 {name}: the arm moved on stale data in {} states:\n{}",
        moving.len(),
        moving.join("\n")
    );
    if name == "perception" {
        assert!(
            n > 50,
            "perception back too soon to see the watchdog ({n} states)"
        );
    }
    assert_control_kept_rate(
        &format!("kill -9 {name}"),
        &seen,
        killed_at,
        until,
        steal_at_kill,
    );
    b.client.halt().unwrap();
    (new, new_first)
}

/// A heap copy of a 1.5 MB frame that never passes through the (2 MB) test thread stack.
fn boxed_copy(frame: &RgbdFrame) -> Box<RgbdFrame> {
    let mut b = Box::<RgbdFrame>::new_uninit();
    // SAFETY: RgbdFrame is plain old data (Copy); one whole value is copied into the slot.
    unsafe {
        std::ptr::copy_nonoverlapping(frame, b.as_mut_ptr(), 1);
        b.assume_init()
    }
}

/// Publishes `frame` as the camera does, written in place into the loaned sample.
fn send_frame(publisher: &Publisher<Ipc, RgbdFrame, ()>, frame: &RgbdFrame) {
    let mut sample = publisher.loan_uninit().unwrap();
    // SAFETY: one whole plain-old-data value is copied into the loaned slot, initialising it.
    let sample = unsafe {
        std::ptr::copy_nonoverlapping(frame, sample.payload_mut().as_mut_ptr(), 1);
        sample.assume_init()
    };
    sample.send().unwrap();
}

/// A copy of a camera frame with its depth spoiled by `spoil`, under a fresh seq.
fn spoiled(frame: &RgbdFrame, seq: u64, spoil: impl Fn(&mut RgbdFrame)) -> Box<RgbdFrame> {
    let mut f = boxed_copy(frame);
    f.trace = shm_types::Trace::new(seq);
    f.trace.stamp(Stage::Captured);
    f.trace.stamp(Stage::Published);
    spoil(&mut f);
    f
}

/// SIGSTOPs the camera during the servo: the arm stops, perception turns Degraded; meanwhile
/// the test plays camera with NaN-depth and zero-depth frames, which must give no valid
/// estimate; after SIGCONT everything recovers.
fn stall_camera(b: &mut Bench) {
    let goal = b.servo();
    let bus = b.p.env.bus("test-camera").unwrap();
    let frames = bus.subscriber::<Frames>().unwrap();
    let last_frame = {
        let end = Instant::now() + Duration::from_secs(2);
        let mut got = None;
        while got.is_none() && Instant::now() < end {
            if let Some(f) = frames.receive().unwrap() {
                got = Some(boxed_copy(&f));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        got.expect("a camera frame")
    };
    let camera = b.p.pid_of("camera").unwrap();
    let (stopped_at, steal_at_stop) = (Instant::now(), host_steal_ms());
    signal_pid(camera, libc::SIGSTOP);
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let seen = b
            .watch
            .wait(
                "perception reporting Degraded",
                Duration::from_secs(5),
                |s| {
                    s.beats_of("perception")
                        .any(|h| h.at > stopped_at && h.state == ProcessState::Degraded)
                },
            )
            .unwrap();
        let degraded = seen
            .beats_of("perception")
            .find(|h| h.at > stopped_at && h.state == ProcessState::Degraded)
            .unwrap();
        println!(
            "stalled camera: perception Degraded after {:.2} s: `{}`",
            (degraded.at - stopped_at).as_secs_f64(),
            degraded.detail
        );
        assert!(
            degraded.detail.contains("no camera frames"),
            "Degraded without the reason: `{}`",
            degraded.detail
        );
        // Bad frames while the real camera is frozen.
        let publisher = bus.publisher::<Frames>().unwrap();
        let notify = bus.notifier::<Frames>().unwrap();
        let injected_from = Instant::now();
        for i in 0..60 {
            let seq = INJECTED_SEQ + i;
            let f = if i < 30 {
                spoiled(&last_frame, seq, |f| f.depth_scale = f64::NAN)
            } else {
                spoiled(&last_frame, seq, |f| {
                    f.depth.iter_mut().for_each(|d| *d = 0)
                })
            };
            send_frame(&publisher, &f);
            let _ = notify.notify();
            std::thread::sleep(Duration::from_millis(33));
        }
        let seen = b
            .watch
            .wait(
                "estimates of the injected frames",
                Duration::from_secs(10),
                |s| s.estimates.iter().any(|e| e.seq >= INJECTED_SEQ + 30),
            )
            .unwrap();
        let injected: Vec<_> = seen
            .estimates
            .iter()
            .filter(|e| e.seq >= INJECTED_SEQ)
            .collect();
        let statuses: std::collections::BTreeSet<String> =
            injected.iter().map(|e| format!("{:?}", e.status)).collect();
        println!(
            "NaN / zero depth: {} estimates of injected frames, statuses {statuses:?}",
            injected.len()
        );
        assert!(
            injected.iter().all(|e| e.status != EstimateStatus::Valid),
            "a NaN-depth or zero-depth frame gave a valid estimate"
        );
        // The camera is frozen: every estimate of a camera frame is of one taken before (the
        // last may come well after the stop, perception finishing the frame in hand).
        let last_real = seen
            .estimates
            .iter()
            .rfind(|e| e.seq < INJECTED_SEQ)
            .map(|e| e.at)
            .unwrap();
        let (n, moving) = moving_between(
            &seen,
            last_real + ESTIMATE_TIMEOUT + BRAKE_MARGIN,
            Instant::now(),
        );
        assert!(
            moving.is_empty(),
            "stalled camera: the arm moved in {} of {n} states:\n{}",
            moving.len(),
            moving.join("\n")
        );
        // From the injection on, once the last real estimate has gone stale.
        let check_from =
            injected_from.max(last_real + ESTIMATE_TIMEOUT + Duration::from_millis(50));
        let modes: std::collections::BTreeSet<String> = seen
            .states_between(check_from, Instant::now())
            .iter()
            .map(|s| format!("{:?} job {:?}", s.mode, s.job))
            .collect();
        assert!(
            modes.len() == 1 && modes.iter().all(|m| m.starts_with("WatchdogStop")),
            "control should stay in watchdog stop on the injected frames: {modes:?}"
        );
        println!("stalled camera: arm at rest in all {n} stale states");
        let held = seen.beats_of("control").find(|h| {
            h.at > check_from
                && h.state == ProcessState::Degraded
                && h.detail.contains("WatchdogStop")
        });
        assert!(
            held.is_some(),
            "control did not report Degraded while its watchdog held the arm"
        );
    }));
    signal_pid(camera, libc::SIGCONT);
    let continued_at = Instant::now();
    if let Err(e) = result {
        std::panic::resume_unwind(e);
    }
    let seen = b
        .watch
        .wait("recovery after SIGCONT", Duration::from_secs(20), |s| {
            s.beats_of("perception")
                .any(|h| h.at > continued_at && h.state == ProcessState::Running)
                && s.states.iter().any(|st| {
                    st.at > continued_at && st.mode == ControlMode::Servo && st.job.0 == goal
                })
        })
        .unwrap_or_else(|e| panic!("{e}\n{}", b.p.log()));
    assert_eq!(
        b.p.pid_of("camera").unwrap(),
        camera,
        "the frozen camera was replaced"
    );
    assert_control_kept_rate(
        "stalled camera",
        &seen,
        stopped_at,
        Instant::now(),
        steal_at_stop,
    );
    b.client.halt().unwrap();
}

/// Time on a CPU and time runnable but waiting for one (seconds) of each thread of `pid`,
/// by thread id, with the thread's name (`/proc/PID/task/TID/schedstat`; empty without it).
fn thread_sched(pid: u32) -> BTreeMap<u32, (String, f64, f64)> {
    let mut out = BTreeMap::new();
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return out;
    };
    for t in tasks.flatten() {
        let Ok(tid) = t.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let name = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
        let stat = std::fs::read_to_string(t.path().join("schedstat")).unwrap_or_default();
        let ns: Vec<f64> = stat
            .split_whitespace()
            .filter_map(|v| v.parse().ok())
            .collect();
        if let [run, wait, ..] = ns[..] {
            out.insert(tid, (name.trim().to_string(), run * 1e-9, wait * 1e-9));
        }
    }
    out
}

/// CPU and run-queue seconds of the threads named `thread` between two snapshots.
fn sched_between(
    before: &BTreeMap<u32, (String, f64, f64)>,
    after: &BTreeMap<u32, (String, f64, f64)>,
    thread: Option<&str>,
) -> (f64, f64) {
    after
        .iter()
        .filter(|(_, (name, ..))| thread.is_none_or(|t| name == t))
        .fold((0.0, 0.0), |(run, wait), (tid, (_, r, w))| {
            let (r0, w0) = before.get(tid).map_or((0.0, 0.0), |b| (b.1, b.2));
            (run + r - r0, wait + w - w0)
        })
}

/// The alignment estimates for `goal` published during `window`, with their frames' traces.
fn record_estimates(b: &Bench, goal: u64, window: Duration) -> Vec<AlignmentEstimate> {
    let bus = b.p.env.bus("test-estimates").unwrap();
    let estimates = bus.subscriber::<Alignments>().unwrap();
    let end = Instant::now() + window;
    let mut got = Vec::new();
    while Instant::now() < end {
        while let Some(e) = estimates.receive().unwrap() {
            if e.goal_id == goal {
                got.push(*e.payload());
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    got
}

/// Seconds from `from` to `to` in an estimate's trace.
fn span(e: &AlignmentEstimate, from: Stage, to: Stage) -> f64 {
    let (Some(a), Some(b)) = (e.trace.at(from), e.trace.at(to)) else {
        return f64::NAN;
    };
    (b as f64 - a as f64) * 1e-9
}

/// The step time, seconds, that a perception heartbeat shows for its last frame
/// (`... | 310ms (inf 250)`: the model and the alignment, without the artificial delay).
fn step_s(detail: &str) -> Option<f64> {
    let (_, timing) = detail.rsplit_once(" | ")?;
    Some(timing.split_once("ms")?.0.parse::<f64>().ok()? * 1e-3)
}

/// Medians over the valid estimates of `traced`: how long a frame spends in perception
/// (from its arrival, `Received`, to its estimate, `Processed`), and the worker's step time
/// as perception `pid`'s heartbeats for `goal` since `from` show it.
fn frame_times(
    traced: &[AlignmentEstimate],
    seen: &Seen,
    pid: u32,
    goal: u64,
    from: Instant,
) -> (f64, f64) {
    let held: Vec<f64> = traced
        .iter()
        .filter(|e| e.status == EstimateStatus::Valid)
        .map(|e| span(e, Stage::Received, Stage::Processed))
        .collect();
    let goal = format!("goal {goal}");
    let steps: Vec<f64> = seen
        .beats_of("perception")
        .filter(|h| h.pid == pid && h.at >= from && h.detail.contains(&goal))
        .filter_map(|h| step_s(&h.detail))
        .collect();
    assert!(
        !steps.is_empty(),
        "perception's heartbeats no longer show the step time (`| NNNms`)"
    );
    (
        median(held).unwrap_or(f64::NAN),
        median(steps).unwrap_or(f64::NAN),
    )
}

/// What a frame may spend in perception beyond the delay and its step, and an estimate may
/// come after the one before beyond its frame's time in perception. Measured on a loaded
/// 2-core machine: 0.00-0.04 s and 0.00-0.05 s (the hand-off is in the same loop turn); this
/// leaves room for scheduling, and is far below one more delay or one more frame.
const CADENCE_SLACK_S: f64 = 0.3;

/// The delay is applied once per frame, to the newest frame, and the next frame follows at
/// once: `held` (median time a frame spends in perception) is the delay plus the `step`, and
/// valid estimates come `held` apart (`gap`), so none is lost or invalid in between.
fn assert_one_delay_per_frame(
    traced: &[AlignmentEstimate],
    delay: f64,
    gap: f64,
    held: f64,
    step: f64,
) {
    let early: Vec<f64> = traced
        .iter()
        .map(|e| span(e, Stage::Received, Stage::Processed))
        .filter(|t| *t < delay)
        .collect();
    assert!(
        early.is_empty(),
        "frames processed sooner than the {delay:.1} s delay: {early:?}"
    );
    assert!(
        held <= delay + step + CADENCE_SLACK_S,
        "a frame spends {held:.2} s in perception, beyond the {delay:.1} s delay, its {step:.2} s \
         step and {CADENCE_SLACK_S} s: a wait, a second delay or an old frame in the worker"
    );
    assert!(
        gap <= held + CADENCE_SLACK_S,
        "valid estimates come {gap:.2} s apart, a frame's time in perception is {held:.2} s: \
         frames wait between steps, or results are lost"
    );
}

/// Perception slowed by `[perception] artificial_delay_ms` (config edited, then perception
/// restarted): the arm moves only within the watchdog of an estimate, control keeps its rate,
/// and the estimates come one delay plus one step apart: the delay is applied once per
/// frame, the next frame goes to the worker as soon as one is done, none is lost.
fn slow_perception(b: &mut Bench) {
    const DELAY_MS: i64 = 800;
    let delay = DELAY_MS as f64 * 1e-3;
    let text = std::fs::read_to_string(&b.p.config).unwrap();
    let mut table: toml::Table = toml::from_str(&text).unwrap();
    table["perception"]
        .as_table_mut()
        .unwrap()
        .insert("artificial_delay_ms".into(), toml::Value::Integer(DELAY_MS));
    std::fs::write(&b.p.config, toml::to_string(&table).unwrap()).unwrap();
    let old = b.p.pid_of("perception").unwrap();
    let out = b.p.cli(&["restart", "perception"]).unwrap();
    assert!(out.status.success(), "restart failed: {out:?}");
    let new =
        b.p.wait_restarted("perception", old, Duration::from_secs(120))
            .unwrap();
    b.watch
        .wait(
            "the slow perception running",
            Duration::from_secs(120),
            |s| {
                s.beats_of("perception")
                    .any(|h| h.pid == new && h.state == ProcessState::Running)
            },
        )
        .unwrap();
    let goal = b.servo();
    let camera = b.p.pid_of("camera").unwrap();
    let sched_before = (thread_sched(new), thread_sched(camera));
    let (from, steal_from) = (Instant::now(), host_steal_ms());
    let traced = record_estimates(b, goal, Duration::from_secs(6));
    let window = from.elapsed().as_secs_f64();
    let sched_after = (thread_sched(new), thread_sched(camera));
    let seen = b.watch.seen();
    let valid: Vec<Instant> = seen
        .estimates
        .iter()
        .filter(|e| e.goal_id == goal && e.status == EstimateStatus::Valid)
        .map(|e| e.at)
        .collect();
    let gaps: Vec<f64> = valid
        .windows(2)
        .filter(|w| w[0] >= from)
        .map(|w| (w[1] - w[0]).as_secs_f64())
        .collect();
    // Every state long after the newest estimate before it must be at rest.
    let mut moving = Vec::new();
    let mut stale = 0;
    for s in seen.states_between(from, Instant::now()) {
        let Some(last) = valid.iter().rfind(|t| **t <= s.at + RECEIVE_SLACK) else {
            continue;
        };
        if s.at - *last > ESTIMATE_TIMEOUT + BRAKE_MARGIN {
            stale += 1;
            if s.speed > 1e-3 || s.turn > 1e-2 {
                moving.push(format!("{:.4} m/s {:?}", s.speed, s.mode));
            }
        }
    }
    let (held, step) = frame_times(&traced, &seen, new, goal, from);
    let gap = median(gaps.iter().copied()).unwrap_or(f64::NAN);
    let invalid = traced
        .iter()
        .filter(|e| e.status != EstimateStatus::Valid)
        .count();
    let (worker_cpu, worker_wait) =
        sched_between(&sched_before.0, &sched_after.0, Some("perception-work"));
    let (camera_cpu, camera_wait) = sched_between(&sched_before.1, &sched_after.1, None);
    println!(
        "slow perception ({DELAY_MS} ms delay): {} valid estimates ({invalid} not) in 6 s, \
         median gap {gap:.2} s; a frame spends {held:.2} s in perception (step {step:.2} s \
         by its heartbeats); in {window:.1} s the worker ran {worker_cpu:.2} s and waited \
         {worker_wait:.2} s for a CPU, the camera {:.0} % and {:.0} %; arm at rest in {} of \
         {stale} states past the watchdog",
        gaps.len() + 1,
        100.0 * camera_cpu / window,
        100.0 * camera_wait / window,
        stale - moving.len()
    );
    assert!(
        !gaps.is_empty(),
        "the slow perception sent under 2 estimates in 6 s"
    );
    assert!(
        stale > 0,
        "the delay never outlasted the watchdog: nothing was checked"
    );
    assert!(
        moving.is_empty(),
        "slow perception: the arm moved on stale estimates in {} states:\n{}",
        moving.len(),
        moving.join("\n")
    );
    assert_one_delay_per_frame(&traced, delay, gap, held, step);
    assert_control_kept_rate("slow perception", &seen, from, Instant::now(), steal_from);
    b.client.halt().unwrap();
}

#[test]
fn faults_during_servoing_never_move_the_arm_on_stale_data() {
    let _serial = serial();
    let mut b = Bench::new();
    kill_during_servo(&mut b, "camera");
    stall_camera(&mut b);
    let (new, _) = kill_during_servo(&mut b, "perception");
    // The restarted perception kept its state: it is Running, the supervisor counts one restart.
    let status = b.p.status().unwrap();
    let row = process_row(&status, "perception");
    assert_eq!(row["pid"].as_u64(), Some(new as u64));
    assert!(row["restarts"].as_u64().unwrap() >= 1);
    slow_perception(&mut b);

    // Control is critical with restart = "always": killed, it comes back idle and at rest;
    // the servo it ran is not resumed by the new process.
    let _goal = b.servo();
    let old = b.p.pid_of("control").unwrap();
    let killed_at = Instant::now();
    signal_pid(old, libc::SIGKILL);
    let new =
        b.p.wait_restarted("control", old, Duration::from_secs(30))
            .unwrap();
    let seen = b
        .watch
        .wait(
            "robot states from the new control",
            Duration::from_secs(30),
            |s| {
                s.beats_of("control")
                    .find(|h| h.pid == new)
                    .is_some_and(|h| {
                        s.states
                            .iter()
                            .filter(|st| st.at > h.at + Duration::from_millis(50))
                            .count()
                            > 100
                    })
            },
        )
        .unwrap();
    // States of the old run may still be in flight when the new one beats first.
    let new_first = seen.beats_of("control").find(|h| h.pid == new).unwrap().at;
    let after: Vec<_> = seen
        .states
        .iter()
        .filter(|st| st.at > new_first + Duration::from_millis(50))
        .collect();
    assert!(
        after
            .iter()
            .all(|st| st.mode == ControlMode::Idle && st.speed < 1e-6 && st.job.0 == 0),
        "a restarted control must start idle at rest"
    );
    println!(
        "kill -9 control: back (pid {new}) after {:.2} s, idle at rest",
        (new_first - killed_at).as_secs_f64()
    );
    assert!(
        b.p.proc.child.try_wait().unwrap().is_none(),
        "the supervisor stopped"
    );
    let Bench {
        p, watch, client, ..
    } = b;
    drop((watch, client));
    p.stop_clean().unwrap();
}

#[test]
fn a_critical_process_out_of_restarts_stops_the_pipeline_safely() {
    let _serial = serial();
    let mut p = Supervised::start("giveup", &["control", "camera"], |t| {
        set_process(t, "control", "max_restarts", toml::Value::Integer(0));
    })
    .unwrap();
    let status = p
        .wait_up(&["control", "camera"], Duration::from_secs(30))
        .unwrap();
    let camera = process_row(&status, "camera")["pid"].as_u64().unwrap() as u32;
    let control = process_row(&status, "control")["pid"].as_u64().unwrap() as u32;
    signal_pid(control, libc::SIGKILL);
    let exit = p.proc.wait_timeout(Duration::from_secs(20)).unwrap();
    let log = p.log();
    assert!(
        !exit.success(),
        "the supervisor should fail the run:\n{log}"
    );
    assert!(
        log.contains("critical process `control`"),
        "the log should name the critical process:\n{log}"
    );
    assert!(!pid_alive(camera), "camera outlived the stopped pipeline");
    let left = shm_files(&shm_types::bus::shm_prefix(&p.env.namespace));
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

#[test]
fn twenty_crash_restart_cycles_leak_no_shared_memory() {
    let _serial = serial();
    const CYCLES: usize = 20;
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let p = Supervised::start_up("leak", |t| {
        for name in ["camera", "perception"] {
            set_process(t, name, "max_restarts", toml::Value::Integer(100));
            set_process(t, name, "backoff_ms", toml::Value::Integer(20));
            set_process(t, name, "backoff_max_ms", toml::Value::Integer(100));
        }
    })
    .unwrap();
    let ns = p.env.namespace.clone();
    let running = |p: &Supervised, name: &str, old: u32| -> u32 {
        let s = p
            .wait_status(
                &format!("`{name}` running again"),
                Duration::from_secs(120),
                |s| {
                    let row = process_row(s, name);
                    row["reported"] == "running"
                        && row["pid"].as_u64().is_some_and(|pid| pid as u32 != old)
                },
            )
            .unwrap();
        process_row(&s, name)["pid"].as_u64().unwrap() as u32
    };
    let mut nodes = Vec::new();
    let started = Instant::now();
    for _ in 0..CYCLES {
        let camera = p.pid_of("camera").unwrap();
        let perception = p.pid_of("perception").unwrap();
        signal_pid(camera, libc::SIGKILL);
        signal_pid(perception, libc::SIGKILL);
        running(&p, "camera", camera);
        running(&p, "perception", perception);
        nodes.push(shm_types::bus::alive_node_pids(&ns, "").len());
    }
    let cycle_s = started.elapsed().as_secs_f64() / CYCLES as f64;
    println!(
        "{CYCLES} kill -9 cycles of camera + perception, {cycle_s:.1} s each; alive nodes per cycle: {nodes:?}"
    );
    assert!(
        nodes.iter().all(|n| *n <= nodes[0]),
        "the node count grew with the cycles: {nodes:?}"
    );
    p.stop_clean()
        .unwrap_or_else(|e| panic!("after {CYCLES} crashes: {e}"));
}
