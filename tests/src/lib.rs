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

/// A `supervisor run` over the real processes, in a private namespace; killed on drop.
pub struct Supervised {
    /// The supervisor process. Declared first so that it is killed and reaped before `env`
    /// removes the namespace's files.
    pub proc: Proc,
    /// The environment (namespace, scratch folder).
    pub env: TestEnv,
    /// The config file it runs.
    pub config: PathBuf,
}

impl Supervised {
    /// Starts the repository's pipeline with `processes` only (by name), after `edit`.
    pub fn start(
        label: &str,
        processes: &[&str],
        edit: impl FnOnce(&mut toml::Table),
    ) -> Result<Self> {
        let env = TestEnv::new(label);
        let keep: Vec<String> = processes.iter().map(|s| s.to_string()).collect();
        let config = env.config(|t| {
            if let Some(toml::Value::Array(procs)) = t.get_mut("process") {
                procs.retain(|p| {
                    p.get("name")
                        .and_then(|n| n.as_str())
                        .is_some_and(|n| keep.iter().any(|k| k == n))
                });
            }
            edit(t)
        })?;
        let log = std::fs::File::create(env.dir.path().join("supervisor.log"))?;
        let proc = Proc::spawn(
            env.command("supervisor")
                .args(["run", "--config"])
                .arg(&config)
                .stdout(log.try_clone()?)
                .stderr(log),
        )?;
        Ok(Self { env, config, proc })
    }

    /// Starts the whole pipeline (control, camera, perception) after `edit`, and waits until
    /// every process is up (the first run may prepare the model: up to 3 minutes).
    pub fn start_up(label: &str, edit: impl FnOnce(&mut toml::Table)) -> Result<Self> {
        const ALL: [&str; 3] = ["control", "camera", "perception"];
        let p = Self::start(label, &ALL, edit)?;
        p.wait_up(&ALL, Duration::from_secs(180))?;
        Ok(p)
    }

    /// The supervisor's log so far (for failure messages).
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.env.dir.path().join("supervisor.log")).unwrap_or_default()
    }

    /// Runs a supervisor CLI subcommand against this pipeline.
    pub fn cli(&self, args: &[&str]) -> Result<std::process::Output> {
        Ok(self
            .env
            .command("supervisor")
            .args(args)
            .arg("--config")
            .arg(&self.config)
            .output()?)
    }

    /// Records one demo of `task` by the simulator's teacher into the scratch demo store
    /// (`demo record`): the new demo's folder.
    pub fn record_demo(&self, task: &str) -> Result<PathBuf> {
        let (store, store_s) = self.env.demo_store();
        let out = self.cli(&["demo", "record", "--task", task, "--store", &store_s])?;
        if !out.status.success() {
            bail!(
                "recording the demo failed: {}{}\n{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr),
                self.log()
            );
        }
        demo_folders(&store)?
            .into_iter()
            .next()
            .context("no demo folder in the store after recording")
    }

    /// `supervisor status --json`, when the running supervisor answers.
    pub fn status(&self) -> Option<serde_json::Value> {
        let out = self.cli(&["status", "--json"]).ok()?;
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
        (v["source"] == "supervisor").then_some(v)
    }

    /// Polls the status until `ok` holds for it.
    pub fn wait_status(
        &self,
        what: &str,
        timeout: Duration,
        ok: impl Fn(&serde_json::Value) -> bool,
    ) -> Result<serde_json::Value> {
        let end = Instant::now() + timeout;
        let mut last = None;
        while Instant::now() < end {
            if let Some(s) = self.status() {
                if ok(&s) {
                    return Ok(s);
                }
                last = Some(s);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        bail!(
            "timed out waiting for {what}; last status: {last:#?}\nsupervisor log:\n{}",
            self.log()
        )
    }

    /// Waits until every named process is up (first heartbeat seen by the supervisor).
    pub fn wait_up(&self, names: &[&str], timeout: Duration) -> Result<serde_json::Value> {
        self.wait_status(&format!("{names:?} up"), timeout, |s| {
            names.iter().all(|n| process_row(s, n)["state"] == "up")
        })
    }
}

/// The status row of process `name`.
pub fn process_row<'a>(status: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    status["processes"]
        .as_array()
        .and_then(|a| a.iter().find(|p| p["name"] == name))
        .unwrap_or(&serde_json::Value::Null)
}

