//! The process graph in `dinobot.toml`: `[pipeline]` and `[[process]]`, the tables this
//! crate owns. Other top-level tables (`[camera]`, `[control]`, `[sim]`, ...) belong to the
//! processes themselves and are left alone, but the supervisor's own tables reject unknown
//! keys, naming them, so a typo in a restart policy never passes silently.

use crate::graph::{self, Dependent, GraphError};
use serde::Deserialize;
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Longest process name: heartbeats and commands carry it in a `FixedStr<32>`.
pub const MAX_NAME_LEN: usize = 32;

/// Top-level tables every process may read besides its own.
const SHARED_TABLES: &[&str] = &["pipeline", "process", "memory", "sim", "ros2"];

/// Why a config file was rejected: every process's one config error (the process graph's
/// rules come as [`ConfigError::Rule`]).
pub use node::config::ConfigError;

/// When a process that exited is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never: an exit is final.
    Never,
    /// Only after a non-zero exit, a signal, or a hang.
    OnFailure,
    /// After any exit, clean or not.
    Always,
}

/// `[pipeline]`: settings of the whole graph.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineTable {
    /// Namespace of every iceoryx2 service (`DINOBOT_NAMESPACE` wins over it).
    #[serde(default = "default_namespace")]
    pub namespace: String,
    /// Process that drives the arm: halted first on stop.
    #[serde(default = "default_halt_target")]
    pub halt_target: String,
    /// How long to wait for the arm to report Idle after Halt, ms.
    #[serde(default = "default_halt_timeout_ms")]
    pub halt_timeout_ms: u64,
    /// How long a child may take to exit after the Shutdown command before SIGTERM, and
    /// again after SIGTERM before SIGKILL, ms.
    #[serde(default = "default_stop_grace_ms")]
    pub stop_grace_ms: u64,
}

impl Default for PipelineTable {
    fn default() -> Self {
        Self {
            namespace: default_namespace(),
            halt_target: default_halt_target(),
            halt_timeout_ms: default_halt_timeout_ms(),
            stop_grace_ms: default_stop_grace_ms(),
        }
    }
}

/// One `[[process]]` entry.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSpec {
    /// Name: the iceoryx2 node name, the heartbeat `process` field and the command target.
    pub name: String,
    /// Executable: a bare name is looked up next to the supervisor, then on PATH.
    pub exec: String,
    /// Arguments; `{config}` and `{name}` are replaced by the config path and the name.
    #[serde(default = "default_args")]
    pub args: Vec<String>,
    /// Extra environment variables.
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// Processes that must be up (heartbeating) before this one starts.
    #[serde(default)]
    pub depends_on: Vec<String>,
    /// When to restart it after it exits or hangs.
    #[serde(default = "default_restart")]
    pub restart: RestartPolicy,
    /// Restarts allowed within `restart_window_ms` before the supervisor gives up.
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
    /// Window over which restarts are counted, ms.
    #[serde(default = "default_restart_window_ms")]
    pub restart_window_ms: u64,
    /// First restart delay, ms; doubles with each restart in the window.
    #[serde(default = "default_backoff_ms")]
    pub backoff_ms: u64,
    /// Largest restart delay, ms.
    #[serde(default = "default_backoff_max_ms")]
    pub backoff_max_ms: u64,
    /// Silence after which a running process counts as hung and is killed, ms.
    #[serde(default = "default_heartbeat_timeout_ms")]
    pub heartbeat_timeout_ms: u64,
    /// Time from spawn to the first heartbeat before the start counts as failed, ms
    /// (generous for processes that load a model); also the start-up grace of a process
    /// whose heartbeats say `Starting` (see `policy::hang`), which is not up until they
    /// say something else.
    #[serde(default = "default_startup_timeout_ms")]
    pub startup_timeout_ms: u64,
    /// Whether giving up on this process stops the whole pipeline (e.g. control).
    #[serde(default)]
    pub critical: bool,
    /// Overrides `pipeline.stop_grace_ms` for this process (e.g. control, which brings
    /// the arm to rest before it exits).
    #[serde(default)]
    pub stop_grace_ms: Option<u64>,
}

