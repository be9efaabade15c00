//! The loop-jitter benchmark: runs the real control loop (sim arm, shared memory, heartbeats)
//! in a private namespace for a while, the arm shuttling between two poses, and reports the
//! period error percentiles, missed deadlines and the work time of a cycle.

use crate::config::Settings;
use crate::controller::Controller;
use crate::events::EventSink;
use crate::process::{ControlLoop, Ports};
use crate::realtime;
use hdrhistogram::Histogram;
use motion::geometry::pose_from_xyz_rpy_deg;
use serde::Serialize;
use shm_types::{Bus, JobState, monotonic_ns};
use sim::SimArm;

/// What the benchmark measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Loop rate asked for, Hz.
    pub rate_hz: f64,
    /// Seconds run.
    pub seconds: f64,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles that started more than a period late.
    pub missed_deadlines: u64,
    /// Period error (actual - ideal start) median, microseconds.
    pub period_error_p50_us: f64,
    /// 99th percentile, microseconds.
    pub period_error_p99_us: f64,
    /// 99.9th percentile, microseconds.
    pub period_error_p999_us: f64,
    /// Largest, microseconds.
    pub period_error_max_us: f64,
    /// Cycle work time median, microseconds.
    pub work_p50_us: f64,
    /// Cycle work time 99th percentile, microseconds.
    pub work_p99_us: f64,
    /// Cycle work time max, microseconds.
    pub work_max_us: f64,
    /// Go-to-pose moves completed during the run.
    pub moves_done: u64,
    /// What real-time treatment the thread got.
    pub realtime: String,
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "control loop bench: {:.0} Hz for {:.1} s ({})",
            self.rate_hz, self.seconds, self.realtime
        )?;
        writeln!(f, "  cycles            {}", self.cycles)?;
        writeln!(f, "  missed deadlines  {}", self.missed_deadlines)?;
        writeln!(
            f,
            "  period error us   p50 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1}",
            self.period_error_p50_us,
            self.period_error_p99_us,
            self.period_error_p999_us,
            self.period_error_max_us
        )?;
        writeln!(
            f,
            "  cycle work us     p50 {:.1}  p99 {:.1}  max {:.1}",
            self.work_p50_us, self.work_p99_us, self.work_max_us
        )?;
        write!(f, "  go-to-pose moves  {}", self.moves_done)
    }
}

/// Runs the benchmark for `seconds` with the given settings; the loop thread gets the
/// real-time treatment the `[control]` table asks for.
pub fn run(settings: &Settings, seconds: f64) -> anyhow::Result<BenchReport> {
    let cfg = &settings.control;
    let namespace = format!(
        "{}_bench{}",
        shm_types::bus::namespace_from_env(),
        std::process::id()
    );
    let report = {
        crate::stop_signal::install()?;
        let bus = Bus::with_namespace("control_bench", &namespace, false)?;
        let ports = Ports::open(&bus)?;
        let arm = settings.sim_arm();
        let limits = crate::robot::Robot::limits(&arm);
        let ee_from_camera = settings.ee_from_camera;
        let controller = Controller::new(cfg, limits, ee_from_camera, EventSink::to_log().0)?;
        let rt = realtime::apply(cfg.sched_fifo_priority, cfg.lock_memory, cfg.cpu);
        tracing::info!("bench loop thread: {rt}");
        let mut control = ControlLoop::new(
            "control_bench",
            ports,
            arm,
            controller,
            cfg.period_ns(),
            cfg.heartbeat_hz,
            rt.tag(),
        );
        control.spin_before_deadline(cfg.spin_us * 1_000);
        let treatment = format!("{rt}, spin {} us", cfg.spin_us);
        measure(&mut control, settings, seconds, treatment)?
    };
    shm_types::bus::remove_namespace_files(&namespace);
    Ok(report)
}

fn measure(
    control: &mut ControlLoop<SimArm>,
    settings: &Settings,
    seconds: f64,
    realtime: String,
) -> anyhow::Result<BenchReport> {
    let cfg = &settings.control;
    let start = settings.arm.start_pose;
    let home = start.isometry();
    let [x, y, z] = start.xyz;
    let away = pose_from_xyz_rpy_deg(
        [x + 0.08, y - 0.05, z - 0.04],
        [start.rpy_deg[0], start.rpy_deg[1], start.rpy_deg[2] + 20.0],
    );
    let mut work = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3)?;
    control.restart_schedule();
    crate::block_pool::serve_this_thread(true);
    let end_ns = monotonic_ns() + (seconds * 1e9) as u64;
    let (mut moves, mut leg, mut job_id) = (0u64, 0usize, 0u64);
    let mut first = true;
    loop {
        let tick = control.wait();
        if tick.actual_ns >= end_ns {
            break;
        }
        let state = control.controller().job().state;
        if first || state != JobState::Running {
            if !first && state == JobState::Done {
                moves += 1;
            }
            first = false;
            job_id += 1;
            leg ^= 1;
            let target = if leg == 1 { away } else { home };
            control.controller().go_to(target, job_id, tick.actual_ns);
        }
        control.cycle(tick);
        work.saturating_record(monotonic_ns().saturating_sub(tick.actual_ns));
    }
    crate::block_pool::serve_this_thread(false);
    let t = control.stats().snapshot();
    let us = |ns: u64| ns as f64 / 1e3;
    Ok(BenchReport {
        rate_hz: cfg.rate_hz,
        seconds,
        cycles: t.cycles,
        missed_deadlines: t.missed_deadlines,
        period_error_p50_us: us(t.jitter_p50_ns),
        period_error_p99_us: us(t.jitter_p99_ns),
        period_error_p999_us: us(control.stats().quantile(0.999)),
        period_error_max_us: us(t.jitter_max_ns),
        work_p50_us: us(work.value_at_quantile(0.5)),
        work_p99_us: us(work.value_at_quantile(0.99)),
        work_max_us: us(work.max()),
        moves_done: moves,
        realtime,
    })
}
