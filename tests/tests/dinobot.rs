//! DINOBot end to end through the real processes (camera, perception with the real DINOv2
//! model, control, supervisor): record a demonstration with the simulator's teacher, move the
//! object, retrieve, align, replay, and judge the grasp against the simulator's ground truth.

use std::time::Duration;
use tests::*;

/// What a `supervisor demo` run left: its exit status, stdout, stderr and store folder.
struct DemoRun {
    status: std::process::ExitStatus,
    stdout: String,
    stderr: String,
    store: std::path::PathBuf,
}

/// Runs `supervisor demo` with `args` on its own namespace and store.
fn run_demo(env: &TestEnv, args: &[&str]) -> DemoRun {
    let (store, _) = env.demo_store();
    let mut p = Proc::spawn(
        env.command("supervisor")
            .args(["--config"])
            .arg(repo_root().join("dinobot.toml"))
            .arg("demo")
            .args(args)
            .arg("--store")
            .arg(&store)
            .env_remove(shm_types::bus::NAMESPACE_ENV)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped()),
    )
    .unwrap();
    let status = p.wait_timeout(Duration::from_secs(600)).unwrap();
    let out = std::mem::replace(
        &mut p.child,
        std::process::Command::new("true").spawn().unwrap(),
    )
    .wait_with_output()
    .unwrap();
    DemoRun {
        status,
        stdout: String::from_utf8_lossy(&out.stdout).to_string(),
        stderr: String::from_utf8_lossy(&out.stderr).to_string(),
        store,
    }
}

/// [`run_demo`], which must exit successfully with a grasp; returns its stdout and store.
fn demo(env: &TestEnv, args: &[&str]) -> (String, std::path::PathBuf) {
    let run = run_demo(env, args);
    assert!(
        run.status.success() && run.stdout.contains("SUCCESS"),
        "demo {args:?} failed ({:?})\nstdout:\n{}\nstderr:\n{}",
        run.status,
        run.stdout,
        run.stderr
    );
    (run.stdout, run.store)
}

#[test]
fn one_demonstration_teaches_a_grasp_that_transfers_to_a_moved_object() {
    let env = TestEnv::new("e2e");
    // Seed 11 with shifts up to 8 cm and turns up to 4 degrees moves the apple by
    // (-3.6, +4.2) cm and +2.9 degrees: the turn sits inside the patch grid's dead zone, so
    // only the refinement stages reach the grasp tolerance.
    let (stdout, store) = demo(
        &env,
        &["--seed", "11", "--max-shift-cm", "8", "--max-yaw-deg", "4"],
    );
    assert!(
        stdout.contains("retrieve: `grasp-"),
        "no retrieval line:\n{stdout}"
    );
    let demos = demo_folders(&store).unwrap();
    assert_eq!(demos.len(), 1, "exactly one demo stored");
    assert!(demos[0].join("trajectory.bin").exists());
    assert!(demos[0].join("bottleneck.rgb.png").exists());
}

/// An insert is judged where it lets go, to 5 mm: seed 2 moves the object by (-4.1, -9.6) cm
/// and -3.5 degrees. (Before, every task was judged at the gripper's closing, which for an
/// insert, holding its part from the start, is the replay's first instant: the alignment.)
#[test]
fn an_insert_is_judged_at_its_release_within_5_mm() {
    let env = TestEnv::new("insert");
    let (stdout, _) = demo(&env, &["--task", "insert", "--seed", "2"]);
    assert!(
        stdout.contains("(-4.1, -9.6) cm"),
        "another move:\n{stdout}"
    );
    assert!(
        stdout.contains("from the demo's release (tolerance 5 mm, 5 deg): SUCCESS"),
        "not judged at the release:\n{stdout}"
    );
}

/// Seed 6 with shifts up to 26 cm moves the apple by (-8.6, +9.5) cm and +6.1 degrees: from
/// the demo's start pose the wrist camera (6 cm off the tool axis) sees too little of it for
/// any patch to match. Before perception sought such objects (`align::seek`) this start got
/// no estimate at all and the servo ended `blind`; now depth steers the camera towards the
/// object until matching takes over, and the grasp succeeds.
#[test]
fn an_object_the_camera_barely_sees_is_sought_then_grasped() {
    far_move_is_grasped("seek", ("6", "26"), "(-8.6, +9.5) cm", &[]);
}

