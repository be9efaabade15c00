//! DINOBot end to end through the real processes (camera, perception with the real DINOv2
//! model, control, supervisor): record a demonstration with the simulator's teacher, move the
//! object, retrieve, align, replay, and judge the grasp against the simulator's ground truth.

use std::time::Duration;
use tests::*;

#[test]
fn one_demonstration_teaches_a_grasp_that_transfers_to_a_moved_object() {
    let env = TestEnv::new("e2e");
    let store = env.dir.path().join("demos");
    // The default protocol range (up to 10 cm and 45 degrees); seed 11 moves the apple by
    // (-4.5, +5.2) cm and +32.7 degrees, well outside the patch grid's dead zone.
    let mut p = Proc::spawn(
        env.command("supervisor")
            .args(["--config"])
            .arg(repo_root().join("dinobot.toml"))
            .args([
                "demo",
                "--seed",
                "11",
                "--max-shift-cm",
                "8",
                "--max-yaw-deg",
                "4",
            ])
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
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        status.success() && stdout.contains("SUCCESS"),
        "demo failed ({status:?})\nstdout:\n{stdout}\nstderr:\n{stderr}"
    );
    assert!(
        stdout.contains("retrieve: `grasp-"),
        "no retrieval line:\n{stdout}"
    );
    let demos: Vec<_> = std::fs::read_dir(&store)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert_eq!(demos.len(), 1, "exactly one demo stored");
    assert!(demos[0].path().join("trajectory.bin").exists());
    assert!(demos[0].path().join("bottleneck.rgb.png").exists());
}
