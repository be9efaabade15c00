//! `bench jitter --robot ros2`: the control loop on the sim and the ros2 backend, one after
//! the other in one run, against an arm peer over DDS on loopback.

use super::*;

/// `supervisor bench jitter --robot ros2`: the same loop on the two robot backends.
#[derive(Debug, Clone, Serialize)]
pub struct BackendReport {
    /// Control loop period, us.
    pub period_us: f64,
    /// 1-minute load average when the benchmark started.
    pub load_average: f64,
    /// The `sim` backend (the simulated arm in control's process).
    pub sim: PhaseReport,
    /// The `ros2` backend (an arm peer over DDS).
    pub ros2: PhaseReport,
    /// ros2 p99 period error / sim p99 period error.
    pub p99_ratio: f64,
    /// The same with both p99s raised to at least [`RATIO_FLOOR_US`].
    pub p99_ratio_floored: f64,
    /// Twists the arm peer received in the ros2 phase.
    pub twists_received: u64,
}

/// The ratio `--robot ros2` is held to.
pub const BACKEND_P99_TARGET: f64 = 1.2;

/// Runs control on the `sim` backend, then on `ros2` against an arm peer, perception
/// idle, the camera running; `seconds` each.
pub fn run_backends(
    config_path: &std::path::Path,
    seconds: f64,
) -> Result<BackendReport, BenchError> {
    if !(0.5..=3600.0).contains(&seconds) {
        return Err(BenchError::Invalid(format!(
            "--seconds {seconds}: must be between 0.5 and 3600"
        )));
    }
    let config = Config::load(config_path).map_err(|e| BenchError::Invalid(e.to_string()))?;
    let sim_config = BackendConfig::write(config_path, "sim")?;
    let ros2_config = BackendConfig::write(config_path, "ros2")?;
    let ros2_settings = control_proc::config::load(&ros2_config.path)
        .map_err(|e| BenchError::Invalid(e.to_string()))?;
    let load_average = evaluation::machine::load_average();
    let ns = format!("bench_jitter_robot_{}", std::process::id());
    let length = Duration::from_secs_f64(seconds);
    let result = (|| {
        let mut bench = Bench::new(config, &ns)?;
        let camera_spec = bench.spec(node::names::CAMERA)?;
        let mut camera = bench.start(&camera_spec)?;
        bench.wait_until(
            &mut camera,
            camera_spec.startup_timeout(),
            "sending frames",
            |hb| hb.rate_hz > 0.0,
        )?;
        let sim = bench.phase("sim", length, &mut camera, None, Some(&sim_config.config))?;
        let peer = crate::arm_peer::ArmPeer::start(
            &ros2_settings.control.ros2,
            &ros2_settings.wire,
            &ros2_settings.arm,
        )
        .map_err(|e| BenchError::Peer(format!("the bench's arm peer: {e}")))?;
        let ros2 = bench.phase("ros2", length, &mut camera, None, Some(&ros2_config.config))?;
        let twists_received = peer.twists_received();
        drop(peer);
        drop(camera);
        let p99_ratio = stats::ratio(ros2.p99_us, sim.p99_us).unwrap_or(f64::NAN);
        Ok(BackendReport {
            period_us: ros2_settings.control.period_ns() as f64 / 1e3,
            load_average,
            p99_ratio_floored: floored_ratio(ros2.p99_us, sim.p99_us),
            p99_ratio,
            twists_received,
            sim,
            ros2,
        })
    })();
    shm_types::bus::remove_namespace_files(&ns);
    result
}

/// A copy of the config beside it (relative paths stay valid) whose `[control] backend` is
/// set; removed when dropped.
pub(super) struct BackendConfig {
    pub(super) path: std::path::PathBuf,
    pub(super) config: Config,
}

impl BackendConfig {
    pub(super) fn write(original: &std::path::Path, backend: &str) -> Result<Self, BenchError> {
        let invalid = |e: String| BenchError::Invalid(format!("{}: {e}", original.display()));
        let text = std::fs::read_to_string(original).map_err(|e| invalid(e.to_string()))?;
        let mut doc: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| invalid(e.to_string()))?;
        let control = doc
            .entry("control")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        let Some(control) = control.as_table_mut() else {
            return Err(invalid("[control] is not a table".into()));
        };
        control.insert("backend".into(), toml::Value::String(backend.into()));
        let folder = original.parent().unwrap_or(std::path::Path::new("."));
        let path = folder.join(format!(".jitter-{backend}-{}.toml", std::process::id()));
        std::fs::write(
            &path,
            toml::to_string(&doc).map_err(|e| invalid(e.to_string()))?,
        )
        .map_err(|e| invalid(format!("writing {}: {e}", path.display())))?;
        let config = Config::load(&path).map_err(|e| invalid(e.to_string()));
        match config {
            Ok(config) => Ok(Self { path, config }),
            Err(e) => {
                let _ = std::fs::remove_file(&path);
                Err(e)
            }
        }
    }
}

impl Drop for BackendConfig {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The side-by-side table of `--robot ros2`.
pub fn backend_table(r: &BackendReport) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "control loop jitter by robot backend: period {:.0} us, {:.0} s per phase, \
         perception idle, camera running, load average {:.2} at start",
        r.period_us, r.sim.seconds, r.load_average
    );
    let _ = writeln!(
        out,
        "{:<8} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8}",
        "BACKEND", "P50 us", "P99 us", "MAX us", "CYCLES", "MISSED", "START"
    );
    for p in [&r.sim, &r.ros2] {
        phase_columns(&mut out, p);
        out.push('\n');
    }
    let _ = writeln!(
        out,
        "ros2: the arm peer (a thread of this bench, over DDS on loopback) received {} twists",
        r.twists_received
    );
    let _ = writeln!(out, "control reports (ros2): {}", r.ros2.control_detail);
    let _ = writeln!(
        out,
        "p99 ratio (ros2 / sim): {:.2}x ({:.2}x with both p99s at least {RATIO_FLOOR_US} us)",
        r.p99_ratio, r.p99_ratio_floored
    );
    let met = r.p99_ratio_floored <= BACKEND_P99_TARGET;
    let _ = writeln!(
        out,
        "target: ros2 p99 <= {BACKEND_P99_TARGET}x sim (floored): {}",
        if met { "met" } else { "MISSED" }
    );
    out
}
