//! A `supervisor run` over the real processes, in a private namespace, and the CLI against it.

use crate::{Proc, TestEnv, demo_folders, namespace_files};
use anyhow::{Context, Result, bail};
use std::path::PathBuf;
use std::time::{Duration, Instant};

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
