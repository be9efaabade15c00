//! `supervisor run`: start the graph in dependency order, watch heartbeats and exits,
//! restart per policy, serve the control endpoint, and stop safely (arm first).

use crate::config::{Config, ProcessSpec};
use crate::endpoint::{Endpoint, Incoming, Request, Response};
use crate::launch;
use crate::policy::{Decision, Ending, RestartTracker};
use crate::status::{ProcessStatus, StatusReport, state_name};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use shm_types::bus::{Ipc, clean_dead_nodes, remove_namespace_files};
use shm_types::topics::{Commands, Heartbeats, RobotStates};
use shm_types::{
    Bus, CommandKind, ControlMode, Heartbeat, RobotState, Stage, SupervisorCommand, monotonic_ns,
};
use std::process::{Child, ExitStatus};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Main loop period: well below every heartbeat timeout, cheap on two cores.
const TICK: Duration = Duration::from_millis(20);

/// Why `run` returned.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outcome {
    /// What stopped the pipeline.
    pub reason: String,
    /// Whether it stopped because something failed (a critical process given up on).
    pub failed: bool,
}

/// One run of a child.
struct Run {
    child: Child,
    spawned: Instant,
    /// When the first heartbeat of this run arrived.
    up_since: Option<Instant>,
    last_beat: Option<(Heartbeat, Instant)>,
}

enum Phase {
    /// Not running; starts once its dependencies are up.
    Waiting,
    Running(Box<Run>),
    /// Will go back to waiting at `until`.
    Backoff {
        until: Instant,
        reason: String,
    },
    /// Ended and its policy leaves it down.
    Exited {
        reason: String,
    },
    /// Restarted too often.
    GaveUp {
        reason: String,
    },
    /// Stopped by the supervisor.
    Stopped,
}

struct Slot {
    spec: ProcessSpec,
    tracker: RestartTracker,
    phase: Phase,
}

impl Slot {
    fn run(&self) -> Option<&Run> {
        match &self.phase {
            Phase::Running(r) => Some(r),
            _ => None,
        }
    }

    fn is_up(&self) -> bool {
        self.run().is_some_and(|r| r.up_since.is_some())
    }
}

/// The running supervisor.
pub struct Supervisor {
    config: Config,
    namespace: String,
    slots: Vec<Slot>,
    // Ports before the bus: they must drop before their node.
    heartbeats: Subscriber<Ipc, Heartbeat, ()>,
    robot: Subscriber<Ipc, RobotState, ()>,
    commands: Publisher<Ipc, SupervisorCommand, ()>,
    _bus: Bus,
    started: Instant,
    command_seq: u64,
    interrupted: Arc<AtomicBool>,
    stop_reason: Option<Outcome>,
}

impl Supervisor {
    /// Cleans what dead nodes left, joins the bus of `namespace` and checks that every
    /// executable exists, before anything is started.
    pub fn new(
        config: Config,
        namespace: String,
        interrupted: Arc<AtomicBool>,
    ) -> anyhow::Result<Self> {
        let dir = config.path.parent().unwrap_or(std::path::Path::new("."));
        for spec in &config.processes {
            launch::resolve_exec(spec, dir)?;
        }
        let cleaned = clean_dead_nodes(&namespace);
        if cleaned > 0 {
            tracing::info!(cleaned, "removed resources of dead iceoryx2 nodes");
        }
        // Own signal handling off: Ctrl-C must reach our handler, which halts the arm first.
        let bus = Bus::with_namespace("supervisor", &namespace, false)?;
        let heartbeats = bus.subscriber::<Heartbeats>()?;
        let robot = bus.subscriber::<RobotStates>()?;
        let commands = bus.publisher::<Commands>()?;
        let slots = config
            .start_order
            .iter()
            .map(|&i| {
                let spec = config.processes[i].clone();
                Slot {
                    tracker: RestartTracker::new(&spec),
                    spec,
                    phase: Phase::Waiting,
                }
            })
            .collect();
        Ok(Self {
            config,
            namespace,
            slots,
            heartbeats,
            robot,
            commands,
            _bus: bus,
            started: Instant::now(),
            command_seq: 0,
            interrupted,
            stop_reason: None,
        })
    }

