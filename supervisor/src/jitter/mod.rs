//! `supervisor bench jitter`: the control loop's period error and missed deadlines with
//! perception idle vs perception flat out, on the same machine.
//!
//! The real control_proc and camera_proc (at its configured 30 Hz) run as children in a
//! private namespace, configured by the given `dinobot.toml`. control_proc's heartbeat
//! timing is cumulative over its life, so each phase gets a fresh control_proc: cycles and
//! missed deadlines are the exact difference between its first Running heartbeat and one sent
//! after the phase (so its own start-up is not booked against the phase), and the
//! percentiles cover its whole run (start-up is well under 1% of the cycles). "Flat out" is the real
//! perception_proc taking the newest frame whenever it is free (its model is slower than the
//! camera, so it never waits); if it cannot start, the load is perception_proc's own forward-
//! pass benchmark, and the report says which load was used.
//!
//! With `--robot ros2` the two phases are the robot backends instead, perception idle in
//! both: control_proc driving the simulated arm in-process (`sim`), then driving an arm on
//! ROS 2 (`ros2`: [`crate::arm_peer`] on a thread of the bench, over DDS on loopback), each
//! from a copy of the config whose `[control] backend` says which.

use crate::config::{Config, ProcessSpec};
use crate::launch;
use evaluation::bench::{self as bench, BenchError, stats};
use serde::Serialize;
use shm_types::topics::Heartbeats;
use shm_types::{Bus, Embedding, Heartbeat, LoopTiming, ProcessState};
use std::collections::HashMap;
use std::process::Child;
use std::time::{Duration, Instant};

/// Floor of the p99s in `p99_ratio_floored`, us: 0.5 % of a 2 ms period, the size of one
/// interrupt or a few cache misses on the loop's core.
pub const RATIO_FLOOR_US: f64 = 10.0;

mod backends;

pub use backends::{BackendReport, backend_table, run_backends};

/// How often heartbeats are drained while waiting.
const POLL: Duration = Duration::from_millis(20);

/// The figures of one phase.
#[derive(Debug, Clone, Serialize)]
pub struct PhaseReport {
    /// "idle" or "loaded".
    pub phase: String,
    /// Seconds control ran in this phase after its first heartbeat.
    pub seconds: f64,
    /// Control cycles run in the phase.
    pub cycles: u64,
    /// Cycles in the phase that started more than a period late.
    pub missed_deadlines: u64,
    /// Deadlines control missed while starting, before its first Running heartbeat.
    pub missed_at_startup: u64,
    /// Median period error (wake-up lateness), us.
    pub p50_us: f64,
    /// 99th percentile period error, us.
    pub p99_us: f64,
    /// Largest period error, us.
    pub max_us: f64,
    /// Control's own heartbeat line (mode, real-time treatment, figures).
    pub control_detail: String,
    /// Camera frame rate at the end of the phase, Hz.
    pub camera_hz: f32,
    /// Perception's processing rate at the end of the phase, Hz (0 when idle).
    pub perception_hz: f32,
}

/// The whole benchmark, as printed and as written by `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct JitterReport {
    /// Control loop period, us.
    pub period_us: f64,
    /// 1-minute load average when the benchmark started.
    pub load_average: f64,
    /// What loaded the machine in the loaded phase.
    pub load: String,
    /// Perception idle (not running).
    pub idle: PhaseReport,
    /// Perception flat out.
    pub loaded: PhaseReport,
    /// Loaded p99 period error / idle p99 period error.
    pub p99_ratio: f64,
    /// The same ratio with both p99s raised to at least [`RATIO_FLOOR_US`]: with control's
    /// spin before each deadline both are often under a microsecond, and a ratio of two such
    /// figures is noise.
    pub p99_ratio_floored: f64,
    /// Missed deadlines in the loaded phase.
    pub missed_deadlines_loaded: u64,
    /// Missed deadlines in the idle phase.
    pub missed_deadlines_idle: u64,
}

