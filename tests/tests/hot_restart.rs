//! Perception restarted in the middle of an alignment, through the real processes: once by an
//! operator (`supervisor restart perception`), once by a crash (kill -9, restarted per the
//! policy). Each time the control loop keeps its rate and deadlines, commands zero velocity
//! while the estimates are stale, and the task runner re-sends the goal to the new perception
//! so the servo resumes and the task (align, then replay) succeeds.

use dinobot::client::PipelineClient;
use nalgebra::Vector3;
use shm_types::{ControlMode, EstimateStatus, JobState};
use sim::teacher::{self, TeacherParams};
use std::time::{Duration, Instant};
use tests::*;

/// control.servo.estimate_timeout_ms in this test's config: the servo's watchdog.
const ESTIMATE_TIMEOUT: Duration = Duration::from_millis(300);
/// Braking from servo speed to rest under the acceleration limit (0.1 m/s at 1 m/s^2, 0.6
/// rad/s at 360 deg/s^2: 100 ms), plus a loaded machine's scheduling slack. Kept short: on a
/// quiet machine perception is back within about 0.7 s, and the stale window in between is
/// what this test inspects.
const BRAKE_MARGIN: Duration = Duration::from_millis(250);
/// How much earlier than the watcher control may see an estimate (the watcher polls every ms).
const RECEIVE_SLACK: Duration = Duration::from_millis(20);

#[derive(Debug, Clone, Copy)]
enum Fault {
    /// `supervisor restart perception`.
    Restart,
    /// kill -9 of perception; the supervisor restarts it (on-failure).
    Kill,
}

#[test]
fn perception_restarted_during_alignment_is_survived_and_the_task_succeeds() {
    let p = Supervised::start_up("hot", |t| {
        // Room for a model reload in the middle of the servo.
        set_servo_timeouts(t, ESTIMATE_TIMEOUT, 60.0);
    })
    .unwrap();
    let good = p.record_demo("grasp").unwrap();
    let (store, store_s) = p.env.demo_store();

    // A corrupt demo beside the good one: skipped with a message, never deleted.
    let corrupt = store.join("grasp-corrupt");
    std::fs::create_dir_all(&corrupt).unwrap();
    for e in std::fs::read_dir(&good).unwrap().filter_map(|e| e.ok()) {
        if e.path().is_file() {
            std::fs::copy(e.path(), corrupt.join(e.file_name())).unwrap();
        }
    }
    std::fs::write(
        corrupt.join("meta.json"),
        "{\"id\": \"grasp-corrupt\", \"task\": ",
    )
    .unwrap();

    let scene = sim::Scene::load(&dinobot::showcase::scene_path(&p.config).unwrap()).unwrap();
    let demo_pose = scene.objects[0].world_pose();
    let mut client = PipelineClient::connect(&p.env.namespace, "test-client").unwrap();
    let watch = Watch::start(&p.env).unwrap();
    for (i, fault) in [Fault::Restart, Fault::Kill].into_iter().enumerate() {
        // A different move each round, both well outside the patch grid's dead zone.
        let (dx, dy, yaw_deg) = [(0.04, -0.03, 12.0), (-0.035, 0.04, -10.0)][i];
        let yaw = demo_pose.rotation.euler_angles().2 + f64::to_radians(yaw_deg);
        let moved = demo_pose.translation.vector + Vector3::new(dx, dy, 0.0);
        client.set_object_pose(0, moved.x, moved.y, yaw).unwrap();
        client
            .reset_arm(&teacher::bottleneck_pose(
                &demo_pose,
                &TeacherParams::default(),
            ))
            .unwrap();
        let log = format!("task{i}.log");
        survive(&p, &watch, fault, &store_s, &log);
        let text = p.read(&log);
        assert!(
            text.lines()
                .any(|l| l.contains("memory: skipped") && l.contains("grasp-corrupt")),
            "the corrupt demo was not reported:\n{text}"
        );
    }
    assert!(
        corrupt.join("meta.json").exists() && good.join("trajectory.bin").exists(),
        "demo data was lost"
    );
    drop((watch, client));
    p.stop_clean().unwrap();
}

