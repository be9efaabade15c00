//! `supervisor profile`: runs the pipeline with a workload that keeps every stage busy,
//! records the trace stamps every payload carries with a passive recorder (its own thread and
//! node, off every process's hot path), and writes a latency report: a terminal summary,
//! `summary.txt`, `report.json` and PNG plots.
//!
//! The control loop's timing is read from its heartbeats for a few seconds before the
//! recorder subscribes to the data topics and while it is subscribed, so the report shows
//! side by side what attaching the recorder cost the loop.

pub mod font;
pub mod plots;
pub mod recorder;
pub mod report;
pub mod workload;

use anyhow::{Context, Result, bail};
use dinobot::client::PipelineClient;
use dinobot::memory::DemoStore;
use dinobot::pipeline::{Launch, Running};
use report::Analysis;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use workload::{WorkloadOptions, WorkloadSummary};

/// Settings of one profile.
#[derive(Debug, Clone)]
pub struct ProfileOptions {
    /// How long the recorder stays attached.
    pub duration: Duration,
    /// Heartbeat-only baseline before it attaches.
    pub baseline: Duration,
    /// Output folder.
    pub out: PathBuf,
    /// Demo store folder.
    pub store: PathBuf,
    /// The workload's settings.
    pub workload: WorkloadOptions,
}

/// `report.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Format version of this file.
    pub format_version: u32,
    /// Bus namespace the profiled pipeline ran in.
    pub namespace: String,
    /// The config it ran on.
    pub config: PathBuf,
    /// What the pipeline did meanwhile.
    pub workload: WorkloadSummary,
    /// Why the workload stopped early, if it did.
    pub workload_error: Option<String>,
    /// Ended early by Ctrl-C / SIGTERM.
    pub interrupted: bool,
    /// The figures.
    #[serde(flatten)]
    pub analysis: Analysis,
    /// Files of the namespace still in /dev/shm after the pipeline stopped (should be none).
    pub shm_files_left: Vec<String>,
    /// Files written.
    pub outputs: Vec<PathBuf>,
}

/// Runs the profile on the pipeline `launch` starts (config at `config_path`, bus
/// `namespace`) and writes its outputs; returns the report.
pub fn run(
    config_path: &Path,
    namespace: String,
    launch: Launch,
    opts: &ProfileOptions,
) -> Result<Report> {
    check(opts)?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating the output folder {}", opts.out.display()))?;
    let scene_path = dinobot::showcase::scene_path(config_path)
        .context("the profile's workload runs on the simulator")?;
    let scene = sim::Scene::load(&scene_path)?;
    let object = scene
        .objects
        .first()
        .with_context(|| format!("{}: the scene has no object", scene_path.display()))?
        .clone();
    let store = DemoStore::open(&opts.store)?;

    let interrupted = Arc::new(AtomicBool::new(false));
    let pipeline_stop = Arc::new(AtomicBool::new(false));
    let (i, p) = (interrupted.clone(), pipeline_stop.clone());
    // First Ctrl-C: end the profile and still report. Second: stop the pipeline at once.
    ctrlc::set_handler(move || {
        if i.swap(true, Ordering::SeqCst) {
            p.store(true, Ordering::SeqCst);
        }
    })
    .context("installing the Ctrl-C / SIGTERM handler")?;
    let pipeline = Running::start(launch, pipeline_stop);
    let session = profile_session(&namespace, &store, &object, opts, &interrupted, &pipeline);
    let stopped = pipeline.stop()?;
    shm_types::bus::remove_namespace_files(&namespace);
    let shm_files_left = shm_files(&namespace);
    let (recording, intervals, workload, workload_error) = session?;
    let mut report = Report {
        format_version: 1,
        namespace,
        config: config_path.to_path_buf(),
        workload,
        workload_error,
        interrupted: interrupted.load(Ordering::SeqCst),
        analysis: report::analyse(&recording, &intervals),
        shm_files_left,
        outputs: Vec::new(),
    };
    if stopped.failed {
        // What was recorded up to the failure is still worth reading.
        report
            .workload_error
            .get_or_insert_with(|| stopped.reason.clone());
        write_outputs(&mut report, &opts.out)?;
        bail!("the pipeline stopped: {}", stopped.reason);
    }
    write_outputs(&mut report, &opts.out)?;
    Ok(report)
}