impl Dependent for ProcessSpec {
    fn name(&self) -> &str {
        &self.name
    }
    fn depends_on(&self) -> &[String] {
        &self.depends_on
    }
}

impl ProcessSpec {
    /// Silence allowed while running.
    pub fn heartbeat_timeout(&self) -> Duration {
        Duration::from_millis(self.heartbeat_timeout_ms)
    }

    /// Time allowed to the first heartbeat.
    pub fn startup_timeout(&self) -> Duration {
        Duration::from_millis(self.startup_timeout_ms)
    }

    /// Time allowed at each stop step (Shutdown command, SIGTERM).
    pub fn stop_grace(&self, pipeline: &PipelineTable) -> Duration {
        Duration::from_millis(self.stop_grace_ms.unwrap_or(pipeline.stop_grace_ms))
    }

    /// Arguments with `{config}` and `{name}` filled in.
    pub fn expanded_args(&self, config_path: &Path) -> Vec<String> {
        let config = config_path.display().to_string();
        self.args
            .iter()
            .map(|a| a.replace("{config}", &config).replace("{name}", &self.name))
            .collect()
    }
}

/// The supervisor's view of `dinobot.toml`.
#[derive(Debug, Clone)]
pub struct Config {
    /// Where it was read from (children get this path).
    pub path: PathBuf,
    /// `[pipeline]`.
    pub pipeline: PipelineTable,
    /// `[memory]`.
    pub memory: MemoryTable,
    /// `[[process]]`, in file order.
    pub processes: Vec<ProcessSpec>,
    /// Indices into `processes` in dependency order (dependencies first).
    pub start_order: Vec<usize>,
}

/// `[memory]`: the demonstration memory buffer.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MemoryTable {
    /// Folder of demos, relative to the config file's folder.
    #[serde(default = "default_memory_dir")]
    pub dir: PathBuf,
}

fn default_memory_dir() -> PathBuf {
    PathBuf::from("demos")
}

impl Default for MemoryTable {
    fn default() -> Self {
        Self {
            dir: default_memory_dir(),
        }
    }
}

/// The demo store folder of the config at `path` (`[memory] dir`, default `demos` next to it).
pub fn memory_dir(path: &Path) -> Result<PathBuf, ConfigError> {
    let config = Config::load(path)?;
    let base = config.path.parent().unwrap_or(Path::new("."));
    Ok(base.join(&config.memory.dir))
}

#[derive(Deserialize)]
struct OwnTables {
    #[serde(default)]
    pipeline: PipelineTable,
    #[serde(default)]
    memory: MemoryTable,
    #[serde(default)]
    process: Vec<ProcessSpec>,
}

impl Config {
    /// Reads and validates `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = node::config::read(path)?;
        // Children resolve relative paths against the config's folder, so give them an
        // absolute path: the supervisor does not change its working directory for them.
        let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
        Self::parse(&text, &abs)
    }

    /// Parses config text; `path` is only used in messages and for `{config}`.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let parse_err = |message: String| ConfigError::parse(path, message);
        let table: toml::Table = toml::from_str(text).map_err(|e| parse_err(e.to_string()))?;
        let own: toml::Table = table
            .iter()
            .filter(|(k, _)| matches!(k.as_str(), "pipeline" | "process" | "memory"))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let own: OwnTables = own
            .try_into()
            .map_err(|e: toml::de::Error| parse_err(e.to_string()))?;
        let invalid = |message: String| ConfigError::rule(path, message);
        validate(&own).map_err(invalid)?;
        let start_order = graph::start_order(&own.process).map_err(|e| match e {
            GraphError::UnknownDependency { .. } | GraphError::Cycle(_) => invalid(e.to_string()),
        })?;
        warn_foreign_tables(&table, &own.process, path);
        Ok(Self {
            path: path.to_path_buf(),
            pipeline: own.pipeline,
            memory: own.memory,
            processes: own.process,
            start_order,
        })
    }

    /// The process called `name`, with its index.
    pub fn process(&self, name: &str) -> Option<(usize, &ProcessSpec)> {
        self.processes
            .iter()
            .enumerate()
            .find(|(_, p)| p.name == name)
    }
}