    /// Runs until stopped (Ctrl-C, SIGTERM, `supervisor stop`, or a critical process given
    /// up on), then stops everything safely. Returns why it stopped.
    pub fn run(mut self) -> anyhow::Result<Outcome> {
        let (tx, rx) = mpsc::channel::<Incoming>();
        let endpoint = Endpoint::serve(&self.namespace, tx)?;
        tracing::info!(
            namespace = %self.namespace,
            config = %self.config.path.display(),
            order = ?self.slots.iter().map(|s| s.spec.name.as_str()).collect::<Vec<_>>(),
            "supervisor started"
        );
        let mut stop_reply = None;
        while self.stop_reason.is_none() {
            self.tick();
            while let Ok((request, back)) = rx.try_recv() {
                if request == Request::Stop {
                    self.request_stop("`supervisor stop` requested", false);
                    stop_reply = Some(back);
                } else {
                    let _ = back.send(self.handle(request));
                }
            }
            if self.interrupted.load(Ordering::SeqCst) {
                self.request_stop("interrupted (SIGINT/SIGTERM)", false);
            }
            std::thread::sleep(TICK);
        }
        let outcome = self.stop_reason.clone().unwrap_or(Outcome {
            reason: String::new(),
            failed: false,
        });
        tracing::info!(reason = %outcome.reason, "stopping pipeline");
        self.shutdown();
        // Our own node goes last; then the namespace's persistent counter file can go too.
        let namespace = self.namespace.clone();
        drop(self);
        if !remove_namespace_files(&namespace) {
            tracing::warn!(%namespace, "shared-memory files remain: another node of the namespace is alive");
        }
        let done = Response::Done {
            message: format!("pipeline in namespace `{namespace}` stopped"),
        };
        endpoint.close(stop_reply.map(|back| (back, done)));
        Ok(outcome)
    }

    fn request_stop(&mut self, reason: &str, failed: bool) {
        if self.stop_reason.is_none() {
            self.stop_reason = Some(Outcome {
                reason: reason.to_string(),
                failed,
            });
        }
    }

    /// One pass: heartbeats, exits, hangs, pending starts.
    fn tick(&mut self) {
        self.drain_heartbeats();
        while let Ok(Some(_)) = self.robot.receive() {}
        let now = Instant::now();
        for i in 0..self.slots.len() {
            self.reap(i);
            self.check_hung(i, now);
            self.advance(i, now);
        }
    }