fn check(opts: &ProfileOptions) -> Result<()> {
    let d = opts.duration.as_secs_f64();
    if !(1.0..=3600.0).contains(&d) {
        bail!("--duration {d}: must be between 1 and 3600 seconds");
    }
    if opts.baseline > Duration::from_secs(600) {
        bail!("--baseline {:?}: at most 600 seconds", opts.baseline);
    }
    let w = &opts.workload;
    // The displacement ranges are sampled as -x..=x: a negative or NaN x is no range.
    if !(w.max_shift_m.is_finite() && (0.0..=0.5).contains(&w.max_shift_m)) {
        bail!(
            "--max-shift-cm {}: must be between 0 and 50",
            w.max_shift_m * 100.0
        );
    }
    if !(w.max_yaw_deg.is_finite() && (0.0..=180.0).contains(&w.max_yaw_deg)) {
        bail!("--max-yaw-deg {}: must be between 0 and 180", w.max_yaw_deg);
    }
    if !(opts.workload.dof == 4 || opts.workload.dof == 6) {
        bail!("--dof {}: must be 4 or 6", opts.workload.dof);
    }
    Ok(())
}

type Session = (
    recorder::Recording,
    Vec<(u64, u64)>,
    WorkloadSummary,
    Option<String>,
);

/// Pipeline up, demo ready, recorder running beside the servo loop; the recorder's data
/// survives a workload error (the error goes into the report).
fn profile_session(
    namespace: &str,
    store: &DemoStore,
    object: &sim::scene::SceneObject,
    opts: &ProfileOptions,
    interrupted: &Arc<AtomicBool>,
    pipeline: &Running,
) -> Result<Session> {
    let t0 = Instant::now();
    let say = |msg: &str| println!("[{:6.1} s] {msg}", t0.elapsed().as_secs_f64());
    let mut client = PipelineClient::connect(namespace, "profile-workload")?;
    say(&format!(
        "profile: starting the pipeline in namespace `{namespace}` (first run prepares the model)"
    ));
    pipeline.wait_until_up(&mut client, interrupted)?;
    say("profile: pipeline up");
    let prepared = workload::prepare(&mut client, store, &opts.workload.task, object, &say)?;
    if interrupted.load(Ordering::SeqCst) {
        bail!("interrupted before profiling began; nothing to report");
    }
    let rec_stop = Arc::new(AtomicBool::new(false));
    let (ns, flag, baseline) = (namespace.to_string(), rec_stop.clone(), opts.baseline);
    let recorder = std::thread::spawn(move || recorder::record(&ns, baseline, &flag));
    say(&format!(
        "profile: control timing from heartbeats only for {:.1} s, then the recorder attaches for {:.1} s",
        opts.baseline.as_secs_f64(),
        opts.duration.as_secs_f64()
    ));
    let deadline = Instant::now() + opts.baseline + opts.duration;
    let stop = || {
        Instant::now() >= deadline
            || interrupted.load(Ordering::SeqCst)
            || pipeline.is_finished()
            || recorder.is_finished()
    };
    let mut intervals = workload::StateIntervals::default();
    let worked = workload::servo_loop(
        &mut client,
        &prepared,
        &opts.workload,
        &mut intervals,
        &stop,
    );
    rec_stop.store(true, Ordering::SeqCst);
    let recording = recorder
        .join()
        .map_err(|_| anyhow::anyhow!("recorder thread panicked"))?
        .context("the recorder could not attach")?;
    if interrupted.load(Ordering::SeqCst) {
        say("profile: interrupted; writing the report of what was recorded");
    }
    let (summary, worked) = worked;
    let error = worked.err().map(|e| format!("{e:#}"));
    Ok((recording, intervals.samples, summary, error))
}

