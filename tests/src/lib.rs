//! Harness for the end-to-end tests: finds the workspace's binaries, gives each test its own
//! iceoryx2 namespace and scratch folder, and watches the pipeline from the outside through
//! the same shared-memory topics the processes use.

use anyhow::{Context, Result, bail};
use shm_types::topics::{Frames, Heartbeats, RobotStates};
use shm_types::{Bus, Heartbeat, RobotState};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

mod supervised;
mod watch;

pub use supervised::{Supervised, process_row};
pub use watch::{Seen, SeenBeat, SeenEstimate, SeenState, Watch};

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests crate sits in the workspace root")
        .to_path_buf()
}

/// Path of a workspace binary built next to this test executable (`cargo test --workspace`
/// builds every package's binaries into the same profile folder).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("test executable lives in target/<profile>/deps");
    let path = profile_dir.join(name);
    assert!(
        path.exists(),
        "{} not built: run the tests with `cargo test --workspace`",
        path.display()
    );
    path
}

/// A private namespace and scratch folder for one test.
pub struct TestEnv {
    /// iceoryx2 namespace given to every child via `DINOBOT_NAMESPACE`.
    pub namespace: String,
    /// Scratch folder, removed on drop.
    pub dir: tempfile::TempDir,
}

static COUNTER: AtomicU32 = AtomicU32::new(0);

impl Drop for TestEnv {
    /// Removes what the namespace left in shared memory and in iceoryx2's folder: a test that
    /// ends without `Supervised::stop_clean` (a kill test, a failed assertion) would otherwise
    /// leave its dead processes' segments and node records for good. The leak checks run
    /// before this drop (children are killed by their own drops first), so cleaning here
    /// hides nothing.
    fn drop(&mut self) {
        shm_types::bus::purge_namespace_when_dead(&self.namespace, Duration::from_secs(5));
        // Likewise the control socket of a supervisor that was killed.
        let _ = std::fs::remove_file(supervisor::endpoint::socket_path(&self.namespace));
    }
}

impl TestEnv {
    /// A new environment with a unique namespace.
    pub fn new(label: &str) -> Self {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        Self {
            namespace: format!("t{}_{}_{}", std::process::id(), label, n),
            dir: tempfile::tempdir().expect("temp dir"),
        }
    }

    /// Writes the repository's `dinobot.toml` into the scratch folder with `edit` applied, with
    /// relative paths (scene, images) still pointing into the repository.
    pub fn config(&self, edit: impl FnOnce(&mut toml::Table)) -> Result<PathBuf> {
        let root = repo_root();
        let text = std::fs::read_to_string(root.join("dinobot.toml"))?;
        let mut table: toml::Table = toml::from_str(&text)?;
        if let Some(sim) = table.get_mut("sim").and_then(|v| v.as_table_mut())
            && let Some(scene) = sim.get("scene").and_then(|v| v.as_str())
        {
            let abs = root.join(scene).to_string_lossy().into_owned();
            sim.insert("scene".into(), toml::Value::String(abs));
        }
        edit(&mut table);
        let path = self.dir.path().join("dinobot.toml");
        std::fs::write(&path, toml::to_string(&table)?)?;
        Ok(path)
    }

    /// A command for workspace binary `name`, in this environment's namespace.
    pub fn command(&self, name: &str) -> Command {
        let mut cmd = Command::new(bin(name));
        cmd.env(shm_types::bus::NAMESPACE_ENV, &self.namespace)
            .stdin(Stdio::null());
        cmd
    }

    /// The scratch folder's demo store (`--store` for the CLI), and the same as text.
    pub fn demo_store(&self) -> (PathBuf, String) {
        let store = self.dir.path().join("demos");
        let text = store.to_string_lossy().into_owned();
        (store, text)
    }

    /// A bus node in this environment's namespace, for watching from the test.
    pub fn bus(&self, name: &str) -> Result<Bus> {
        Ok(Bus::with_namespace(name, &self.namespace, false)?)
    }
}

/// The demo folders in `store`, without the hidden ones a write in progress uses.
pub fn demo_folders(store: &Path) -> Result<Vec<PathBuf>> {
    Ok(std::fs::read_dir(store)?
        .filter_map(|e| e.ok())
        .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
        .map(|e| e.path())
        .collect())
}

/// A child process that is killed (and reaped) when dropped, so a failing test leaves none.
pub struct Proc {
    /// The child.
    pub child: Child,
}

impl Proc {
    /// Spawns `cmd`.
    pub fn spawn(cmd: &mut Command) -> Result<Self> {
        Ok(Self {
            child: cmd.spawn().context("spawn child")?,
        })
    }

    /// OS pid.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Sends `signal` (e.g. `libc::SIGINT`).
    pub fn signal(&self, signal: i32) {
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(self.pid() as i32, signal) };
    }

    /// Waits up to `timeout` for the child to exit; returns its status.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Result<std::process::ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait()? {
                return Ok(status);
            }
            if Instant::now() > deadline {
                bail!("process {} did not exit within {:?}", self.pid(), timeout);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Whether a process with `pid` exists (zombies count as gone once reaped by their parent).
pub fn pid_alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks for existence.
    let r = unsafe { libc::kill(pid as i32, 0) };
    if r != 0 {
        return false;
    }
    // A zombie still answers kill(0): read its state.
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| {
            s.rsplit(')')
                .next()
                .is_some_and(|rest| !rest.trim_start().starts_with('Z'))
        })
        .unwrap_or(false)
}