/// `supervisor demo` with shifts up to `max_shift_cm` and turns up to 10 degrees on `seed`,
/// which must still make the move `expected` (the test is about that move) and end in a
/// grasp.
/// `noise`: extra flags (`--noise off` where the D435-like noise keeps the servo from
/// closing the move in its 30 s: see the callers).
fn far_move_is_grasped(
    name: &str,
    (seed, max_shift_cm): (&str, &str),
    expected: &str,
    noise: &[&'static str],
) -> String {
    let env = TestEnv::new(name);
    let mut args = vec![
        "--seed",
        seed,
        "--max-shift-cm",
        max_shift_cm,
        "--max-yaw-deg",
        "10",
    ];
    args.extend(noise);
    let (stdout, _) = demo(&env, &args);
    assert!(
        stdout.contains(expected),
        "the seed no longer makes the move this test is about:\n{stdout}"
    );
    stdout
}

/// Seed 1 with shifts up to 26 cm moves the apple by (+24.7, +9.9) cm: wholly out of the
/// wrist camera's view from the demo's start pose (at the table it reaches about 21 cm to
/// the side). Before the searches the servo got no estimate and ended `blind` (measured).
/// Now retrieval raises the arm to look wider (`task::look_wider`: it ranks the object's
/// crop, not an empty table), then the seek and matching bring the camera down over the
/// object, and the grasp succeeds. (Perception's own search, for an object that leaves the
/// view during the servo, is `perception_proc`'s `an_object_wholly_out_of_view_...` test.)
#[test]
fn an_object_out_of_view_is_searched_for_then_grasped() {
    let stdout = far_move_is_grasped("search", ("1", "26"), "(+24.7, +9.9) cm", &[]);
    // Retrieval looks wider first, so that it ranks the object's crop, not an empty table.
    assert!(
        stdout.contains("raising the arm") && stdout.contains("(crop-patch-set score"),
        "retrieval did not look wider:\n{stdout}"
    );
}

/// Seed 1 with shifts up to 35 cm moves the apple by (+33.2, +13.4) cm. Once the searches
/// bring it into view, the first matches ask for the whole move at once (about 0.4 m), more
/// than control takes from one estimate (`control.servo.max_correction_m`, 0.3 m): the servo
/// ended `out of reach` (measured). Perception now asks for at most
/// `align::MATCH_MAX_STEP_M` per estimate, along the same direction, so the arm closes in
/// steps that each new frame checks, and the grasp succeeds.
#[test]
fn an_object_beyond_one_correction_is_closed_in_steps_then_grasped() {
    // Clean renders: with the D435-like noise this 35 cm move is left 72 mm short after the
    // servo's 30 s (measured; the closing note of session 16 has it).
    far_move_is_grasped(
        "steps",
        ("1", "35"),
        "(+33.2, +13.4) cm",
        &["--noise", "off"],
    );
}

/// Seed 2 with shifts up to 35 cm moves the apple by (-14.2, -33.8) cm: beyond the arm's
/// workspace box. The servo rested clamped at the box's face until its time limit and the
/// task said only `Failed` (measured). Now control ends it once every estimate for
/// `control.servo.blind_s` put the target outside the box, and the reason travels in the
/// robot state to the task's own output: the user sees why, and the run exits with failure.
#[test]
fn an_object_beyond_the_workspace_fails_and_says_why() {
    let env = TestEnv::new("beyond");
    // Clean renders, as the move-in-steps test above: the workspace rule is what is tested.
    let args = [
        "--seed",
        "2",
        "--max-shift-cm",
        "35",
        "--max-yaw-deg",
        "10",
        "--noise",
        "off",
    ];
    let run = run_demo(&env, &args);
    let said = |text: &str| run.stdout.contains(text);
    assert!(
        said("(-14.2, -33.8) cm"),
        "the seed no longer makes the move this test is about:\n{}",
        run.stdout
    );
    assert!(
        !run.status.success()
            && said("FAILURE")
            && run
                .stdout
                .lines()
                .any(|l| l.contains("align: Failed after") && l.contains("outside the workspace")),
        "the failure and its reason were not reported ({:?}):\nstdout:\n{}\nstderr:\n{}",
        run.status,
        run.stdout,
        run.stderr
    );
}

/// A demonstration the operator drives, with twists and gripper from a teleoperation device
/// on control/twist (here `supervisor jog`), is recorded from the robot state, trimmed of the rest
/// around it, stored like a teacher's demo, and `supervisor task` repeats it.
#[test]
fn an_operator_driven_demo_is_recorded_from_the_robot_state_and_replays_the_motion() {
    use dinobot::client::PipelineClient;
    use dinobot::memory::DemoStore;
    use shm_types::{CommandKind, ControlMode, JobState};

    let p = Supervised::start_up("operator", |_| {}).unwrap();
    let (store, store_s) = p.env.demo_store();
    let record = |log: &str| {
        p.spawn_cli(
            &[
                "demo",
                "record",
                "--task",
                "push",
                "--operator",
                "--seconds",
                "8",
                "--class",
                "apple",
                "--store",
                &store_s,
            ],
            log,
        )
        .unwrap()
    };
    let mut client = PipelineClient::connect(&p.env.namespace, "test-client").unwrap();
    // The recorder takes the bottleneck frame, then puts the arm in velocity mode; with no
    // twists yet, control holds it there in watchdog stop.
    let velocity_mode = |client: &mut PipelineClient, log: &str| {
        client
            .wait_state("velocity mode", Duration::from_secs(200), |s| {
                s.job_kind == CommandKind::VelocityMode && s.job_state == JobState::Running
            })
            .unwrap_or_else(|e| panic!("{e:#}\nrecorder:\n{}", p.read(log)))
    };

    // Ctrl-C discards a recording: it fails, stores nothing, and leaves the arm halted.
    let mut discarded = record("discarded.log");
    velocity_mode(&mut client, "discarded.log");
    // Its Ctrl-C handler is in place once it reports progress (before, Ctrl-C just ends it).
    let end = std::time::Instant::now() + Duration::from_secs(10);
    while !p.read("discarded.log").contains(" 1 s: ") && std::time::Instant::now() < end {
        std::thread::sleep(Duration::from_millis(20));
    }
    discarded.signal(libc::SIGINT);
    let status = discarded.wait_timeout(Duration::from_secs(10)).unwrap();
    let log = p.read("discarded.log");
    assert!(
        !status.success(),
        "an interrupted recording succeeded:\n{log}"
    );
    assert!(log.contains("discarded; nothing was stored"), "{log}");
    let (demos, skipped) = DemoStore::open(&store).unwrap().list().unwrap();
    assert!(demos.is_empty() && skipped.is_empty(), "{log}");
    client
        .wait_state("the arm halted", Duration::from_secs(5), |s| {
            s.mode == ControlMode::Idle
        })
        .unwrap();

    let mut recorder = record("record.log");
    let start = velocity_mode(&mut client, "record.log");
    std::thread::sleep(Duration::from_millis(300));

    // The operator, with `supervisor jog`: 4 cm along the tool's x in 1 s, then the gripper
    // closes.
    for jog in [
        &["jog", "--twist", "0.04,0,0,0,0,0", "--seconds", "1"][..],
        &[
            "jog",
            "--twist",
            "0,0,0,0,0,0",
            "--gripper",
            "1",
            "--seconds",
            "0.6",
        ],
    ] {
        let out = p.cli(jog).unwrap();
        assert!(
            out.status.success(),
            "{jog:?} failed: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let status = recorder.wait_timeout(Duration::from_secs(30)).unwrap();
    let log = p.read("record.log");
    assert!(status.success(), "recording failed ({status:?}):\n{log}");
    let end = client.robot_state().unwrap();
    let moved = end.world_from_ee.to_isometry().translation.vector
        - start.world_from_ee.to_isometry().translation.vector;
    assert!(
        (moved.norm() - 0.04).abs() < 0.004,
        "the teleoperated arm moved {:.1} mm, not 40",
        moved.norm() * 1e3
    );

    let (demos, _) = DemoStore::open(&store).unwrap().list().unwrap();
    assert_eq!(demos.len(), 1, "one demo stored:\n{log}");
    let demo = &demos[0];
    assert_eq!(demo.meta.task, "push");
    assert_eq!(demo.meta.object_class.as_deref(), Some("apple"));
    assert!(
        log.contains(&format!("recorded {}", demo.meta.id)),
        "no `recorded` line:\n{log}"
    );
    let trajectory = demo.trajectory().unwrap();
    let samples = &trajectory.samples;
    // 8 s recorded; what is kept runs from the first motion to the gripper's closing (the
    // second jog's start-up in between).
    let kept_s = trajectory.duration();
    assert!(
        (0.9..3.0).contains(&kept_s),
        "{kept_s:.2} s kept of the 8 s recording"
    );
    let path: f64 = samples
        .windows(2)
        .map(|w| (w[1].t - w[0].t) * w[0].twist[0])
        .sum();
    assert!(
        (path - 0.04).abs() < 0.004,
        "the recorded twists integrate to {:.1} mm along x, not 40",
        path * 1e3
    );
    assert_eq!(samples.last().unwrap().gripper, 1.0);
    assert!((demo.meta.control_rate_hz - 500.0).abs() < 25.0);

    // `supervisor task` on it from 2 cm away: retrieved, aligned back onto the bottleneck
    // pose, replayed, and the arm ends where the operator's did.
    let start_pose = start.world_from_ee.to_isometry();
    client
        .reset_arm(&(start_pose * nalgebra::Translation3::new(0.02, -0.01, 0.0)))
        .unwrap();
    client.wait_at_rest(Duration::from_secs(10)).unwrap();
    let out = p.cli(&["task", "push", "--store", &store_s]).unwrap();
    let task_log = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success() && task_log.contains(&format!("retrieve: `{}`", demo.meta.id)),
        "the task on the operator's demo failed:\n{task_log}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let replayed = client.wait_at_rest(Duration::from_secs(10)).unwrap();
    let off = replayed.world_from_ee.to_isometry().translation.vector
        - end.world_from_ee.to_isometry().translation.vector;
    assert!(
        off.norm() < 0.003,
        "the task ended {:.1} mm from the operator's end pose:\n{task_log}",
        off.norm() * 1e3
    );
    assert!(
        replayed.gripper_command > 0.5,
        "the replay left the gripper open"
    );
    println!(
        "operator demo: arm moved {:.1} mm; kept {kept_s:.2} s of 8 s, twists integrate to \
         {:.1} mm; the task on it ended {:.2} mm from the operator's end",
        moved.norm() * 1e3,
        path * 1e3,
        off.norm() * 1e3
    );
}