    fn drain_heartbeats(&mut self) {
        loop {
            let hb = match self.heartbeats.receive() {
                Ok(Some(sample)) => *sample.payload(),
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("receiving heartbeats: {e:?}");
                    break;
                }
            };
            self.note_heartbeat(hb);
        }
    }

    fn note_heartbeat(&mut self, hb: Heartbeat) {
        let Some(slot) = self
            .slots
            .iter_mut()
            .find(|s| s.spec.name == hb.process.as_str())
        else {
            return;
        };
        let Phase::Running(run) = &mut slot.phase else {
            return;
        };
        // A beat from an earlier run (still in the buffer) or a stranger is not this run's.
        if hb.pid != run.child.id() {
            return;
        }
        let now = Instant::now();
        // Up means ready: a process still preparing (`Starting`) keeps its dependents waiting.
        if run.up_since.is_none() && hb.state != shm_types::ProcessState::Starting {
            run.up_since = Some(now);
            tracing::info!(
                process = %slot.spec.name,
                pid = hb.pid,
                startup_ms = now.duration_since(run.spawned).as_millis() as u64,
                "process up (first heartbeat past Starting)"
            );
        }
        run.last_beat = Some((hb, now));
    }

    /// Collects an exited child.
    fn reap(&mut self, i: usize) {
        let Phase::Running(run) = &mut self.slots[i].phase else {
            return;
        };
        match run.child.try_wait() {
            Ok(Some(status)) => self.ended(i, launch::ending_of(status)),
            Ok(None) => {}
            Err(e) => tracing::warn!(process = %self.slots[i].spec.name, "waitpid: {e}"),
        }
    }

    /// Kills a child that stopped beating (or never started to).
    fn check_hung(&mut self, i: usize, now: Instant) {
        let slot = &self.slots[i];
        let Some(run) = slot.run() else { return };
        let Some(why) = crate::policy::hang(
            now.duration_since(run.spawned),
            run.last_beat
                .as_ref()
                .map(|(hb, at)| (hb.state, now.duration_since(*at))),
            slot.spec.heartbeat_timeout(),
            slot.spec.startup_timeout(),
        ) else {
            return;
        };
        tracing::warn!(process = %slot.spec.name, pid = run.child.id(), %why, "process hung; killing it");
        let Phase::Running(run) = &mut self.slots[i].phase else {
            return;
        };
        launch::signal_group(&run.child, libc::SIGKILL);
        let _ = run.child.wait();
        self.ended(i, Ending::Hung(why));
    }

    /// Moves waiting and backed-off processes along.
    fn advance(&mut self, i: usize, now: Instant) {
        match &self.slots[i].phase {
            Phase::Backoff { until, .. } if now >= *until => self.slots[i].phase = Phase::Waiting,
            Phase::Waiting if self.deps_up(i) => self.start(i),
            _ => {}
        }
    }

    fn deps_up(&self, i: usize) -> bool {
        self.slots[i]
            .spec
            .depends_on
            .iter()
            .all(|d| self.slots.iter().any(|s| s.spec.name == *d && s.is_up()))
    }

    /// Which dependencies of `slot` are not up yet, for status.
    fn waiting_for(&self, slot: &Slot) -> String {
        let down: Vec<&str> = slot
            .spec
            .depends_on
            .iter()
            .filter(|d| !self.slots.iter().any(|s| s.spec.name == **d && s.is_up()))
            .map(String::as_str)
            .collect();
        format!("waiting for {} to be up", down.join(", "))
    }

    fn start(&mut self, i: usize) {
        let slot = &self.slots[i];
        match launch::spawn(&slot.spec, &self.config, &self.namespace) {
            Ok(child) => {
                tracing::info!(process = %slot.spec.name, pid = child.id(), exec = %slot.spec.exec, "process started");
                self.slots[i].phase = Phase::Running(Box::new(Run {
                    child,
                    spawned: Instant::now(),
                    up_since: None,
                    last_beat: None,
                }));
            }
            Err(e) => {
                tracing::error!("{e}");
                self.after_end(i, Ending::Failed(e.to_string()));
            }
        }
    }

    /// A run ended: clean shared memory it may have left, then apply the restart policy.
    fn ended(&mut self, i: usize, ending: Ending) {
        let slot = &self.slots[i];
        let pid = slot.run().map(|r| r.child.id());
        if ending == Ending::Clean {
            tracing::info!(process = %slot.spec.name, pid, "process exited cleanly");
        } else {
            tracing::warn!(process = %slot.spec.name, pid, ending = ?ending, "process ended");
        }
        self.slots[i].phase = Phase::Waiting;
        let cleaned = clean_dead_nodes(&self.namespace);
        if cleaned > 0 {
            tracing::info!(cleaned, "removed resources of dead iceoryx2 nodes");
        }
        self.after_end(i, ending);
    }

    fn after_end(&mut self, i: usize, ending: Ending) {
        let slot = &mut self.slots[i];
        let reason = match &ending {
            Ending::Clean => "exited cleanly".to_string(),
            Ending::Failed(why) => why.clone(),
            Ending::Hung(why) => format!("hung: {why}"),
            Ending::Requested => "restart requested".to_string(),
        };
        slot.phase = match slot.tracker.decide(&ending, Instant::now()) {
            Decision::Restart { .. } if ending == Ending::Requested => {
                tracing::info!(process = %slot.spec.name, "restarting on request");
                Phase::Backoff {
                    until: Instant::now(),
                    reason,
                }
            }
            Decision::Restart { delay, attempt } => {
                tracing::info!(
                    process = %slot.spec.name, %reason, delay_ms = delay.as_millis() as u64,
                    attempt, max_restarts = slot.spec.max_restarts, "restarting"
                );
                Phase::Backoff {
                    until: Instant::now() + delay,
                    reason,
                }
            }
            Decision::Leave => {
                tracing::info!(process = %slot.spec.name, %reason, policy = ?slot.spec.restart, "not restarting");
                Phase::Exited { reason }
            }
            Decision::GiveUp { restarts } => {
                let reason = format!(
                    "{reason}; gave up after {restarts} restarts within {} ms",
                    slot.spec.restart_window_ms
                );
                tracing::error!(process = %slot.spec.name, %reason, critical = slot.spec.critical, "giving up");
                let critical = slot
                    .spec
                    .critical
                    .then(|| format!("critical process `{}`: {reason}", slot.spec.name));
                slot.phase = Phase::GaveUp { reason };
                if let Some(why) = critical {
                    self.request_stop(&why, true);
                }
                return;
            }
        };
    }

    fn handle(&mut self, request: Request) -> Response {
        match request {
            Request::Status => Response::Status(self.report()),
            Request::Restart { name } => self.restart(&name),
            Request::Stop => Response::Error {
                message: "stop is handled by the main loop".into(),
            },
        }
    }

    /// Restarts `name` now, leaving the others running.
    fn restart(&mut self, name: &str) -> Response {
        let Some(i) = self.slots.iter().position(|s| s.spec.name == name) else {
            return Response::Error {
                message: format!(
                    "no process `{name}`; known: {:?}",
                    self.slots.iter().map(|s| &s.spec.name).collect::<Vec<_>>()
                ),
            };
        };
        tracing::info!(process = %name, "restart requested");
        if self.slots[i].run().is_some() {
            let status = self.stop_child(i);
            tracing::info!(process = %name, ?status, "stopped for restart");
            let cleaned = clean_dead_nodes(&self.namespace);
            if cleaned > 0 {
                tracing::info!(cleaned, "removed resources of dead iceoryx2 nodes");
            }
        }
        self.after_end(i, Ending::Requested);
        Response::Done {
            message: format!("`{name}` restarting"),
        }
    }

    /// The status rows.
    fn report(&self) -> StatusReport {
        let now = Instant::now();
        let processes = self
            .slots
            .iter()
            .map(|s| {
                let (state, detail) = match &s.phase {
                    Phase::Waiting => ("waiting", self.waiting_for(s)),
                    Phase::Running(r) if r.up_since.is_none() => ("starting", String::new()),
                    Phase::Running(_) => ("up", String::new()),
                    Phase::Backoff { until, reason } => (
                        "backoff",
                        format!(
                            "{reason}; restart in {} ms",
                            until.saturating_duration_since(now).as_millis()
                        ),
                    ),
                    Phase::Exited { reason } => ("exited", reason.clone()),
                    Phase::GaveUp { reason } => ("gave-up", reason.clone()),
                    Phase::Stopped => ("stopped", String::new()),
                };
                let run = s.run();
                let beat = run.and_then(|r| r.last_beat);
                ProcessStatus {
                    name: s.spec.name.clone(),
                    pid: run.map(|r| r.child.id()),
                    state: state.into(),
                    reported: beat.map(|(hb, _)| state_name(hb.state).into()),
                    uptime_s: run.map(|r| now.duration_since(r.spawned).as_secs_f64()),
                    restarts: s.tracker.total(),
                    heartbeat_age_ms: beat.map(|(_, at)| now.duration_since(at).as_millis() as u64),
                    rate_hz: beat.map(|(hb, _)| hb.rate_hz),
                    detail: beat
                        .map(|(hb, _)| hb.detail.as_str().to_string())
                        .unwrap_or(detail),
                }
            })
            .collect();
        StatusReport {
            namespace: self.namespace.clone(),
            source: "supervisor".into(),
            supervisor_pid: Some(std::process::id()),
            supervisor_uptime_s: Some(self.started.elapsed().as_secs_f64()),
            processes,
        }
    }

    fn send(&mut self, target: &str, kind: CommandKind) {
        self.command_seq += 1;
        let mut cmd = SupervisorCommand::new(target, kind);
        cmd.trace = shm_types::Trace::new(self.command_seq);
        cmd.trace.stamp(Stage::Published);
        if let Err(e) = self.commands.send_copy(cmd) {
            tracing::warn!(target, ?kind, "cannot send command: {e:?}");
        }
    }

    /// Zero velocity first, then every child in reverse dependency order, then clean up.
    fn shutdown(&mut self) {
        self.halt_arm();
        for i in (0..self.slots.len()).rev() {
            if self.slots[i].run().is_some() {
                let status = self.stop_child(i);
                tracing::info!(process = %self.slots[i].spec.name, ?status, "process stopped");
            }
            if matches!(
                self.slots[i].phase,
                Phase::Running(_) | Phase::Waiting | Phase::Backoff { .. }
            ) {
                self.slots[i].phase = Phase::Stopped;
            }
        }
        let cleaned = clean_dead_nodes(&self.namespace);
        tracing::info!(cleaned, "pipeline stopped");
    }

    /// Sends Halt to the arm's process and waits for it to report Idle.
    fn halt_arm(&mut self) {
        let target = self.config.pipeline.halt_target.clone();
        let Some(i) = self.slots.iter().position(|s| s.spec.name == target) else {
            return;
        };
        if self.slots[i].run().is_none() {
            return;
        }
        while let Ok(Some(_)) = self.robot.receive() {}
        let sent_ns = monotonic_ns();
        self.send(&target, CommandKind::Halt);
        let timeout = Duration::from_millis(self.config.pipeline.halt_timeout_ms);
        let start = Instant::now();
        while start.elapsed() < timeout {
            while let Ok(Some(sample)) = self.robot.receive() {
                let state = sample.payload();
                let fresh = state.trace.at(Stage::Captured).is_none_or(|t| t >= sent_ns);
                if fresh && at_rest(state) {
                    tracing::info!(
                        process = %target,
                        ms = start.elapsed().as_millis() as u64,
                        "arm halted (Idle, at rest)"
                    );
                    return;
                }
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        tracing::warn!(process = %target, timeout_ms = timeout.as_millis() as u64, "arm did not report Idle in time; stopping anyway");
    }

    /// Shutdown command, then SIGTERM, then SIGKILL, each after the grace period.
    fn stop_child(&mut self, i: usize) -> Option<ExitStatus> {
        let grace = self.slots[i].spec.stop_grace(&self.config.pipeline);
        let name = self.slots[i].spec.name.clone();
        self.send(&name, CommandKind::Shutdown);
        if let Some(s) = self.wait_exit(i, grace) {
            return self.finish_stop(i, s);
        }
        tracing::warn!(process = %name, grace_ms = grace.as_millis() as u64, "ignored Shutdown; sending SIGTERM");
        self.signal(i, libc::SIGTERM);
        if let Some(s) = self.wait_exit(i, grace) {
            return self.finish_stop(i, s);
        }
        tracing::warn!(process = %name, "ignored SIGTERM; sending SIGKILL");
        self.signal(i, libc::SIGKILL);
        let Phase::Running(run) = &mut self.slots[i].phase else {
            return None;
        };
        let status = run.child.wait().ok();
        self.slots[i].phase = Phase::Stopped;
        status
    }

    fn finish_stop(&mut self, i: usize, status: ExitStatus) -> Option<ExitStatus> {
        // The leader exited; anything it left in its group goes too.
        self.signal(i, libc::SIGKILL);
        self.slots[i].phase = Phase::Stopped;
        Some(status)
    }

    fn signal(&self, i: usize, sig: libc::c_int) {
        if let Some(run) = self.slots[i].run() {
            launch::signal_group(&run.child, sig);
        }
    }

    /// Polls child `i` for up to `timeout`, still reading the others' heartbeats so that
    /// waiting on one never makes another look hung.
    fn wait_exit(&mut self, i: usize, timeout: Duration) -> Option<ExitStatus> {
        let start = Instant::now();
        loop {
            let Phase::Running(run) = &mut self.slots[i].phase else {
                return None;
            };
            if let Ok(Some(status)) = run.child.try_wait() {
                return Some(status);
            }
            if start.elapsed() >= timeout {
                return None;
            }
            self.drain_heartbeats();
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// Idle and not moving: mode alone could still be decelerating.
fn at_rest(state: &RobotState) -> bool {
    let t = state.ee_twist;
    let linear = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
    let angular = (t[3] * t[3] + t[4] * t[4] + t[5] * t[5]).sqrt();
    state.mode == ControlMode::Idle && linear < 1e-3 && angular < 1e-2
}

impl Drop for Supervisor {
    /// Last resort on an early error return: no child may outlive us.
    fn drop(&mut self) {
        for slot in &mut self.slots {
            if let Phase::Running(run) = &mut slot.phase {
                launch::signal_group(&run.child, libc::SIGKILL);
                let _ = run.child.wait();
            }
        }
    }
}