/// Runs both phases and returns the report.
pub fn run(config_path: &std::path::Path, seconds: f64) -> Result<JitterReport, BenchError> {
    if !(0.5..=3600.0).contains(&seconds) {
        return Err(BenchError::Invalid(format!(
            "--seconds {seconds}: must be between 0.5 and 3600"
        )));
    }
    let config = Config::load(config_path).map_err(|e| BenchError::Invalid(e.to_string()))?;
    let load_average = evaluation::machine::load_average();
    let ns = format!("bench_jitter_{}", std::process::id());
    let result = {
        let mut bench = Bench::new(config, &ns)?;
        bench.both_phases(Duration::from_secs_f64(seconds), load_average)
    };
    shm_types::bus::remove_namespace_files(&ns);
    result
}

/// A started pipeline process, stopped (SIGTERM, then SIGKILL) when dropped.
struct Proc {
    name: String,
    child: Child,
    grace: Duration,
}

impl Proc {
    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn exited(&mut self) -> Option<String> {
        match self.child.try_wait() {
            Ok(Some(status)) => Some(status.to_string()),
            _ => None,
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.exited().is_some() {
            return;
        }
        launch::signal_group(&self.child, libc::SIGTERM);
        let start = Instant::now();
        while start.elapsed() < self.grace {
            if self.exited().is_some() {
                return;
            }
            std::thread::sleep(POLL);
        }
        tracing::warn!(
            "{} ignored SIGTERM for {:?}; killing it",
            self.name,
            self.grace
        );
        launch::signal_group(&self.child, libc::SIGKILL);
        let _ = self.child.wait();
    }
}

struct Bench {
    config: Config,
    namespace: String,
    heartbeats: iceoryx2::port::subscriber::Subscriber<shm_types::bus::Ipc, Heartbeat, ()>,
    latest: HashMap<String, Heartbeat>,
    /// Perception, the load, runs its model only for a subscriber to its embeddings.
    _embeddings: iceoryx2::port::subscriber::Subscriber<shm_types::bus::Ipc, Embedding, ()>,
    _bus: Bus,
}

impl Bench {
    fn new(config: Config, namespace: &str) -> Result<Self, BenchError> {
        let bus = Bus::with_namespace("bench_jitter", namespace, false)?;
        let heartbeats = bus.subscriber::<Heartbeats>()?;
        Ok(Self {
            config,
            namespace: namespace.to_string(),
            heartbeats,
            latest: HashMap::new(),
            _embeddings: bus.subscriber::<shm_types::topics::Embeddings>()?,
            _bus: bus,
        })
    }

    fn spec(&self, name: &str) -> Result<ProcessSpec, BenchError> {
        self.config
            .process(name)
            .map(|(_, spec)| spec.clone())
            .ok_or_else(|| {
                BenchError::Invalid(format!(
                    "{}: no [[process]] named `{name}`; the jitter bench runs `control`, \
                     `camera` and `perception` from it",
                    self.config.path.display()
                ))
            })
    }

    fn start(&self, spec: &ProcessSpec) -> Result<Proc, BenchError> {
        self.start_with(spec, &self.config)
    }

    /// Starts `spec` with `config` as its `{config}`.
    fn start_with(&self, spec: &ProcessSpec, config: &Config) -> Result<Proc, BenchError> {
        let child = launch::spawn(spec, config, &self.namespace)
            .map_err(|e| BenchError::Peer(e.to_string()))?;
        Ok(Proc {
            name: spec.name.clone(),
            child,
            grace: spec.stop_grace(&self.config.pipeline),
        })
    }

    /// Keeps the newest heartbeat of each process.
    fn drain(&mut self) -> Result<(), BenchError> {
        while let Some(sample) = self
            .heartbeats
            .receive()
            .map_err(bench::ipc_err("receiving heartbeats"))?
        {
            let hb = *sample.payload();
            self.latest.insert(hb.process.as_str().to_string(), hb);
        }
        Ok(())
    }

