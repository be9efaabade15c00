//! The pipeline foundation's promises, through real processes and real shared memory:
//! frames flow at the configured rate, commanded motion moves the arm and the view, a killed
//! camera comes back while the control loop keeps its rate, and stopping leaves nothing behind.

use nalgebra::{Isometry3, Vector3};
use shm_types::topics::{Commands, Frames};
use shm_types::{CommandKind, Pose, SupervisorCommand};
use std::time::{Duration, Instant};
use tests::*;

const UP: Duration = Duration::from_secs(30);

#[test]
fn frames_flow_at_the_configured_rate_with_increasing_sequence_numbers() {
    // The rate is the pipeline's promise; the simulated sensor's noise is the simulator's
    // own cost, so this test renders clean frames. The noise now costs about 3 ms of a
    // 33 ms frame (`cargo bench -p sim --bench noise`; it was 12 ms, and a loaded
    // clean-clone CI run measured 19.5 Hz with it), the render about 24 ms: a noisy frame
    // is 1.14x a clean one's CPU, and on a 2-core VM at load 6-9 the camera's rate then
    // fell by about a tenth (median 21.3 against 24.0 Hz), below this test's 22 Hz floor.
    let p = Supervised::start("flow", &["control", "camera"], |t| {
        if let Some(toml::Value::Table(camera)) = t.get_mut("camera") {
            camera.insert("noise".into(), false.into());
        }
    })
    .unwrap();
    p.wait_up(&["control", "camera"], UP).unwrap();
    let bus = p.env.bus("watch").unwrap();
    let frames = collect_frame_seqs(&bus, Duration::from_secs(3)).unwrap();
    assert!(frames.len() > 10, "only {} frames in 3 s", frames.len());
    assert!(
        frames.windows(2).all(|w| w[1].0 > w[0].0),
        "sequence numbers must increase: {:?}",
        frames.iter().map(|f| f.0).collect::<Vec<_>>()
    );
    let span = frames.last().unwrap().1 - frames[0].1;
    let rate = (frames.len() - 1) as f64 / span.as_secs_f64();
    println!("frame rate {rate:.1} Hz over {} frames", frames.len());
    // Configured 30 Hz; a loaded 2-core VM may lose a few frames but must not drift far.
    assert!(
        (22.0..=34.0).contains(&rate),
        "frame rate {rate:.1} Hz, configured 30 Hz"
    );
}

#[test]
fn commanded_motion_moves_the_arm_and_the_rendered_view() {
    let p = Supervised::start("motion", &["control", "camera"], |_| {}).unwrap();
    p.wait_up(&["control", "camera"], UP).unwrap();
    let bus = p.env.bus("watch").unwrap();
    let start = latest_robot_state(&bus, Duration::from_secs(2)).unwrap();
    let before = newest_frame_rgb(&bus);

    let goal: Isometry3<f64> =
        Isometry3::translation(0.06, -0.04, 0.0) * start.world_from_ee.to_isometry();
    let mut cmd = SupervisorCommand::new("control", CommandKind::GoToPose);
    cmd.pose = Pose::from(&goal);
    // The publisher must outlive delivery: samples of a dropped publisher are discarded.
    let commands = bus.publisher::<Commands>().unwrap();
    commands.send_copy(cmd).unwrap();

    let end = Instant::now() + Duration::from_secs(10);
    let mut reached = false;
    while Instant::now() < end && !reached {
        let s = latest_robot_state(&bus, Duration::from_secs(1)).unwrap();
        let err: Vector3<f64> =
            s.world_from_ee.to_isometry().translation.vector - goal.translation.vector;
        reached = err.norm() < 0.002;
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        reached,
        "arm did not reach the goal pose within 10 s\n{}",
        p.log()
    );
    std::thread::sleep(Duration::from_millis(200));
    let after = newest_frame_rgb(&bus);
    let changed = before
        .iter()
        .zip(&after)
        .filter(|(a, b)| a.abs_diff(**b) > 30)
        .count();
    assert!(
        changed > before.len() / 20,
        "the view should change after a 7 cm move: only {changed} of {} bytes differ",
        before.len()
    );
}