impl Supervised {
    /// Pid of process `name` as the supervisor reports it, once it is up.
    pub fn pid_of(&self, name: &str) -> Result<u32> {
        let s = self.wait_up(&[name], Duration::from_secs(60))?;
        process_row(&s, name)["pid"]
            .as_u64()
            .map(|p| p as u32)
            .with_context(|| format!("no pid for `{name}` in {s:#}"))
    }

    /// Waits until `name` runs again under a pid other than `old` (restarted), returning it.
    pub fn wait_restarted(&self, name: &str, old: u32, timeout: Duration) -> Result<u32> {
        let s = self.wait_status(&format!("`{name}` restarted"), timeout, |s| {
            let row = process_row(s, name);
            row["state"] == "up" && row["pid"].as_u64().is_some_and(|p| p as u32 != old)
        })?;
        Ok(process_row(&s, name)["pid"].as_u64().unwrap_or(0) as u32)
    }

    /// Starts a supervisor CLI subcommand in the background, its output into `log` (a file
    /// name in the scratch folder).
    pub fn spawn_cli(&self, args: &[&str], log: &str) -> Result<Proc> {
        let file = std::fs::File::create(self.env.dir.path().join(log))?;
        Proc::spawn(
            self.env
                .command("supervisor")
                .args(args)
                .arg("--config")
                .arg(&self.config)
                .stdout(file.try_clone()?)
                .stderr(file),
        )
    }

    /// A file of the scratch folder, as text (empty when missing).
    pub fn read(&self, name: &str) -> String {
        std::fs::read_to_string(self.env.dir.path().join(name)).unwrap_or_default()
    }
}

/// One robot state as the watcher saw it.
#[derive(Debug, Clone, Copy)]
pub struct SeenState {
    /// When it was received.
    pub at: Instant,
    /// Control mode.
    pub mode: shm_types::ControlMode,
    /// Linear speed, m/s.
    pub speed: f64,
    /// Angular speed, rad/s.
    pub turn: f64,
    /// Job id and state.
    pub job: (u64, shm_types::JobState),
    /// Job steps (servo: estimates applied).
    pub steps: u32,
}

/// One alignment estimate as the watcher saw it.
#[derive(Debug, Clone, Copy)]
pub struct SeenEstimate {
    /// When it was received.
    pub at: Instant,
    /// Its status.
    pub status: shm_types::EstimateStatus,
    /// Goal id.
    pub goal_id: u64,
    /// Sequence number of the frame it was computed on.
    pub seq: u64,
}

/// One heartbeat as the watcher saw it.
#[derive(Debug, Clone)]
pub struct SeenBeat {
    /// When it was received.
    pub at: Instant,
    /// Process name.
    pub name: String,
    /// Its pid.
    pub pid: u32,
    /// Reported state.
    pub state: shm_types::ProcessState,
    /// Reported rate.
    pub rate_hz: f32,
    /// Loop timing (control).
    pub timing: shm_types::LoopTiming,
    /// Detail line.
    pub detail: String,
}

/// Everything the watcher saw so far.
#[derive(Debug, Default, Clone)]
pub struct Seen {
    /// Robot states, in order.
    pub states: Vec<SeenState>,
    /// Alignment estimates, in order.
    pub estimates: Vec<SeenEstimate>,
    /// Heartbeats, in order.
    pub beats: Vec<SeenBeat>,
}

impl Seen {
    /// Heartbeats of process `name`.
    pub fn beats_of<'a>(&'a self, name: &'a str) -> impl Iterator<Item = &'a SeenBeat> + 'a {
        self.beats.iter().filter(move |b| b.name == name)
    }

    /// Robot states received in `[from, to]`.
    pub fn states_between(&self, from: Instant, to: Instant) -> Vec<SeenState> {
        self.states
            .iter()
            .filter(|s| s.at >= from && s.at <= to)
            .copied()
            .collect()
    }
}