/// The namespace's files in /dev/shm.
fn shm_files(namespace: &str) -> Vec<String> {
    let prefix = shm_types::bus::shm_prefix(namespace);
    std::fs::read_dir("/dev/shm")
        .map(|dir| {
            dir.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// Writes the plots, `report.json` and `summary.txt`, and prints the summary.
fn write_outputs(report: &mut Report, dir: &Path) -> Result<()> {
    let summary_path = dir.join("summary.txt");
    let json_path = dir.join("report.json");
    report.outputs = vec![summary_path.clone(), json_path.clone()];
    // A plot that cannot be drawn (no font) must not cost the figures: they are still written.
    let plot_error = match plots::write_all(&report.analysis, dir) {
        Ok(paths) => {
            report.outputs.extend(paths);
            None
        }
        Err(e) => Some(e),
    };
    let text = summary(report);
    std::fs::write(&summary_path, &text)
        .with_context(|| format!("writing {}", summary_path.display()))?;
    let json = serde_json::to_string_pretty(report)?;
    std::fs::write(&json_path, json + "\n")
        .with_context(|| format!("writing {}", json_path.display()))?;
    print!("{text}");
    if let Some(e) = plot_error {
        return Err(anyhow::Error::new(e).context("the figures were written, the plots were not"));
    }
    Ok(())
}

fn opt_ms(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

/// The readable summary (terminal and `summary.txt`).
pub fn summary(r: &Report) -> String {
    let a = &r.analysis;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "DINOBot-rs latency profile: recorder attached {:.1} s, after a {:.1} s heartbeat-only baseline; namespace `{}`{}",
        a.attached_s,
        a.baseline_s,
        r.namespace,
        if r.interrupted {
            " (ended early by Ctrl-C)"
        } else {
            ""
        }
    );
    let _ = writeln!(s, "workload: {}", r.workload.description);
    if let Some(e) = &r.workload_error {
        let _ = writeln!(s, "workload stopped early: {e}");
    }
    let _ = writeln!(
        s,
        "\n{:<44} {:>6} {:>8} {:>8} {:>8} {:>8}   (ms)",
        "stage", "count", "p50", "p90", "p99", "max"
    );
    for st in a.stages.iter().filter(|s| s.shown()) {
        let _ = write!(
            s,
            "{:<44} {:>6} {:>8} {:>8} {:>8} {:>8}",
            st.label,
            st.count,
            opt_ms(st.p50_ms),
            opt_ms(st.p90_ms),
            opt_ms(st.p99_ms),
            opt_ms(st.max_ms)
        );
        if st.count == 0 && st.source == report::Source::Applied {
            s += "   not stamped";
        }
        if st.out_of_order > 0 {
            let _ = write!(s, "   {} out of order!", st.out_of_order);
        }
        s += "\n";
    }
    if !a.control_stamped {
        let _ = writeln!(
            s,
            "control stages: not stamped (RobotState.applied was all zero in {} robot states: \
             control_proc does not fill it, or never servoed)",
            a.robot_states
        );
    } else {
        let _ = writeln!(s, "estimates control servoed on: {}", a.applied_estimates);
    }
    let f = &a.frames;
    let _ = writeln!(
        s,
        "\nframes: camera published {} (seq {}..{}, {}), perception processed {} and skipped {} ({:.0}%: it takes only the newest frame); the recorder read {}",
        f.camera_frames,
        f.camera_seq_range[0],
        f.camera_seq_range[1],
        f.camera_hz.map_or("-".into(), |h| format!("{h:.1} Hz")),
        f.perception_processed,
        f.perception_skipped,
        f.skipped_fraction * 100.0,
        f.recorder_frames
    );
    let p = &a.perception;
    let _ = writeln!(
        s,
        "perception: {} from the estimates' stamps ({} in its heartbeats); {} estimates ({} valid), {} embeddings; provider {}",
        p.rate_hz.map_or("-".into(), |h| format!("{h:.1} Hz")),
        p.heartbeat_rate_hz
            .map_or("-".into(), |h| format!("{h:.1} Hz")),
        p.estimates,
        p.valid_estimates,
        p.embeddings,
        p.provider.as_deref().unwrap_or("-")
    );
    control_summary(&mut s, a);
    if r.shm_files_left.is_empty() {
        let _ = writeln!(
            s,
            "shared memory: nothing left in /dev/shm for `{}`",
            r.namespace
        );
    } else {
        let _ = writeln!(s, "shared memory LEFT BEHIND: {:?}", r.shm_files_left);
    }
    let outputs: Vec<String> = r.outputs.iter().map(|p| p.display().to_string()).collect();
    let _ = writeln!(s, "outputs: {}", outputs.join(", "));
    s
}

/// Formats one figure of a control window.
type Cell = dyn Fn(&report::WindowTiming) -> String;
/// Formats one windowed figure from robot states.
type StateCell = dyn Fn(&report::StatePeriods) -> String;

fn control_summary(s: &mut String, a: &Analysis) {
    let Some(c) = &a.control else {
        let _ = writeln!(s, "control loop: no heartbeat with timing seen");
        return;
    };
    let _ = writeln!(
        s,
        "\ncontrol loop (period {:.0} us), from its heartbeats; percentiles are control_proc's own, since it started:",
        c.period_us
    );
    let _ = writeln!(
        s,
        "{:<28} {:>22} {:>22}",
        "", "recorder off (baseline)", "recorder attached"
    );
    let cell = |w: &Option<report::WindowTiming>, f: &Cell| w.as_ref().map_or("-".to_string(), f);
    let rows: [(&str, &Cell); 6] = [
        ("window, s", &|w| format!("{:.1}", w.seconds)),
        ("cycles (rate)", &|w| {
            format!("{} ({:.1} Hz)", w.cycles, w.rate_hz)
        }),
        ("missed deadlines", &|w| w.missed_deadlines.to_string()),
        ("period error p50, us", &|w| {
            format!("{:.1}", w.cumulative_p50_us)
        }),
        ("period error p99, us", &|w| {
            format!("{:.1}", w.cumulative_p99_us)
        }),
        ("period error max, us", &|w| {
            format!(
                "{:.0}{}",
                w.cumulative_max_us,
                if w.max_grew { " (new)" } else { "" }
            )
        }),
    ];
    for (name, f) in rows {
        let _ = writeln!(
            s,
            "{:<28} {:>22} {:>22}",
            name,
            cell(&c.baseline, f),
            cell(&c.attached, f)
        );
    }
    let states: [(&str, &StateCell); 3] = [
        ("states: period error p50, us", &|p| {
            format!("{:.1}", p.error_p50_us)
        }),
        ("states: period error p99, us", &|p| {
            format!("{:.1}", p.error_p99_us)
        }),
        ("states: max (>2 periods)", &|p| {
            format!("{:.0} ({})", p.error_max_us, p.over_two_periods)
        }),
    ];
    for (name, f) in states {
        let cell = |w: &Option<report::StatePeriods>| w.as_ref().map_or("-".to_string(), f);
        let _ = writeln!(
            s,
            "{:<28} {:>22} {:>22}",
            name,
            cell(&c.baseline_states),
            cell(&c.attached_states)
        );
    }
    let _ = writeln!(
        s,
        "(\"states\": intervals between consecutive robot states the workload follows in both \
         windows, so these are per window; the heartbeat percentiles above are cumulative)"
    );
    let _ = writeln!(
        s,
        "missed deadlines since control started: {} at the first heartbeat seen, {} at the last",
        c.missed_at_start, c.missed_at_end
    );
    let _ = writeln!(s, "control's last heartbeat: {}", c.detail);
}