fn newest_frame_rgb(bus: &shm_types::Bus) -> Vec<u8> {
    let sub = bus.subscriber::<Frames>().unwrap();
    let end = Instant::now() + Duration::from_secs(3);
    // Take a frame rendered after this call: drop whatever was already buffered.
    let mut first_seq = None;
    while Instant::now() < end {
        while let Some(f) = sub.receive().unwrap() {
            match first_seq {
                None => first_seq = Some(f.trace.seq),
                Some(s) if f.trace.seq > s + 1 => return f.rgb().to_vec(),
                Some(_) => {}
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("no fresh frame within 3 s");
}

#[test]
fn a_killed_camera_is_restarted_and_control_keeps_its_rate() {
    let p = Supervised::start("killcam", &["control", "camera"], |_| {}).unwrap();
    let status = p.wait_up(&["control", "camera"], UP).unwrap();
    let old_pid = process_row(&status, "camera")["pid"].as_u64().unwrap() as u32;
    let bus = p.env.bus("watch").unwrap();
    let hb_sub = bus.subscriber::<shm_types::topics::Heartbeats>().unwrap();

    let steal_at_kill = host_steal_ms();
    // SAFETY: kill(2) on the camera child's pid.
    unsafe { libc::kill(old_pid as i32, libc::SIGKILL) };
    let status = p
        .wait_status("camera restarted", UP, |s| {
            let row = process_row(s, "camera");
            row["state"] == "up" && row["pid"].as_u64().is_some_and(|pid| pid as u32 != old_pid)
        })
        .unwrap();
    assert!(process_row(&status, "camera")["restarts"].as_u64().unwrap() >= 1);
    let frames = collect_frame_seqs(&bus, Duration::from_secs(1)).unwrap();
    assert!(
        frames.len() >= 10,
        "frames did not resume: {}",
        frames.len()
    );

    // Control's heartbeats since the kill: the loop kept its rate through the restart.
    let mut beats = Vec::new();
    while let Some(hb) = hb_sub.receive().unwrap() {
        if hb.process.as_str() == "control" {
            beats.push((hb.rate_hz, hb.timing));
        }
    }
    let (Some((_, first)), Some((_, last))) = (beats.first(), beats.last()) else {
        panic!("no control heartbeats during the restart");
    };
    let rates: Vec<f32> = beats.iter().map(|(r, _)| *r).collect();
    assert_control_kept_running(
        "camera restart",
        &rates,
        last.missed_deadlines - first.missed_deadlines,
        last.cycles - first.cycles,
        steal_at_kill,
    );
}

#[test]
fn stop_ends_everything_and_a_second_run_starts_cleanly() {
    for round in 0..2 {
        let mut p = Supervised::start("stop", &["control", "camera"], |_| {}).unwrap();
        let status = p.wait_up(&["control", "camera"], UP).unwrap();
        let pids: Vec<u32> = ["control", "camera"]
            .iter()
            .map(|n| process_row(&status, n)["pid"].as_u64().unwrap() as u32)
            .collect();
        if round == 0 {
            let out = p.cli(&["stop"]).unwrap();
            assert!(out.status.success(), "stop failed: {out:?}");
        } else {
            p.proc.signal(libc::SIGINT);
        }
        let exit = p.proc.wait_timeout(Duration::from_secs(15)).unwrap();
        assert!(exit.success(), "supervisor exit {exit:?}\n{}", p.log());
        for pid in pids {
            assert!(!pid_alive(pid), "child {pid} outlived the supervisor");
        }
        let left = shm_files(&shm_types::bus::shm_prefix(&p.env.namespace));
        assert!(left.is_empty(), "shared memory left behind: {left:?}");
    }
}