    /// The newest heartbeat of `proc`'s current run.
    fn beat_of(&self, proc: &Proc) -> Option<&Heartbeat> {
        self.latest
            .get(&proc.name)
            .filter(|hb| hb.pid == proc.pid())
    }

    /// Waits until `proc` reports Running and `ready` holds for its heartbeat.
    fn wait_until(
        &mut self,
        proc: &mut Proc,
        timeout: Duration,
        what: &str,
        ready: impl Fn(&Heartbeat) -> bool,
    ) -> Result<(), BenchError> {
        let start = Instant::now();
        loop {
            bench::check_interrupt()?;
            self.drain()?;
            if self
                .beat_of(proc)
                .is_some_and(|hb| hb.state == ProcessState::Running && ready(hb))
            {
                return Ok(());
            }
            if let Some(status) = proc.exited() {
                return Err(BenchError::Peer(format!(
                    "{} exited ({status}) before {what}; its error is above",
                    proc.name
                )));
            }
            if start.elapsed() > timeout {
                let last = self.beat_of(proc).map_or("no heartbeat".to_string(), |hb| {
                    hb.detail.as_str().to_string()
                });
                return Err(BenchError::Peer(format!(
                    "{} not {what} within {timeout:?} (last: {last})",
                    proc.name
                )));
            }
            std::thread::sleep(POLL);
        }
    }

    /// Heartbeat rate of `name`'s current run, Hz (0 if none seen).
    fn rate_of(&self, proc: Option<&Proc>) -> f32 {
        proc.and_then(|p| self.beat_of(p))
            .map_or(0.0, |hb| hb.rate_hz)
    }

    /// One phase: a fresh control_proc for `length`, figures from its last heartbeat;
    /// `control_config` (default: the bench's) is the config control is started with.
    fn phase(
        &mut self,
        name: &str,
        length: Duration,
        camera: &mut Proc,
        mut perception: Option<&mut Proc>,
        control_config: Option<&Config>,
    ) -> Result<PhaseReport, BenchError> {
        let spec = self.spec(node::names::CONTROL)?;
        let mut control = match control_config {
            Some(c) => self.start_with(&spec, c)?,
            None => self.start(&spec)?,
        };
        self.wait_until(&mut control, spec.startup_timeout(), "running", |_| true)?;
        let at_start = self.beat_of(&control).expect("waited for it").timing;
        let start = Instant::now();
        while start.elapsed() < length {
            bench::check_interrupt()?;
            std::thread::sleep(POLL);
            self.drain()?;
            for proc in [
                Some(&mut control),
                Some(&mut *camera),
                perception.as_deref_mut(),
            ]
            .into_iter()
            .flatten()
            {
                if let Some(status) = proc.exited() {
                    return Err(BenchError::Peer(format!(
                        "{} exited ({status}) during the {name} phase; its error is above",
                        proc.name
                    )));
                }
            }
        }
        // The heartbeat in hand may be up to 100 ms old: take one sent after the window.
        let seq = self.beat_of(&control).map_or(0, |hb| hb.trace.seq);
        self.wait_until(&mut control, spec.heartbeat_timeout(), "reporting", |hb| {
            hb.trace.seq > seq
        })?;
        let hb = *self.beat_of(&control).expect("waited for it");
        let report = phase_report(
            name,
            start.elapsed().as_secs_f64(),
            &at_start,
            &hb,
            self.rate_of(Some(&*camera)),
            self.rate_of(perception.as_deref()),
        );
        drop(control);
        Ok(report)
    }