/// Settings of two processes that must agree, checked where a pipeline starts (`run`, the
/// demo, a profile); each process checks only its own table.
pub fn check_peers(path: &Path) -> Result<(), ConfigError> {
    // A table its own process rejects fails there, with that process's message.
    let (Ok(control), Ok(perception)) = (
        control_proc::config::load(path),
        perception_proc::config::PerceptionConfig::load(path),
    ) else {
        return Ok(());
    };
    let timeout_ms = control.control.servo.estimate_timeout_ms as f64;
    if perception.pacing && perception.pacing_max_gap_ms >= timeout_ms {
        return Err(ConfigError::rule(
            path,
            format!(
                "`perception.pacing_max_gap_ms` ({}) must be below \
                 `control.servo.estimate_timeout_ms` ({timeout_ms}): control halts the arm \
                 when estimates come further apart than that. Lower the first, or set \
                 `perception.pacing = false`",
                perception.pacing_max_gap_ms
            ),
        ));
    }
    Ok(())
}

/// The namespace to use: the `--namespace` flag, then `DINOBOT_NAMESPACE`, then the
/// config's `[pipeline] namespace`, then the default.
pub fn resolve_namespace(
    flag: Option<String>,
    env: Option<String>,
    config: Option<&Config>,
) -> String {
    flag.or(env)
        .or_else(|| config.map(|c| c.pipeline.namespace.clone()))
        .unwrap_or_else(default_namespace)
}

fn validate(own: &OwnTables) -> Result<(), String> {
    let ns = &own.pipeline.namespace;
    if ns.is_empty() || ns.contains(char::is_whitespace) {
        return Err(format!(
            "`pipeline.namespace` = {ns:?}: use a non-empty name without spaces, e.g. \"dinobot\""
        ));
    }
    if own.process.is_empty() {
        return Err("no `[[process]]` entries: declare at least one process".into());
    }
    let mut seen = HashSet::new();
    for (i, p) in own.process.iter().enumerate() {
        let at = format!("`process[{i}]` (name = {:?})", p.name);
        validate_name(&p.name).map_err(|why| format!("{at}: `name` {why}"))?;
        if !seen.insert(p.name.as_str()) {
            return Err(format!("{at}: `name` is used twice; names must be unique"));
        }
        if p.exec.trim().is_empty() {
            return Err(format!(
                "{at}: `exec` is empty; give an executable name or path"
            ));
        }
        if p.heartbeat_timeout_ms == 0 {
            return Err(format!(
                "{at}: `heartbeat_timeout_ms` must be > 0 (processes beat at about 10 Hz)"
            ));
        }
        if p.startup_timeout_ms == 0 {
            return Err(format!("{at}: `startup_timeout_ms` must be > 0"));
        }
        if p.backoff_max_ms < p.backoff_ms {
            return Err(format!(
                "{at}: `backoff_max_ms` ({}) is below `backoff_ms` ({})",
                p.backoff_max_ms, p.backoff_ms
            ));
        }
        if p.max_restarts > 0 && p.restart_window_ms == 0 {
            return Err(format!(
                "{at}: `restart_window_ms` must be > 0 when `max_restarts` > 0"
            ));
        }
    }
    let halt = &own.pipeline.halt_target;
    if !halt.is_empty() && !seen.contains(halt.as_str()) {
        return Err(format!(
            "`pipeline.halt_target` = {halt:?} names no `[[process]]`; use one of {:?} or \"\"",
            own.process.iter().map(|p| &p.name).collect::<Vec<_>>()
        ));
    }
    Ok(())
}