/// Runs the task, applies `fault` to perception once the servo is applying estimates, and
/// checks what happened around it.
fn survive(p: &Supervised, watch: &Watch, fault: Fault, store: &str, log: &str) {
    let old_pid = p.pid_of("perception").unwrap();
    let mut task = p
        .spawn_cli(&["task", "grasp", "--store", store], log)
        .unwrap();
    let servoing = watch
        .wait(
            "the servo applying estimates",
            Duration::from_secs(120),
            |s| {
                s.states
                    .last()
                    .is_some_and(|st| st.mode == ControlMode::Servo && st.steps >= 2)
            },
        )
        .unwrap_or_else(|e| panic!("{e}\ntask log:\n{}\n{}", p.read(log), p.log()));
    let servo_job = servoing.states.last().unwrap().job.0;
    let (fault_at, steal_at_fault) = (Instant::now(), host_steal_ms());
    match fault {
        Fault::Restart => {
            let out = p.cli(&["restart", "perception"]).unwrap();
            assert!(out.status.success(), "restart failed: {out:?}");
        }
        Fault::Kill => signal_pid(old_pid, libc::SIGKILL),
    }
    let new_pid = p
        .wait_restarted("perception", old_pid, Duration::from_secs(120))
        .unwrap();
    let status = task
        .wait_timeout(Duration::from_secs(180))
        .unwrap_or_else(|e| panic!("{e}\ntask log:\n{}", p.read(log)));
    let text = p.read(log);
    assert!(
        status.success(),
        "{fault:?}: the task failed ({status:?}):\n{text}\n{}",
        p.log()
    );
    assert!(
        text.contains("perception back after"),
        "{fault:?}: the task runner did not report perception's return:\n{text}"
    );
    let seen = watch.seen();

    // The new run's first heartbeat splits the estimates into the old run's and the new one's.
    let new_first = seen
        .beats_of("perception")
        .find(|b| b.pid == new_pid && b.at > fault_at)
        .map(|b| b.at)
        .expect("a heartbeat from the new perception");
    let last_old = seen
        .estimates
        .iter()
        .rfind(|e| e.at < new_first)
        .map(|e| e.at)
        .expect("estimates before the restart");
    let first_new = seen
        .estimates
        .iter()
        .find(|e| e.at > new_first && e.status == EstimateStatus::Valid && e.goal_id == servo_job)
        .map(|e| e.at)
        .expect("a valid estimate for the servo's goal from the new perception");
    let outage = first_new - last_old;

    // Stale: no estimate for longer than the watchdog. The arm must be at rest, the job alive.
    let stale_from = last_old + ESTIMATE_TIMEOUT + BRAKE_MARGIN;
    // Control may take the first new estimate a few polls before the watcher logs it.
    let stale = seen.states_between(stale_from, first_new - RECEIVE_SLACK);
    assert!(
        stale.len() > 25,
        "{fault:?}: perception was back after {outage:?}, too soon to see the watchdog ({} states)",
        stale.len()
    );
    let moving: Vec<_> = stale
        .iter()
        .filter(|s| s.speed > 1e-3 || s.turn > 1e-2)
        .map(|s| {
            format!(
                "{:.0} ms after the last estimate: {:.4} m/s {:.4} rad/s {:?}",
                (s.at - last_old).as_secs_f64() * 1e3,
                s.speed,
                s.turn,
                s.mode
            )
        })
        .collect();
    assert!(
        moving.is_empty(),
        "{fault:?}: the arm moved on stale estimates in {} of {} states (estimates back {:.0} ms after the last):\n{}",
        moving.len(),
        stale.len(),
        outage.as_secs_f64() * 1e3,
        moving.join("\n")
    );
    let wrong: Vec<_> = stale
        .iter()
        .filter(|s| s.mode != ControlMode::WatchdogStop || s.job != (servo_job, JobState::Running))
        .map(|s| {
            format!(
                "{:.0} ms: {:?} {:?}",
                (s.at - last_old).as_secs_f64() * 1e3,
                s.mode,
                s.job
            )
        })
        .collect();
    assert!(
        wrong.is_empty(),
        "{fault:?}: control should hold servo job {servo_job} in watchdog stop while estimates are stale (back after {:.0} ms):\n{}",
        outage.as_secs_f64() * 1e3,
        wrong.join("\n")
    );
    let resumed = seen
        .states
        .iter()
        .any(|s| s.at > first_new && s.job.0 == servo_job && s.mode == ControlMode::Servo);
    assert!(resumed, "{fault:?}: the servo did not resume");

    // Control: rate and missed deadlines before vs during the outage.
    let control: Vec<_> = seen.beats_of("control").collect();
    let before = control
        .iter()
        .rfind(|b| b.at < fault_at)
        .expect("a control heartbeat before the fault");
    let during: Vec<_> = control
        .iter()
        .filter(|b| b.at >= fault_at && b.at <= first_new)
        .collect();
    let after = during.last().expect("control heartbeats during the outage");
    let min_rate = during
        .iter()
        .map(|b| b.rate_hz)
        .fold(f32::INFINITY, f32::min);
    let missed = after.timing.missed_deadlines - before.timing.missed_deadlines;
    println!(
        "{fault:?}: perception back {:.2} s after its last estimate (task runner: {}); \
         control before: {:.0} Hz, {} missed of {} cycles; during ({} heartbeats): min {:.0} Hz, \
         {missed} missed of {} cycles, p99 jitter {:.0} us; arm at rest in {} stale states",
        outage.as_secs_f64(),
        text.lines()
            .find(|l| l.contains("perception back after"))
            .unwrap_or("")
            .trim(),
        before.rate_hz,
        before.timing.missed_deadlines,
        before.timing.cycles,
        during.len(),
        min_rate,
        after.timing.cycles - before.timing.cycles,
        after.timing.jitter_p99_ns as f64 / 1e3,
        stale.len()
    );
    let rates: Vec<f32> = during.iter().map(|b| b.rate_hz).collect();
    assert_control_kept_running(
        &format!("{fault:?}"),
        &rates,
        missed,
        after.timing.cycles - before.timing.cycles,
        steal_at_fault,
    );
}