    /// Starts the load: the real perception_proc, else its forward-pass benchmark.
    fn start_load(&mut self, camera: &Proc) -> Result<(Proc, String), BenchError> {
        let spec = self.spec(node::names::PERCEPTION)?;
        let mut perception = self.start(&spec)?;
        let flat_out = "processing frames";
        match self.wait_until(&mut perception, spec.startup_timeout(), flat_out, |hb| {
            hb.rate_hz > 0.0
        }) {
            Ok(()) => {
                let load = format!(
                    "perception_proc (real process, newest camera frame whenever free; \
                     camera at {:.0} Hz), {}",
                    self.rate_of(Some(camera)),
                    self.beat_of(&perception)
                        .map_or("", |hb| hb.detail.as_str())
                );
                Ok((perception, load))
            }
            Err(e) => {
                drop(perception);
                tracing::warn!("perception_proc is not usable ({e}); loading with its bench");
                // The supervisor binary itself runs the forward-pass bench.
                let mut bench = spec.clone();
                bench.exec = "supervisor".into();
                bench.args = [
                    "--config",
                    "{config}",
                    "bench",
                    "perception",
                    "--sizes",
                    "224",
                ]
                .iter()
                .map(|s| s.to_string())
                .chain(["--frames".into(), "1000000".into()])
                .collect();
                let load = format!(
                    "supervisor bench perception (forward pass in a loop; the real \
                     process failed: {e})"
                );
                Ok((self.start(&bench)?, load))
            }
        }
    }

    fn both_phases(
        &mut self,
        length: Duration,
        load_average: f64,
    ) -> Result<JitterReport, BenchError> {
        let camera_spec = self.spec(node::names::CAMERA)?;
        let mut camera = self.start(&camera_spec)?;
        self.wait_until(
            &mut camera,
            camera_spec.startup_timeout(),
            "sending frames",
            |hb| hb.rate_hz > 0.0,
        )?;
        let idle = self.phase("idle", length, &mut camera, None, None)?;
        let (mut perception, load) = self.start_load(&camera)?;
        let loaded = self.phase("loaded", length, &mut camera, Some(&mut perception), None)?;
        drop(perception);
        drop(camera);
        let period_us = control_period_us(&self.config);
        // A p99 of 0 (finer than the histogram) would make the ratio meaningless.
        let p99_ratio = stats::ratio(loaded.p99_us, idle.p99_us).ok_or_else(|| {
            BenchError::Invalid(format!(
                "p99 ratio of {} / {} us is not finite",
                loaded.p99_us, idle.p99_us
            ))
        })?;
        let p99_ratio_floored = floored_ratio(loaded.p99_us, idle.p99_us);
        Ok(JitterReport {
            period_us,
            load_average,
            load,
            p99_ratio,
            p99_ratio_floored,
            missed_deadlines_loaded: loaded.missed_deadlines,
            missed_deadlines_idle: idle.missed_deadlines,
            idle,
            loaded,
        })
    }
}

/// A phase's timing columns of a jitter table (the row's end is the caller's).
fn phase_columns(out: &mut String, p: &PhaseReport) {
    use std::fmt::Write;
    let _ = write!(
        out,
        "{:<8} {:>9.1} {:>9.1} {:>9.1} {:>9} {:>8} {:>8}",
        p.phase, p.p50_us, p.p99_us, p.max_us, p.cycles, p.missed_deadlines, p.missed_at_startup
    );
}

/// `loaded / idle` with both raised to at least [`RATIO_FLOOR_US`].
pub fn floored_ratio(loaded_us: f64, idle_us: f64) -> f64 {
    loaded_us.max(RATIO_FLOOR_US) / idle_us.max(RATIO_FLOOR_US)
}

/// Control's period from its own config, for the table (its heartbeats carry it too).
fn control_period_us(config: &Config) -> f64 {
    control_proc::config::load(&config.path)
        .map(|s| s.control.period_ns() as f64 / 1e3)
        .unwrap_or(0.0)
}

/// A phase's figures from control's first Running heartbeat (`start`) and its last one.
pub fn phase_report(
    phase: &str,
    seconds: f64,
    start: &LoopTiming,
    hb: &Heartbeat,
    camera_hz: f32,
    perception_hz: f32,
) -> PhaseReport {
    let t: &LoopTiming = &hb.timing;
    let us = |ns: u64| ns as f64 / 1e3;
    PhaseReport {
        phase: phase.to_string(),
        seconds,
        cycles: t.cycles.saturating_sub(start.cycles),
        missed_deadlines: t.missed_deadlines.saturating_sub(start.missed_deadlines),
        missed_at_startup: start.missed_deadlines,
        p50_us: us(t.jitter_p50_ns),
        p99_us: us(t.jitter_p99_ns),
        max_us: us(t.jitter_max_ns),
        control_detail: hb.detail.as_str().to_string(),
        camera_hz,
        perception_hz,
    }
}

/// The side-by-side table.
pub fn table(r: &JitterReport) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "control loop jitter: period {:.0} us, {:.0} s per phase, load average {:.2} at start",
        r.period_us, r.idle.seconds, r.load_average
    );
    let _ = writeln!(out, "load in the loaded phase: {}", r.load);
    let _ = writeln!(
        out,
        "{:<8} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8} {:>8}",
        "PHASE", "P50 us", "P99 us", "MAX us", "CYCLES", "MISSED", "START", "CAM Hz", "PERC Hz"
    );
    for p in [&r.idle, &r.loaded] {
        phase_columns(&mut out, p);
        let _ = writeln!(out, " {:>8.1} {:>8.1}", p.camera_hz, p.perception_hz);
    }
    let _ = writeln!(
        out,
        "period error = how late a cycle woke; MISSED = over one period late, during the \
         phase; START = missed while control started"
    );
    let _ = writeln!(out, "control reports: {}", r.loaded.control_detail);
    let _ = writeln!(
        out,
        "p99 ratio (loaded / idle): {:.2}x ({:.2}x with both p99s at least {RATIO_FLOOR_US} us); \
         missed deadlines loaded: {}, idle: {}",
        r.p99_ratio, r.p99_ratio_floored, r.missed_deadlines_loaded, r.missed_deadlines_idle
    );
    let met = r.p99_ratio <= 1.5 && r.missed_deadlines_loaded == 0;
    let _ = writeln!(
        out,
        "target: loaded p99 <= 1.5x idle and no missed deadlines: {}",
        if met { "met" } else { "MISSED" }
    );
    out
}

