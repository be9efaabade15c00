//! The supervisor binary driving real OS processes (`sleep`, `false`): ordering, liveness,
//! restarts, stop and Ctrl-C, orphans and shared-memory leftovers. The test itself plays the
//! heartbeat side of a child where a test needs one, through the real bus.

use shm_types::topics::Heartbeats;
use shm_types::{Bus, FixedStr, Heartbeat, ProcessState};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::{Duration, Instant};

const SUPERVISOR: &str = env!("CARGO_BIN_EXE_supervisor");

/// A running `supervisor run` in a private namespace, killed on drop.
struct Pipeline {
    ns: String,
    config: PathBuf,
    child: Child,
    _dir: tempfile::TempDir,
}

impl Pipeline {
    fn start(label: &str, processes: &str) -> Self {
        let ns = format!("sup{}_{label}", std::process::id());
        let dir = tempfile::tempdir().unwrap();
        let config = dir.path().join("dinobot.toml");
        let text = format!(
            "[pipeline]\nnamespace = \"{ns}\"\nhalt_target = \"\"\nstop_grace_ms = 300\n{processes}"
        );
        std::fs::write(&config, text).unwrap();
        let child = Command::new(SUPERVISOR)
            .args(["run", "--config"])
            .arg(&config)
            .env_remove(shm_types::bus::NAMESPACE_ENV)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let p = Self {
            ns,
            config,
            child,
            _dir: dir,
        };
        p.wait_for("socket", Duration::from_secs(10), |_| true);
        p
    }

    fn cli(&self, args: &[&str]) -> std::process::Output {
        Command::new(SUPERVISOR)
            .args(args)
            .arg("--config")
            .arg(&self.config)
            .env_remove(shm_types::bus::NAMESPACE_ENV)
            .output()
            .unwrap()
    }

    fn status(&self) -> Option<serde_json::Value> {
        let out = self.cli(&["status", "--json", "--listen-ms", "1"]);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
        (v["source"] == "supervisor").then_some(v)
    }

    /// Polls the status until `ok` holds; panics with the last status otherwise.
    fn wait_for(
        &self,
        what: &str,
        timeout: Duration,
        ok: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let end = Instant::now() + timeout;
        let mut last = None;
        while Instant::now() < end {
            if let Some(s) = self.status() {
                if ok(&s) {
                    return s;
                }
                last = Some(s);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("timed out waiting for {what}; last status: {last:#?}");
    }

    fn pid_of(&self, name: &str) -> u32 {
        let p = self.wait_for(&format!("{name} to run"), Duration::from_secs(10), |s| {
            proc_row(s, name)["pid"].is_u64()
        });
        proc_row(&p, name)["pid"].as_u64().unwrap() as u32
    }

    fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let end = Instant::now() + timeout;
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            assert!(
                Instant::now() < end,
                "supervisor did not exit in {timeout:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn shm_left(&self) -> Vec<String> {
        let prefix = shm_types::bus::shm_prefix(&self.ns);
        std::fs::read_dir("/dev/shm")
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&prefix))
            .collect()
    }

    fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own, unreaped child.
        unsafe { libc::kill(self.child.id() as i32, sig) };
    }
}

impl Drop for Pipeline {
    /// Ctrl-C first so the test leaves nothing behind, SIGKILL if that does not work.
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.signal(libc::SIGINT);
            let end = Instant::now() + Duration::from_secs(5);
            while matches!(self.child.try_wait(), Ok(None)) && Instant::now() < end {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        shm_types::bus::purge_namespace_when_dead(&self.ns, Duration::from_secs(5));
        // A SIGKILLed supervisor cannot remove its control socket (the next one would).
        let _ = std::fs::remove_file(supervisor::endpoint::socket_path(&self.ns));
    }
}

fn proc_row<'a>(status: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    status["processes"]
        .as_array()
        .and_then(|a| a.iter().find(|p| p["name"] == name))
        .unwrap_or(&serde_json::Value::Null)
}

fn alive(pid: u32) -> bool {
    // Zombies are reaped by their parent; /proc state 'Z' counts as gone.
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            !s.rsplit(')')
                .next()
                .unwrap_or("")
                .trim_start()
                .starts_with('Z')
        })
        .unwrap_or(false)
}