/// Node names end up in iceoryx2 and shell-visible logs: keep them plain.
fn validate_name(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("is empty".into());
    }
    if name.len() > MAX_NAME_LEN {
        return Err(format!("is longer than {MAX_NAME_LEN} bytes"));
    }
    if !name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err("may only hold ASCII letters, digits, `_` and `-`".into());
    }
    Ok(())
}

/// Tables named neither after a shared table nor a process (its name, or its executable's,
/// as `[sim_ros2]`) are probably typos; they are not ours to reject, but say so.
fn warn_foreign_tables(table: &toml::Table, processes: &[ProcessSpec], path: &Path) {
    for key in table.keys() {
        let known = SHARED_TABLES.contains(&key.as_str())
            || processes.iter().any(|p| p.name == *key || p.exec == *key);
        if !known {
            tracing::warn!(
                config = %path.display(),
                "top-level `[{key}]` matches no process name; is it a typo?"
            );
        }
    }
}

fn default_namespace() -> String {
    shm_types::bus::DEFAULT_NAMESPACE.to_string()
}
fn default_halt_target() -> String {
    node::names::CONTROL.into()
}
fn default_halt_timeout_ms() -> u64 {
    500
}
fn default_stop_grace_ms() -> u64 {
    2000
}
fn default_args() -> Vec<String> {
    ["--config", "{config}", "--name", "{name}"]
        .map(String::from)
        .to_vec()
}
fn default_restart() -> RestartPolicy {
    RestartPolicy::OnFailure
}
fn default_max_restarts() -> u32 {
    5
}
fn default_restart_window_ms() -> u64 {
    60_000
}
fn default_backoff_ms() -> u64 {
    200
}
fn default_backoff_max_ms() -> u64 {
    5_000
}
fn default_heartbeat_timeout_ms() -> u64 {
    2_000
}
fn default_startup_timeout_ms() -> u64 {
    10_000
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
        [pipeline]
        namespace = "t"
        [sim]
        scene = "scenes/tabletop.toml"
        [[process]]
        name = "control"
        exec = "control_proc"
        restart = "always"
        critical = true
        [[process]]
        name = "camera"
        exec = "camera_proc"
        depends_on = ["control"]
        [camera]
        whatever = 3
    "#;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::parse(text, Path::new("/cfg/dinobot.toml"))
    }

    fn err(text: &str) -> String {
        parse(text)
            .expect_err("config should be rejected")
            .to_string()
    }

    #[test]
    fn parses_graph_with_defaults_and_ignores_process_tables() {
        let c = parse(GOOD).unwrap();
        assert_eq!(c.pipeline.namespace, "t");
        assert_eq!(c.processes.len(), 2);
        let cam = &c.processes[1];
        assert_eq!(cam.restart, RestartPolicy::OnFailure);
        assert_eq!(cam.heartbeat_timeout_ms, 2000);
        assert!(c.processes[0].critical);
        assert_eq!(
            cam.expanded_args(&c.path),
            ["--config", "/cfg/dinobot.toml", "--name", "camera"]
        );
    }

    #[test]
    fn pacing_that_outwaits_controls_estimate_timeout_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("scenes")).unwrap();
        let scene =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/tabletop.toml");
        std::fs::copy(scene, dir.path().join("scenes/tabletop.toml")).unwrap();
        let path = dir.path().join("dinobot.toml");
        let with = |perception: &str| {
            let text = format!(
                "{GOOD}\n[control.servo]\nestimate_timeout_ms = 300\n[perception]\n{perception}\n"
            );
            std::fs::write(&path, text).unwrap();
            check_peers(&path)
        };
        let e = with("pacing_max_gap_ms = 300").unwrap_err().to_string();
        assert!(
            e.contains("pacing_max_gap_ms") && e.contains("estimate_timeout_ms"),
            "{e}"
        );
        with("pacing_max_gap_ms = 250").unwrap();
        with("pacing = false\npacing_max_gap_ms = 300").unwrap();
    }

    #[test]
    fn unknown_key_in_process_is_named() {
        let e = err(&GOOD.replace("critical = true", "crtical = true"));
        assert!(e.contains("crtical"), "{e}");
    }

    #[test]
    fn unknown_key_in_pipeline_is_named() {
        let e = err(&GOOD.replace("namespace = \"t\"", "namspace = \"t\""));
        assert!(e.contains("namspace"), "{e}");
    }

    #[test]
    fn bad_restart_policy_is_named() {
        let e = err(&GOOD.replace("\"always\"", "\"sometimes\""));
        assert!(e.contains("sometimes") && e.contains("on-failure"), "{e}");
    }

    #[test]
    fn wrong_type_is_named() {
        let e = err(&GOOD.replace("critical = true", "max_restarts = \"five\""));
        assert!(e.contains("max_restarts"), "{e}");
    }

    #[test]
    fn duplicate_name_rejected() {
        let e = err(&GOOD.replace("name = \"camera\"", "name = \"control\""));
        assert!(e.contains("used twice"), "{e}");
    }

    #[test]
    fn missing_exec_is_named() {
        let e = err(&GOOD.replace("exec = \"camera_proc\"", ""));
        assert!(e.contains("exec"), "{e}");
    }

    #[test]
    fn unknown_dependency_is_named() {
        let e = err(&GOOD.replace("[\"control\"]", "[\"contrl\"]"));
        assert!(e.contains("contrl") && e.contains("camera"), "{e}");
    }

    #[test]
    fn bad_name_and_halt_target_rejected() {
        assert!(err(&GOOD.replace("\"camera\"", "\"cam era\"")).contains("name"));
        let e = err(&GOOD.replace("namespace = \"t\"", "halt_target = \"arm\""));
        assert!(e.contains("halt_target"), "{e}");
    }

    #[test]
    fn backoff_cap_below_start_rejected() {
        let e = err(&GOOD.replace("critical = true", "backoff_ms = 900\nbackoff_max_ms = 100"));
        assert!(e.contains("backoff_max_ms"), "{e}");
    }

    #[test]
    fn syntax_error_reports_file() {
        let e = err("[[process]\nname=");
        assert!(e.contains("/cfg/dinobot.toml"), "{e}");
    }

    #[test]
    fn namespace_flag_beats_env_beats_file() {
        let c = parse(GOOD).unwrap();
        let s = |v: &str| Some(v.to_string());
        assert_eq!(resolve_namespace(s("f"), s("e"), Some(&c)), "f");
        assert_eq!(resolve_namespace(None, s("e"), Some(&c)), "e");
        assert_eq!(resolve_namespace(None, None, Some(&c)), "t");
        assert_eq!(resolve_namespace(None, None, None), "dinobot");
    }

    #[test]
    fn per_process_stop_grace_overrides_pipeline() {
        let c = parse(&GOOD.replace("critical = true", "stop_grace_ms = 4000")).unwrap();
        assert_eq!(
            c.processes[0].stop_grace(&c.pipeline),
            Duration::from_millis(4000)
        );
        assert_eq!(
            c.processes[1].stop_grace(&c.pipeline),
            Duration::from_millis(2000)
        );
    }

    #[test]
    fn repository_default_config_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../dinobot.toml");
        let c = Config::load(&path).unwrap();
        let names: Vec<_> = c
            .start_order
            .iter()
            .map(|&i| &c.processes[i].name)
            .collect();
        assert_eq!(names, ["control", "camera", "perception"]);
        check_peers(&path).unwrap();
    }
}