#[cfg(test)]
mod tests {
    use super::backends::BackendConfig;
    use super::*;

    #[test]
    fn phase_figures_come_from_the_heartbeat_in_microseconds() {
        let hb = Heartbeat {
            timing: LoopTiming {
                period_ns: 2_000_000,
                cycles: 30_000,
                missed_deadlines: 2,
                jitter_p50_ns: 12_000,
                jitter_p99_ns: 80_500,
                jitter_max_ns: 2_500_000,
            },
            detail: shm_types::FixedStr::new("Idle | fifo 50"),
            ..Heartbeat::default()
        };
        let start = LoopTiming {
            cycles: 40,
            missed_deadlines: 1,
            ..LoopTiming::default()
        };
        let p = phase_report("loaded", 60.0, &start, &hb, 30.0, 12.5);
        // Counts are the phase's own: what control booked while starting is apart.
        assert_eq!((p.cycles, p.missed_deadlines), (29_960, 1));
        assert_eq!(p.missed_at_startup, 1);
        assert_eq!((p.p50_us, p.p99_us, p.max_us), (12.0, 80.5, 2500.0));
        assert_eq!(p.control_detail, "Idle | fifo 50");
    }

    #[test]
    fn report_json_has_the_promised_keys_and_table_the_verdict() {
        let phase = |name: &str, p99: f64, missed| PhaseReport {
            phase: name.into(),
            seconds: 1.0,
            cycles: 500,
            missed_deadlines: missed,
            missed_at_startup: 0,
            p50_us: 10.0,
            p99_us: p99,
            max_us: 300.0,
            control_detail: String::new(),
            camera_hz: 30.0,
            perception_hz: 0.0,
        };
        let r = JitterReport {
            period_us: 2000.0,
            load_average: 1.0,
            load: "x".into(),
            idle: phase("idle", 40.0, 0),
            loaded: phase("loaded", 100.0, 3),
            p99_ratio: 2.5,
            p99_ratio_floored: 2.5,
            missed_deadlines_loaded: 3,
            missed_deadlines_idle: 0,
        };
        let v = serde_json::to_value(&r).unwrap();
        assert_eq!(v["p99_ratio"], 2.5);
        assert_eq!(v["p99_ratio_floored"], 2.5);
        assert_eq!(v["missed_deadlines_loaded"], 3);
        assert_eq!(v["loaded"]["p99_us"], 100.0);
        let text = table(&r);
        assert!(text.contains("2.50x") && text.contains("MISSED"), "{text}");
    }