/// Records robot states, alignment estimates and heartbeats on a thread of its own, draining
/// faster than the 500 Hz robot state fills its buffer, while the test acts on the pipeline.
pub struct Watch {
    seen: std::sync::Arc<std::sync::Mutex<Seen>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<Result<()>>>,
}

impl Watch {
    /// Starts watching `env`'s pipeline.
    pub fn start(env: &TestEnv) -> Result<Self> {
        use shm_types::topics::Alignments;
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Seen::default()));
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let namespace = env.namespace.clone();
        let (seen2, stop2) = (seen.clone(), stop.clone());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        // iceoryx2 ports stay on the thread that made them.
        let thread = std::thread::spawn(move || -> Result<()> {
            let bus = Bus::with_namespace("test-watch", &namespace, false)?;
            let states = bus.subscriber::<RobotStates>()?;
            let estimates = bus.subscriber::<Alignments>()?;
            let beats = bus.subscriber::<Heartbeats>()?;
            let _ = ready_tx.send(());
            while !stop2.load(Ordering::Relaxed) {
                let mut batch = Seen::default();
                while let Some(s) = states.receive()? {
                    let (v, w) = shm_types::convert::twist_parts(&s.ee_twist);
                    batch.states.push(SeenState {
                        at: Instant::now(),
                        mode: s.mode,
                        speed: v.norm(),
                        turn: w.norm(),
                        job: (s.job_id, s.job_state),
                        steps: s.job_steps,
                    });
                }
                while let Some(e) = estimates.receive()? {
                    batch.estimates.push(SeenEstimate {
                        at: Instant::now(),
                        status: e.status,
                        goal_id: e.goal_id,
                        seq: e.trace.seq,
                    });
                }
                while let Some(h) = beats.receive()? {
                    batch.beats.push(SeenBeat {
                        at: Instant::now(),
                        name: h.process.as_str().to_string(),
                        pid: h.pid,
                        state: h.state,
                        rate_hz: h.rate_hz,
                        timing: h.timing,
                        detail: h.detail.as_str().to_string(),
                    });
                }
                {
                    let mut all = seen2.lock().expect("watch lock");
                    all.states.append(&mut batch.states);
                    all.estimates.append(&mut batch.estimates);
                    all.beats.append(&mut batch.beats);
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            Ok(())
        });
        ready_rx
            .recv_timeout(Duration::from_secs(10))
            .context("the watch thread did not connect to the bus")?;
        Ok(Self {
            seen,
            stop,
            thread: Some(thread),
        })
    }

    /// A copy of what was seen so far.
    pub fn seen(&self) -> Seen {
        self.seen.lock().expect("watch lock").clone()
    }

    /// Waits until `ok` holds for what was seen, polling every 10 ms.
    pub fn wait(&self, what: &str, timeout: Duration, ok: impl Fn(&Seen) -> bool) -> Result<Seen> {
        let end = Instant::now() + timeout;
        loop {
            {
                let seen = self.seen.lock().expect("watch lock");
                if ok(&seen) {
                    return Ok(seen.clone());
                }
            }
            if Instant::now() > end {
                bail!("timed out after {timeout:?} waiting for {what}");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Watch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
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

impl Supervised {
    /// `supervisor stop`, then checks that the supervisor exited cleanly and that the
    /// namespace left no file behind. `watchers` must be dropped before (their nodes count).
    pub fn stop_clean(mut self) -> Result<()> {
        let out = self.cli(&["stop"])?;
        if !out.status.success() {
            bail!("stop failed: {out:?}\n{}", self.log());
        }
        let exit = self.proc.wait_timeout(Duration::from_secs(20))?;
        if !exit.success() {
            bail!("supervisor exit {exit:?}\n{}", self.log());
        }
        let left = namespace_files(&self.env.namespace);
        if !left.is_empty() {
            bail!("left behind: {left:?}");
        }
        Ok(())
    }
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