fn wait_gone(pid: u32, timeout: Duration) -> bool {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        if !alive(pid) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

const SLEEPER: &str = "[[process]]\nname = \"a\"\nexec = \"sleep\"\nargs = [\"600\"]\n\
                       startup_timeout_ms = 60000\n";

/// Publishes heartbeats for (`name`, pid) while `on` is set, as a real child would.
struct Beater {
    on: Arc<AtomicBool>,
    pid: Arc<AtomicU32>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Beater {
    fn start(ns: &str, name: &str, pid: u32) -> Self {
        Self::start_as(ns, name, pid, ProcessState::Running)
    }

    /// Beats reporting `state`.
    fn start_as(ns: &str, name: &str, pid: u32, state: ProcessState) -> Self {
        let on = Arc::new(AtomicBool::new(true));
        let pid = Arc::new(AtomicU32::new(pid));
        let (ns, name, flag, shared_pid) =
            (ns.to_string(), name.to_string(), on.clone(), pid.clone());
        let thread = std::thread::spawn(move || {
            let bus = Bus::with_namespace("test-beater", &ns, false).unwrap();
            let publisher = bus.publisher::<Heartbeats>().unwrap();
            let mut seq = 0;
            while flag.load(Ordering::SeqCst) {
                seq += 1;
                let hb = Heartbeat {
                    trace: shm_types::Trace::new(seq),
                    process: FixedStr::new(&name),
                    pid: shared_pid.load(Ordering::SeqCst),
                    state,
                    rate_hz: 10.0,
                    detail: FixedStr::new("beating from the test"),
                    ..Heartbeat::default()
                };
                publisher.send_copy(hb).unwrap();
                std::thread::sleep(Duration::from_millis(100));
            }
        });
        Self {
            on,
            pid,
            thread: Some(thread),
        }
    }

    fn stop(&mut self) {
        self.on.store(false, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
    }
}

impl Drop for Beater {
    fn drop(&mut self) {
        self.stop();
    }
}

#[test]
fn stop_ends_children_and_leaves_no_socket_or_shared_memory() {
    let mut p = Pipeline::start("stop", SLEEPER);
    let pid = p.pid_of("a");
    assert!(!p.shm_left().is_empty(), "a running supervisor has a node");
    let out = p.cli(&["stop"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("stopped"));
    // `stop` returns only once the supervisor is done.
    assert!(!alive(pid), "child {pid} outlived `supervisor stop`");
    assert!(p.wait_exit(Duration::from_secs(5)).success());
    assert!(!Path::new(&format!("/tmp/dinobot-{}.sock", p.ns)).exists());
    assert_eq!(p.shm_left(), Vec::<String>::new());
}

#[test]
fn ctrl_c_stops_children_cleanly() {
    let mut p = Pipeline::start("sigint", SLEEPER);
    let pid = p.pid_of("a");
    p.signal(libc::SIGINT);
    assert!(p.wait_exit(Duration::from_secs(5)).success());
    assert!(!alive(pid));
    assert_eq!(p.shm_left(), Vec::<String>::new());
}

#[test]
fn sigkilled_supervisor_leaves_no_orphans() {
    let mut p = Pipeline::start("sigkill", SLEEPER);
    let pid = p.pid_of("a");
    p.signal(libc::SIGKILL);
    p.wait_exit(Duration::from_secs(5));
    assert!(
        wait_gone(pid, Duration::from_secs(2)),
        "child {pid} orphaned"
    );
    // Nobody was left to clean up; the next supervisor would, here the test does.
    assert!(shm_types::bus::remove_namespace_files(&p.ns));
    assert_eq!(p.shm_left(), Vec::<String>::new());
}

#[test]
fn dependents_wait_for_the_first_heartbeat_and_silence_means_hung() {
    let deps = "[[process]]\nname = \"a\"\nexec = \"sleep\"\nargs = [\"600\"]\n\
                startup_timeout_ms = 60000\nheartbeat_timeout_ms = 1000\nbackoff_ms = 50\n\
                [[process]]\nname = \"b\"\nexec = \"sleep\"\nargs = [\"600\"]\n\
                depends_on = [\"a\"]\nstartup_timeout_ms = 60000\n";
    let p = Pipeline::start("hb", deps);
    let pid = p.pid_of("a");
    std::thread::sleep(Duration::from_millis(300));
    let s = p.status().unwrap();
    assert_eq!(proc_row(&s, "a")["state"], "starting");
    assert_eq!(
        proc_row(&s, "b")["state"],
        "waiting",
        "b started before a was up"
    );
    assert_eq!(proc_row(&s, "b")["detail"], "waiting for a to be up");

    let mut beater = Beater::start(&p.ns, "a", pid);
    let s = p.wait_for("a up and b started", Duration::from_secs(5), |s| {
        proc_row(s, "a")["state"] == "up" && proc_row(s, "b")["pid"].is_u64()
    });
    let a = proc_row(&s, "a");
    assert_eq!(a["reported"], "running");
    assert_eq!(a["rate_hz"], 10.0);
    assert!(a["heartbeat_age_ms"].as_u64().unwrap() < 1000);

    // A beat claiming the name with a stranger's pid is not this child's.
    beater.pid.store(1, Ordering::SeqCst);
    let s = p.wait_for(
        "a killed as hung and restarted",
        Duration::from_secs(5),
        |s| {
            let a = proc_row(s, "a");
            a["restarts"] == 1 && a["pid"].as_u64().is_some_and(|v| v as u32 != pid)
        },
    );
    assert!(
        wait_gone(pid, Duration::from_secs(1)),
        "hung child {pid} not killed"
    );
    assert_eq!(proc_row(&s, "a")["state"], "starting");
    beater.stop();
}

/// A first run's perception fetching its model: it says `Starting`, so it is not up (its
/// dependents wait) and its silence is not a hang until `startup_timeout_ms` has passed.
#[test]
fn a_process_still_starting_is_not_up_and_may_fall_silent_within_its_startup_timeout() {
    let deps = "[[process]]\nname = \"a\"\nexec = \"sleep\"\nargs = [\"600\"]\n\
                startup_timeout_ms = 60000\nheartbeat_timeout_ms = 300\nbackoff_ms = 50\n\
                [[process]]\nname = \"b\"\nexec = \"sleep\"\nargs = [\"600\"]\n\
                depends_on = [\"a\"]\nstartup_timeout_ms = 60000\n";
    let p = Pipeline::start("grace", deps);
    let pid = p.pid_of("a");
    let mut beater = Beater::start_as(&p.ns, "a", pid, ProcessState::Starting);
    let s = p.wait_for("a reporting Starting", Duration::from_secs(5), |s| {
        proc_row(s, "a")["reported"] == "starting"
    });
    assert_eq!(proc_row(&s, "a")["state"], "starting", "Starting is not up");
    assert_eq!(proc_row(&s, "b")["state"], "waiting");
    // Silent, still Starting (the fetch blocks): four heartbeat timeouts pass.
    beater.stop();
    std::thread::sleep(Duration::from_millis(1200));
    let s = p.status().unwrap();
    let a = proc_row(&s, "a");
    assert_eq!(
        a["pid"].as_u64(),
        Some(u64::from(pid)),
        "killed while starting: {a}"
    );
    assert_eq!(a["restarts"], 0);
    // Ready: up, and b starts.
    let _running = Beater::start(&p.ns, "a", pid);
    p.wait_for("a up and b started", Duration::from_secs(5), |s| {
        proc_row(s, "a")["state"] == "up" && proc_row(s, "b")["pid"].is_u64()
    });
}

#[test]
fn restart_by_name_leaves_the_others_running() {
    let two = format!("{SLEEPER}[[process]]\nname = \"b\"\nexec = \"sleep\"\nargs = [\"600\"]\n");
    let p = Pipeline::start("restart", &two);
    let (a, b) = (p.pid_of("a"), p.pid_of("b"));
    let out = p.cli(&["restart", "a"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = p.wait_for("a running again", Duration::from_secs(5), |s| {
        proc_row(s, "a")["pid"]
            .as_u64()
            .is_some_and(|v| v as u32 != a)
    });
    assert!(!alive(a));
    assert_eq!(proc_row(&s, "b")["pid"].as_u64(), Some(b as u64));
    assert_eq!(proc_row(&s, "a")["restarts"], 1);

    let out = p.cli(&["restart", "nope"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no process `nope`"));
}

#[test]
fn crash_loop_of_a_critical_process_stops_the_pipeline() {
    let procs = format!(
        "{SLEEPER}[[process]]\nname = \"c\"\nexec = \"false\"\nargs = []\ncritical = true\n\
         restart = \"always\"\nmax_restarts = 2\nbackoff_ms = 300\n"
    );
    let mut p = Pipeline::start("critical", &procs);
    let pid = p.pid_of("a");
    let status = p.wait_exit(Duration::from_secs(10));
    assert!(
        !status.success(),
        "giving up on a critical process must fail the run"
    );
    assert!(!alive(pid), "the other process must be stopped too");
    assert_eq!(p.shm_left(), Vec::<String>::new());
}

#[test]
fn status_without_a_supervisor_reads_heartbeats() {
    let ns = format!("sup{}_bare", std::process::id());
    let _purge = shm_types::bus::PurgeOnDrop(ns.clone());
    let beater = Beater::start(&ns, "camera", std::process::id());
    let out = Command::new(SUPERVISOR)
        .args(["status", "--json", "--namespace", &ns, "--listen-ms", "600"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["source"], "heartbeats");
    let cam = proc_row(&v, "camera");
    assert_eq!(cam["pid"].as_u64(), Some(std::process::id() as u64));
    assert_eq!(cam["reported"], "running");
    drop(beater);

    // With nobody beating, a status query leaves no shared memory behind.
    let out = Command::new(SUPERVISOR)
        .args(["status", "--namespace", &ns, "--listen-ms", "50"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let prefix = shm_types::bus::shm_prefix(&ns);
    let left: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn bad_config_fails_with_the_field_named() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("bad.toml");
    std::fs::write(
        &config,
        "[[process]]\nname = \"a\"\nexec = \"sleep\"\nrestart = \"maybe\"\n",
    )
    .unwrap();
    let out = Command::new(SUPERVISOR)
        .args(["run", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("restart") && err.contains("maybe"), "{err}");
}