/// Latest heartbeat per process name, gathered for `window`.
pub fn heartbeats(bus: &Bus, window: Duration) -> Result<HashMap<String, Heartbeat>> {
    let sub = bus.subscriber::<Heartbeats>()?;
    let mut seen = HashMap::new();
    let end = Instant::now() + window;
    while Instant::now() < end {
        while let Some(s) = sub.receive()? {
            seen.insert(s.process.as_str().to_string(), *s);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(seen)
}

/// Waits until every process in `names` has sent a heartbeat, or fails after `timeout`.
pub fn wait_for_heartbeats(
    bus: &Bus,
    names: &[&str],
    timeout: Duration,
) -> Result<HashMap<String, Heartbeat>> {
    let sub = bus.subscriber::<Heartbeats>()?;
    let mut seen: HashMap<String, Heartbeat> = HashMap::new();
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        while let Some(s) = sub.receive()? {
            seen.insert(s.process.as_str().to_string(), *s);
        }
        if names.iter().all(|n| seen.contains_key(*n)) {
            return Ok(seen);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    bail!(
        "no heartbeat within {timeout:?} from {:?} (seen: {:?})",
        names
            .iter()
            .filter(|n| !seen.contains_key(**n))
            .collect::<Vec<_>>(),
        seen.keys().collect::<Vec<_>>()
    )
}

/// Sequence numbers and receive times of the frames seen for `window`.
pub fn collect_frame_seqs(bus: &Bus, window: Duration) -> Result<Vec<(u64, Instant)>> {
    let sub = bus.subscriber::<Frames>()?;
    let mut out = Vec::new();
    let end = Instant::now() + window;
    while Instant::now() < end {
        while let Some(s) = sub.receive()? {
            out.push((s.trace.seq, Instant::now()));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(out)
}

/// The newest robot state seen within `timeout`.
pub fn latest_robot_state(bus: &Bus, timeout: Duration) -> Result<RobotState> {
    let sub = bus.subscriber::<RobotStates>()?;
    let end = Instant::now() + timeout;
    let mut last = None;
    while Instant::now() < end {
        while let Some(s) = sub.receive()? {
            last = Some(*s);
        }
        if last.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    last.context("no robot state received")
}

/// Shared-memory files under /dev/shm whose name mentions `needle`.
pub fn shm_files(needle: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.contains(needle))
                .collect()
        })
        .unwrap_or_default()
}

/// Sends kill(2) `signal` to `pid` (a pipeline child, not one of ours).
pub fn signal_pid(pid: u32, signal: i32) {
    // SAFETY: plain kill(2); the pids come from the supervisor's status of our own pipeline.
    unsafe { libc::kill(pid as i32, signal) };
}

/// Files of `namespace` left in /dev/shm and in iceoryx2's folder (node and service records
/// carry the namespace's prefix in their file names). Its own walk, by a looser rule (the
/// prefix anywhere in the name) than `shm_types::bus::purge_namespace`'s, so that the tests
/// check the purge instead of repeating it.
pub fn namespace_files(namespace: &str) -> Vec<String> {
    fn walk(dir: &Path, prefix: &str, found: &mut Vec<String>) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.filter_map(|e| e.ok()) {
            let path = e.path();
            if path.is_dir() {
                walk(&path, prefix, found);
            } else if e.file_name().to_string_lossy().contains(prefix) {
                found.push(path.display().to_string());
            }
        }
    }
    let prefix = shm_types::bus::shm_prefix(namespace);
    let mut found = shm_files(&prefix);
    walk(Path::new("/tmp/iceoryx2"), &prefix, &mut found);
    found
}

/// Fails when the control loop did not keep running through a fault, judged by its
/// heartbeats' rates over the fault (`rates_hz`, one per heartbeat window) and the deadlines it
/// missed in `cycles`: its median window under half the configured 500 Hz, its worst under
/// 100 Hz, or more than 5 % of its cycles past their deadline.
///
/// On a quiet machine the figures are 500 Hz and 0 missed. One window can lose most of its
/// cycles to the host pausing the VM's vCPU, which no scheduling inside the VM prevents (traced
/// here: a SCHED_FIFO wake-up 4-6 ms late in a hard interrupt, several times a second under
/// load, with `steal` rising in /proc/stat), so the rate is judged by the median window. A loop
/// that waited on perception would still fail the worst window: one perception step is over
/// 100 ms. The failure message gives the host's steal time since `steal_from_ms` (the
/// [`host_steal_ms`] reading taken when the fault began).
pub fn assert_control_kept_running(
    what: &str,
    rates_hz: &[f32],
    missed: u64,
    cycles: u64,
    steal_from_ms: u64,
) {
    let mut rates = rates_hz.to_vec();
    rates.sort_by(f32::total_cmp);
    let (Some(&worst), Some(&median)) = (rates.first(), rates.get(rates.len() / 2)) else {
        panic!("{what}: no control heartbeat during the fault");
    };
    let steal = host_steal_ms().saturating_sub(steal_from_ms);
    assert!(
        median > 250.0,
        "{what}: control's median rate fell to {median} Hz (host steal {steal} ms)"
    );
    assert!(
        worst > 100.0,
        "{what}: control's rate fell to {worst} Hz in one window (host steal {steal} ms)"
    );
    assert!(
        missed * 20 <= cycles,
        "{what}: control missed {missed} deadlines in {cycles} cycles (host steal {steal} ms)"
    );
}

/// Time the host has run something else while this VM's CPUs had work (`steal` in
/// /proc/stat, all CPUs together, since boot), in ms; 0 where it is not reported.
pub fn host_steal_ms() -> u64 {
    let stat = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let steal_ticks: u64 = stat
        .lines()
        .find(|l| l.starts_with("cpu "))
        .and_then(|l| l.split_whitespace().nth(8))
        .and_then(|t| t.parse().ok())
        .unwrap_or(0);
    // SAFETY: sysconf has no preconditions.
    let ticks_per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as u64;
    steal_ticks * 1000 / ticks_per_s
}

/// Sets the servo's watchdog (`control.servo.estimate_timeout_ms`) and time limit
/// (`timeout_s`) in a pipeline config, for tests that break perception mid-servo; perception's
/// pacing then aims for estimates within 80 % of that watchdog (the supervisor refuses a gap
/// that is not below it).
pub fn set_servo_timeouts(t: &mut toml::Table, estimate_timeout: Duration, timeout_s: f64) {
    let gap_ms = 0.8 * estimate_timeout.as_secs_f64() * 1e3;
    t.entry("perception")
        .or_insert(toml::Value::Table(Default::default()))
        .as_table_mut()
        .expect("[perception] is a table")
        .insert("pacing_max_gap_ms".into(), toml::Value::Float(gap_ms));
    let servo = t["control"]
        .as_table_mut()
        .expect("a [control] table")
        .entry("servo")
        .or_insert(toml::Value::Table(Default::default()))
        .as_table_mut()
        .expect("[control.servo] is a table");
    servo.insert(
        "estimate_timeout_ms".into(),
        toml::Value::Integer(estimate_timeout.as_millis() as i64),
    );
    servo.insert("timeout_s".into(), toml::Value::Float(timeout_s));
    // The servo's give-up rules would end it in the middle of the faults a test stages (5 s
    // of invalid estimates from injected bad frames is `blind_s`): only the timeout ends it.
    for rule in ["stall_s", "unsure_s", "blind_s"] {
        servo.insert(rule.into(), toml::Value::Float(0.0));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Folders holding files of `namespace` (iceoryx2 keeps one per node, named by node id).
    fn folders_with(namespace: &str) -> Vec<PathBuf> {
        let mut folders: Vec<PathBuf> = namespace_files(namespace)
            .iter()
            .filter_map(|f| Path::new(f).parent().map(Path::to_path_buf))
            .filter(|d| d.parent() == Some(Path::new("/tmp/iceoryx2/nodes")))
            .collect();
        folders.sort();
        folders.dedup();
        folders
    }

    #[test]
    fn a_sigkilled_process_leaves_no_file_once_its_test_env_drops() {
        let env = TestEnv::new("leak");
        let namespace = env.namespace.clone();
        let config = env.config(|_| {}).unwrap();
        let mut camera = Proc::spawn(
            env.command("camera_proc")
                .arg("--config")
                .arg(&config)
                .stdout(Stdio::null())
                .stderr(Stdio::null()),
        )
        .unwrap();
        // Watched without a node of the test's own: the last node to leave a service removes
        // it, and the test's would tidy up after the killed camera.
        let end = Instant::now() + Duration::from_secs(60);
        let publishing = || {
            shm_files(&shm_types::bus::shm_prefix(&namespace))
                .iter()
                .any(|f| f.ends_with(".data"))
        };
        while !publishing() {
            assert!(Instant::now() < end, "camera_proc did not come up in 60 s");
            std::thread::sleep(Duration::from_millis(20));
        }
        camera.signal(libc::SIGKILL);
        camera.wait_timeout(Duration::from_secs(10)).unwrap();
        // What the kill leaves: without the clean-up below these would stay for good.
        let nodes = folders_with(&namespace);
        assert!(
            shm_files(&shm_types::bus::shm_prefix(&namespace)).len() > 1 && !nodes.is_empty(),
            "the killed camera left nothing to clean: {:?}",
            namespace_files(&namespace)
        );
        drop(camera);
        drop(env);
        assert_eq!(namespace_files(&namespace), Vec::<String>::new());
        let kept: Vec<_> = nodes.iter().filter(|d| d.exists()).collect();
        assert!(kept.is_empty(), "node folders left: {kept:?}");
    }
}
