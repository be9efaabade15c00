//! `supervisor profile` through real processes: the simulator pipeline runs busy aligning for
//! a short session, and the report it writes holds every stage, ordered stamps, decodable
//! plots and a summary, with nothing left in /dev/shm.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

const SUPERVISOR: &str = env!("CARGO_BIN_EXE_supervisor");

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("supervisor sits in the workspace root")
        .to_path_buf()
}

/// The children are found next to the supervisor binary; they are other packages' binaries.
fn require_children() {
    let dir = Path::new(SUPERVISOR).parent().unwrap();
    for name in ["camera_proc", "control_proc", "perception_proc"] {
        assert!(
            dir.join(name).exists(),
            "{} not built: run `cargo build --workspace` first (the profile starts the real pipeline)",
            dir.join(name).display()
        );
    }
}

/// The repository's config with the scene path made absolute, written into `dir`.
fn config_in(dir: &Path) -> PathBuf {
    let root = repo_root();
    let text = std::fs::read_to_string(root.join("dinobot.toml")).unwrap();
    let mut table: toml::Table = toml::from_str(&text).unwrap();
    let sim = table["sim"].as_table_mut().unwrap();
    let scene = root.join(sim["scene"].as_str().unwrap());
    sim.insert(
        "scene".into(),
        toml::Value::String(scene.display().to_string()),
    );
    let path = dir.join("dinobot.toml");
    std::fs::write(&path, toml::to_string(&table).unwrap()).unwrap();
    path
}

fn shm_files(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect()
}

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("`{key}` is not a number in {v}"))
}

/// Pipelines share two cores: one profile at a time, so each measures a pipeline, not a fight.
static ONE_PIPELINE: Mutex<()> = Mutex::new(());

/// A `supervisor profile` child in namespace `ns`, its output going to files in `dir`.
struct Profile {
    child: Child,
    stdout: PathBuf,
    stderr: PathBuf,
}

impl Profile {
    fn start(dir: &Path, ns: &str, args: &[&str]) -> Self {
        let config = config_in(dir);
        let (stdout, stderr) = (dir.join("stdout.txt"), dir.join("stderr.txt"));
        let child = Command::new(SUPERVISOR)
            .arg("profile")
            .args(args)
            .arg("--config")
            .arg(&config)
            .arg("--out")
            .arg(dir.join("out"))
            .arg("--store")
            .arg(dir.join("demos"))
            .env(shm_types::bus::NAMESPACE_ENV, ns)
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&stdout).unwrap())
            .stderr(std::fs::File::create(&stderr).unwrap())
            .spawn()
            .unwrap();
        Self {
            child,
            stdout,
            stderr,
        }
    }

    fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout).unwrap_or_default()
    }

    /// Waits for the exit (killing it after `timeout`); panics with its output unless it
    /// succeeded.
    fn wait_success(&mut self, timeout: Duration) {
        let end = Instant::now() + timeout;
        while self.child.try_wait().unwrap().is_none() && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(200));
        }
        if self.child.try_wait().unwrap().is_none() {
            let _ = self.child.kill();
        }
        let status = self.child.wait().unwrap();
        assert!(
            status.success(),
            "profile failed ({status:?})\nstdout:\n{}\nstderr:\n{}",
            self.stdout(),
            std::fs::read_to_string(&self.stderr).unwrap_or_default()
        );
    }
}

