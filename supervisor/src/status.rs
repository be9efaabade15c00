//! What `supervisor status` shows: one row per process, from the running supervisor or,
//! when none runs, straight from the heartbeats on the bus.

use serde::{Deserialize, Serialize};
use shm_types::topics::Heartbeats;
use shm_types::{Bus, Heartbeat, ProcessState};
use std::collections::BTreeMap;
use std::fmt::Write;
use std::time::{Duration, Instant};

/// One process as the supervisor sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessStatus {
    /// Configured name.
    pub name: String,
    /// OS pid of the current run.
    pub pid: Option<u32>,
    /// Supervisor's state: waiting (for dependencies), starting (no heartbeat yet), up,
    /// backoff (restart pending), exited (policy leaves it down), gave-up, stopped; "seen"
    /// when read from heartbeats without a supervisor.
    pub state: String,
    /// The state the process itself last reported (starting, running, degraded, stopping).
    pub reported: Option<String>,
    /// Seconds since the current run was spawned.
    pub uptime_s: Option<f64>,
    /// Restarts since the supervisor started.
    pub restarts: u32,
    /// Milliseconds since its last heartbeat.
    pub heartbeat_age_ms: Option<u64>,
    /// Its main output rate, Hz, as it reports.
    pub rate_hz: Option<f32>,
    /// Its detail line, or why it is not running.
    pub detail: String,
}

/// The whole pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusReport {
    /// Bus namespace.
    pub namespace: String,
    /// Where the rows came from: "supervisor" or "heartbeats" (no supervisor answered).
    pub source: String,
    /// Supervisor pid, when one answered.
    pub supervisor_pid: Option<u32>,
    /// Supervisor uptime, seconds.
    pub supervisor_uptime_s: Option<f64>,
    /// One row per process, in start order.
    pub processes: Vec<ProcessStatus>,
}

/// Name of a reported life-cycle state.
pub fn state_name(s: ProcessState) -> &'static str {
    match s {
        ProcessState::Starting => "starting",
        ProcessState::Running => "running",
        ProcessState::Degraded => "degraded",
        ProcessState::Stopping => "stopping",
    }
}

impl StatusReport {
    /// A fixed-width table for people.
    pub fn to_table(&self) -> String {
        let mut out = String::new();
        let who = match (self.supervisor_pid, self.supervisor_uptime_s) {
            (Some(pid), Some(up)) => format!("supervisor pid {pid}, up {}", fmt_secs(up)),
            _ => "no supervisor answered; read from heartbeats".into(),
        };
        let _ = writeln!(out, "namespace {}: {who}", self.namespace);
        if self.processes.is_empty() && self.supervisor_pid.is_none() {
            let _ = writeln!(
                out,
                "no process heartbeats either: nothing runs in this namespace (start the \
                 pipeline with `supervisor run`; DINOBOT_NAMESPACE or --namespace picks another)"
            );
            return out;
        }
        let _ = writeln!(
            out,
            "{:<12} {:>8} {:<9} {:<9} {:>8} {:>4} {:>8} {:>8}  DETAIL",
            "NAME", "PID", "STATE", "REPORTED", "UPTIME", "RST", "HB AGE", "RATE"
        );
        for p in &self.processes {
            let _ = writeln!(
                out,
                "{:<12} {:>8} {:<9} {:<9} {:>8} {:>4} {:>8} {:>8}  {}",
                p.name,
                p.pid.map_or("-".into(), |v| v.to_string()),
                p.state,
                p.reported.as_deref().unwrap_or("-"),
                p.uptime_s.map_or("-".into(), fmt_secs),
                p.restarts,
                p.heartbeat_age_ms
                    .map_or("-".into(), |ms| format!("{ms}ms")),
                p.rate_hz.map_or("-".into(), |r| format!("{r:.1}Hz")),
                p.detail
            );
        }
        out
    }
}

fn fmt_secs(s: f64) -> String {
    if s < 60.0 {
        format!("{s:.1}s")
    } else if s < 3600.0 {
        format!("{}m{:02}s", (s / 60.0) as u64, (s % 60.0) as u64)
    } else {
        format!(
            "{}h{:02}m",
            (s / 3600.0) as u64,
            ((s % 3600.0) / 60.0) as u64
        )
    }
}

/// Listens to the heartbeats of `namespace` for `listen` and reports every process heard.
///
/// Heartbeats keep no history, so this needs a listen time of a few beat periods.
pub fn from_heartbeats(namespace: &str, listen: Duration) -> anyhow::Result<StatusReport> {
    let bus = Bus::with_namespace("supervisor-status", namespace, false)?;
    let sub = bus.subscriber::<Heartbeats>()?;
    let mut last: BTreeMap<String, (Heartbeat, Instant)> = BTreeMap::new();
    let start = Instant::now();
    while start.elapsed() < listen {
        while let Some(sample) = sub
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving heartbeats: {e:?}"))?
        {
            let hb = *sample.payload();
            last.insert(hb.process.as_str().to_string(), (hb, Instant::now()));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    // Our node was the only one if nobody beat: then leave no namespace file behind.
    drop(sub);
    drop(bus);
    shm_types::bus::remove_namespace_files(namespace);
    let processes = last
        .into_iter()
        .map(|(name, (hb, at))| ProcessStatus {
            name,
            pid: Some(hb.pid),
            state: "seen".into(),
            reported: Some(state_name(hb.state).into()),
            uptime_s: None,
            restarts: 0,
            heartbeat_age_ms: Some(at.elapsed().as_millis() as u64),
            rate_hz: Some(hb.rate_hz),
            detail: hb.detail.as_str().to_string(),
        })
        .collect();
    Ok(StatusReport {
        namespace: namespace.to_string(),
        source: "heartbeats".into(),
        supervisor_pid: None,
        supervisor_uptime_s: None,
        processes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_shows_every_column() {
        let r = StatusReport {
            namespace: "ns".into(),
            source: "supervisor".into(),
            supervisor_pid: Some(42),
            supervisor_uptime_s: Some(75.0),
            processes: vec![ProcessStatus {
                name: "camera".into(),
                pid: Some(1234),
                state: "up".into(),
                reported: Some("running".into()),
                uptime_s: Some(3.25),
                restarts: 2,
                heartbeat_age_ms: Some(80),
                rate_hz: Some(30.04),
                detail: "rendering".into(),
            }],
        };
        let t = r.to_table();
        for want in [
            "pid 42", "1m15s", "camera", "1234", "running", "3.2s", "80ms", "30.0Hz",
        ] {
            assert!(t.contains(want), "missing {want} in\n{t}");
        }
        let back: StatusReport = serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
        assert_eq!(back, r);
    }

    #[test]
    fn an_empty_namespace_says_nothing_runs_there() {
        let r = StatusReport {
            namespace: "ns".into(),
            source: "heartbeats".into(),
            supervisor_pid: None,
            supervisor_uptime_s: None,
            processes: vec![],
        };
        let t = r.to_table();
        assert!(t.contains("nothing runs in this namespace"), "{t}");
        assert!(!t.contains("HB AGE"), "an empty table:\n{t}");
    }
}
