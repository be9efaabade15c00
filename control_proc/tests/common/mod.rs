//! The control_proc binary started for a test: its own namespace and config (the simulated
//! arm, no real-time privileges), killed when the test ends however it ends.

use std::process::{Child, Command, ExitStatus};

/// A running control_proc; dropping it kills the process.
pub struct ControlProcess {
    /// The process.
    pub child: Child,
    /// Its bus namespace (unique to this test process and `label`).
    pub namespace: String,
    // Holds the config file for the process's lifetime.
    _dir: tempfile::TempDir,
}

impl ControlProcess {
    /// Starts control_proc at `rate_hz` on the repository's tabletop scene, with `extra`
    /// appended to its `[control]` table.
    pub fn start(label: &str, extra: &str) -> Self {
        Self::spawn(label, extra, false)
    }

    /// As [`ControlProcess::start`], its stderr piped to the test.
    #[allow(dead_code)]
    pub fn start_piped(label: &str, extra: &str) -> Self {
        Self::spawn(label, extra, true)
    }

    fn spawn(label: &str, extra: &str, piped: bool) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/tabletop.toml");
        let config = dir.path().join("dinobot.toml");
        std::fs::write(
            &config,
            format!(
                "[sim]\nscene = \"{scene}\"\n\n[control]\nrate_hz = 500\n\
                 sched_fifo_priority = 0\nlock_memory = false\n{extra}"
            ),
        )
        .unwrap();
        let namespace = format!("ctl{label}{}", std::process::id());
        let child = Command::new(env!("CARGO_BIN_EXE_control_proc"))
            .args(["--config", config.to_str().unwrap(), "--name", "control"])
            .env("DINOBOT_NAMESPACE", &namespace)
            .stderr(if piped {
                std::process::Stdio::piped()
            } else {
                std::process::Stdio::inherit()
            })
            .spawn()
            .unwrap();
        ControlProcess {
            child,
            namespace,
            _dir: dir,
        }
    }

    /// Sends SIGTERM and waits for the exit.
    // Each test binary compiles this module; not every one stops its process by signal.
    #[allow(dead_code)]
    pub fn terminate(&mut self) -> ExitStatus {
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        self.child.wait().unwrap()
    }
}

impl Drop for ControlProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