impl Drop for Profile {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn read_report(dir: &Path) -> serde_json::Value {
    let path = dir.join("out").join("report.json");
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

#[test]
fn a_short_profile_reports_every_stage_with_plots_and_leaves_no_shared_memory() {
    require_children();
    let _one = ONE_PIPELINE.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let ns = format!("prof{}", std::process::id());
    let mut profile = Profile::start(
        dir.path(),
        &ns,
        &["--duration", "10", "--baseline", "2", "--seed", "7"],
    );
    // Start-up (model load), the teacher's demo and the 12 s session fit well inside this.
    profile.wait_success(Duration::from_secs(420));
    let stdout = profile.stdout();
    let out = dir.path().join("out");

    let report = read_report(dir.path());
    let stages = report["stages"].as_array().unwrap();
    let keys: Vec<&str> = stages.iter().map(|s| s["key"].as_str().unwrap()).collect();
    for want in [
        "capture_to_publish",
        "publish_to_perception",
        "perception_processing",
        "result_publish",
        "estimate_to_control",
        "control_to_command",
        "end_to_end",
    ] {
        assert!(keys.contains(&want), "stage {want} missing from {keys:?}");
    }
    for s in stages {
        let key = &s["key"];
        // The ROS 2 wire's spans are measured only over ROS 2; this pipeline is direct.
        if key.as_str().is_some_and(|k| k.contains("wire")) {
            assert_eq!(
                num(s, "count"),
                0.0,
                "stage {key} measured without a wire: {s}"
            );
            continue;
        }
        assert!(num(s, "count") > 0.0, "stage {key} has no samples: {s}");
        assert_eq!(
            num(s, "out_of_order"),
            0.0,
            "stage {key} has unordered stamps"
        );
        let (p50, p90, p99, max) = (
            num(s, "p50_ms"),
            num(s, "p90_ms"),
            num(s, "p99_ms"),
            num(s, "max_ms"),
        );
        assert!(
            0.0 <= p50 && p50 <= p90 && p90 <= p99 && p99 <= max,
            "stage {key}: percentiles out of order: {s}"
        );
    }
    // Spans nest per sample (checked above as `out_of_order`); their percentiles need not,
    // since end to end counts only the frames control used and processing counts every frame.

    let frames = &report["frames"];
    let (camera, processed) = (
        num(frames, "camera_frames"),
        num(frames, "perception_processed"),
    );
    assert!(camera >= 30.0, "a 10 s session at up to 30 Hz: {frames}");
    assert!(processed > 0.0 && processed <= camera, "{frames}");
    assert!(num(&report["perception"], "rate_hz") > 0.0);
    let control = &report["control"];
    for window in ["baseline", "attached"] {
        assert!(
            num(&control[window], "cycles") > 0.0,
            "control {window} window: {control}"
        );
    }
    assert!(
        num(&report["workload"], "servos") >= 1.0,
        "{}",
        report["workload"]
    );
    assert_eq!(report["interrupted"], false);

    for png in ["latency_histograms.png", "timeline.png"] {
        let img =
            image::open(out.join(png)).unwrap_or_else(|e| panic!("{png} does not decode: {e}"));
        assert!(img.width() >= 800 && img.height() >= 600, "{png} is tiny");
    }
    let summary = std::fs::read_to_string(out.join("summary.txt")).unwrap();
    assert!(
        summary.contains("end-to-end capture -> command"),
        "{summary}"
    );
    assert!(
        stdout.contains("end-to-end capture -> command"),
        "summary not printed"
    );
    assert_eq!(report["shm_files_left"].as_array().unwrap().len(), 0);
    let prefix = shm_types::bus::shm_prefix(&ns);
    assert!(
        shm_files(&prefix).is_empty(),
        "left in /dev/shm: {:?}",
        shm_files(&prefix)
    );
}

#[test]
fn ctrl_c_ends_the_profile_early_and_still_writes_the_report() {
    require_children();
    let _one = ONE_PIPELINE.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let ns = format!("profint{}", std::process::id());
    let mut profile = Profile::start(
        dir.path(),
        &ns,
        &["--duration", "300", "--baseline", "1", "--seed", "3"],
    );
    let end = Instant::now() + Duration::from_secs(300);
    while !profile.stdout().contains("the recorder attaches") {
        assert!(
            Instant::now() < end && profile.child.try_wait().unwrap().is_none(),
            "the profile never began:\n{}",
            profile.stdout()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(5));
    // SAFETY: kill(2) on our own, unreaped child.
    unsafe { libc::kill(profile.child.id() as i32, libc::SIGINT) };
    profile.wait_success(Duration::from_secs(60));
    let report = read_report(dir.path());
    assert_eq!(report["interrupted"], true);
    let attached = num(&report, "attached_s");
    assert!(
        (2.0..60.0).contains(&attached),
        "attached {attached} s of a 300 s profile"
    );
    let stages = report["stages"].as_array().unwrap();
    let first = stages
        .iter()
        .find(|s| s["key"] == "capture_to_publish")
        .expect("capture_to_publish reported");
    assert!(num(first, "count") > 0.0, "{first}");
    assert!(dir.path().join("out").join("summary.txt").exists());
    assert!(profile.stdout().contains("ended early by Ctrl-C"));
    let prefix = shm_types::bus::shm_prefix(&ns);
    assert!(
        shm_files(&prefix).is_empty(),
        "left in /dev/shm: {:?}",
        shm_files(&prefix)
    );
}

#[test]
fn bad_arguments_are_clear_errors_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path());
    for (args, says) in [
        (vec!["--duration", "0"], "--duration"),
        (vec!["--duration", "5", "--dof", "5"], "--dof"),
        (vec!["--baseline=-1"], "--baseline"),
        (vec!["--max-shift-cm=-2"], "--max-shift-cm"),
        (vec!["--max-yaw-deg", "NaN"], "--max-yaw-deg"),
    ] {
        let out = Command::new(SUPERVISOR)
            .arg("profile")
            .args(&args)
            .arg("--config")
            .arg(&config)
            .arg("--out")
            .arg(dir.path().join("out"))
            .env(
                shm_types::bus::NAMESPACE_ENV,
                format!("profbad{}", std::process::id()),
            )
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} was accepted");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}