    #[test]
    fn floored_ratio_ignores_sub_floor_noise_only() {
        // 0.4 vs 3.6 us (a spinning loop, idle and loaded) is no degradation...
        assert_eq!(floored_ratio(3.6, 0.4), 1.0);
        // ...but 45 us against 0.4 us is, measured from the floor.
        assert_eq!(floored_ratio(45.0, 0.4), 4.5);
        assert_eq!(floored_ratio(150.0, 100.0), 1.5);
    }

    #[test]
    fn a_backend_copy_of_the_config_sits_beside_it_and_goes_away() {
        let dir = tempfile::tempdir().unwrap();
        let original = dir.path().join("dinobot.toml");
        let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../dinobot.toml");
        let text = std::fs::read_to_string(&repo).unwrap().replace(
            "scenes/tabletop.toml",
            &repo
                .parent()
                .unwrap()
                .join("scenes/tabletop.toml")
                .display()
                .to_string(),
        );
        std::fs::write(&original, text).unwrap();
        let path = {
            let copy = BackendConfig::write(&original, "ros2").unwrap();
            assert_eq!(copy.path.parent(), original.parent());
            let settings = control_proc::config::load(&copy.path).unwrap();
            assert_eq!(settings.control.backend, "ros2");
            // Everything else as in the original.
            let before = control_proc::config::load(&original).unwrap();
            assert_eq!(settings.control.rate_hz, before.control.rate_hz);
            assert_eq!(
                copy.config.processes.len(),
                Config::load(&original).unwrap().processes.len()
            );
            copy.path.clone()
        };
        assert!(!path.exists(), "removed when dropped");
    }

    #[test]
    fn the_backend_table_holds_ros2_to_its_target() {
        let phase = |name: &str, p99: f64| PhaseReport {
            phase: name.into(),
            seconds: 10.0,
            cycles: 5000,
            missed_deadlines: 0,
            missed_at_startup: 0,
            p50_us: 0.0,
            p99_us: p99,
            max_us: 50.0,
            control_detail: String::new(),
            camera_hz: 30.0,
            perception_hz: 0.0,
        };
        let mut r = BackendReport {
            period_us: 2000.0,
            load_average: 1.0,
            sim: phase("sim", 2.0),
            ros2: phase("ros2", 11.0),
            p99_ratio: 5.5,
            p99_ratio_floored: floored_ratio(11.0, 2.0),
            twists_received: 4900,
        };
        assert!(backend_table(&r).contains(": met"), "{}", backend_table(&r));
        r.ros2.p99_us = 30.0;
        r.p99_ratio_floored = floored_ratio(30.0, 2.0);
        assert!(backend_table(&r).contains("MISSED"));
        let v = serde_json::to_value(&r).unwrap();
        assert_eq!(v["ros2"]["p99_us"], 30.0);
        assert_eq!(v["twists_received"], 4900);
    }

    #[test]
    fn bad_seconds_is_a_clear_error() {
        let e = run(std::path::Path::new("dinobot.toml"), 0.0).unwrap_err();
        assert!(e.to_string().contains("--seconds"), "{e}");
    }
}
