//! Starting and signalling child processes so that none outlives the supervisor.
//!
//! Each child gets its own process group (a terminal's Ctrl-C reaches only the supervisor,
//! which then stops the children in a safe order, arm first) and `PR_SET_PDEATHSIG =
//! SIGKILL` (if the supervisor itself is SIGKILLed, the kernel kills its children too;
//! SIGKILL rather than SIGTERM because nobody would be left to escalate on a child that
//! ignores SIGTERM; the next supervisor start cleans the shared memory they leave).

use crate::config::{Config, ProcessSpec};
use crate::policy::Ending;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};

/// Why a child could not be started.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// `exec` resolved to nothing runnable.
    #[error(
        "process `{process}`: executable `{exec}` not found (looked in {looked}); build it \
         with `cargo build --workspace` or set `exec` to a path"
    )]
    NotFound {
        /// The process.
        process: String,
        /// Its `exec`.
        exec: String,
        /// Where it was looked for.
        looked: String,
    },
    /// The OS refused to start it.
    #[error("process `{process}`: cannot start `{path}`: {error}")]
    Spawn {
        /// The process.
        process: String,
        /// The resolved executable.
        path: PathBuf,
        /// The OS error.
        error: std::io::Error,
    },
}

/// Finds the executable for `spec`: a path (relative to the config's folder), or a bare
/// name next to the supervisor's own executable (where cargo puts every workspace binary),
/// then on PATH.
pub fn resolve_exec(spec: &ProcessSpec, config_dir: &Path) -> Result<PathBuf, LaunchError> {
    let exec = Path::new(&spec.exec);
    let candidates: Vec<PathBuf> = if spec.exec.contains('/') {
        vec![config_dir.join(exec)]
    } else {
        let beside = std::env::current_exe()
            .ok()
            .and_then(|p| p.parent().map(|d| d.join(exec)));
        let on_path: Vec<PathBuf> = std::env::var_os("PATH")
            .map(|p| std::env::split_paths(&p).map(|d| d.join(exec)).collect())
            .unwrap_or_default();
        beside.into_iter().chain(on_path).collect()
    };
    candidates
        .iter()
        .find(|p| is_executable(p))
        .cloned()
        .ok_or_else(|| LaunchError::NotFound {
            process: spec.name.clone(),
            exec: spec.exec.clone(),
            looked: if spec.exec.contains('/') {
                candidates[0].display().to_string()
            } else {
                "beside the supervisor and on PATH".into()
            },
        })
}

fn is_executable(p: &Path) -> bool {
    p.metadata()
        .map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        .unwrap_or(false)
}

/// Starts `spec` in its own process group, tied to the supervisor's life.
pub fn spawn(spec: &ProcessSpec, config: &Config, namespace: &str) -> Result<Child, LaunchError> {
    let dir = config.path.parent().unwrap_or(Path::new("."));
    let path = resolve_exec(spec, dir)?;
    let mut cmd = Command::new(&path);
    cmd.args(spec.expanded_args(&config.path))
        .envs(&spec.env)
        .env(shm_types::bus::NAMESPACE_ENV, namespace)
        .stdin(Stdio::null())
        .process_group(0);
    // SAFETY: getpid before fork; the closure runs between fork and exec and calls only
    // async-signal-safe functions (prctl, getppid, _exit).
    let parent = unsafe { libc::getpid() };
    unsafe {
        cmd.pre_exec(move || {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            // The supervisor may have died before prctl took effect.
            if libc::getppid() != parent {
                libc::_exit(1);
            }
            Ok(())
        });
    }
    cmd.spawn().map_err(|error| LaunchError::Spawn {
        process: spec.name.clone(),
        path,
        error,
    })
}

/// Sends `signal` to the child's whole process group (it and anything it started).
pub fn signal_group(child: &Child, signal: libc::c_int) {
    // SAFETY: plain syscall; the child is its own group leader (process_group(0)), and it is
    // not yet reaped, so the id cannot have been reused.
    unsafe {
        libc::kill(-(child.id() as libc::pid_t), signal);
    }
}

/// How an exit status reads as an [`Ending`].
pub fn ending_of(status: ExitStatus) -> Ending {
    match (status.code(), status.signal()) {
        (Some(0), _) => Ending::Clean,
        (Some(code), _) => Ending::Failed(format!("exit code {code}")),
        (None, Some(sig)) => {
            Ending::Failed(format!("killed by signal {sig} ({})", signal_name(sig)))
        }
        (None, None) => Ending::Failed(format!("{status}")),
    }
}

fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGILL => "SIGILL",
        _ => "other",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn spec(exec: &str) -> ProcessSpec {
        let text = format!(
            "[pipeline]\nhalt_target = \"\"\n[[process]]\nname = \"p\"\nexec = \"{exec}\"\n"
        );
        Config::parse(&text, Path::new("p.toml")).unwrap().processes[0].clone()
    }

    #[test]
    fn bare_name_found_on_path() {
        let p = resolve_exec(&spec("sh"), Path::new("/")).unwrap();
        assert!(p.ends_with("sh") && p.is_absolute(), "{}", p.display());
    }

    #[test]
    fn missing_exec_names_process_and_fix() {
        let e = resolve_exec(&spec("no_such_proc_xyz"), Path::new("/"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no_such_proc_xyz") && e.contains("cargo build"),
            "{e}"
        );
    }

    #[test]
    fn relative_path_is_relative_to_config_dir() {
        let p = resolve_exec(&spec("./sh"), Path::new("/bin")).unwrap();
        assert_eq!(p, Path::new("/bin/./sh"));
        assert!(resolve_exec(&spec("./sh"), Path::new("/nonexistent")).is_err());
    }

    #[test]
    fn exit_statuses_read_as_endings() {
        assert_eq!(ending_of(ExitStatus::from_raw(0)), Ending::Clean);
        assert_eq!(
            ending_of(ExitStatus::from_raw(3 << 8)),
            Ending::Failed("exit code 3".into())
        );
        let killed = ending_of(ExitStatus::from_raw(libc::SIGKILL));
        assert!(matches!(killed, Ending::Failed(s) if s.contains("SIGKILL")));
    }
}
