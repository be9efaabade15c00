//! The one log set-up of every binary: `tracing` to stderr (stdout stays for a tool's own
//! output: reports, paths, JSON), filtered by `RUST_LOG` (default `info`, the DDS library's errors only), with ANSI colour
//! only when stderr is a terminal, so a log written to a file or a pipe is plain text.

use std::io::IsTerminal;

/// Without `RUST_LOG`: our `info`, and only the DDS library's errors (RustDDS warns of every
/// datagram above 1500 bytes, which on loopback is every image fragment).
const DEFAULT_FILTER: &str = "info,rustdds=error,ros2_client=warn";

/// Installs the subscriber; call once, first thing in `main`.
pub fn init() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_FILTER));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}

#[cfg(test)]
mod tests {
    use std::process::{Command, Stdio};

    const CHILD: &str = "NODE_LOGGING_TEST_CHILD";

    /// Run in a child process whose stderr is a pipe: logs one warning (coloured, on a terminal).
    #[test]
    fn child_logs_a_warning() {
        if std::env::var_os(CHILD).is_none() {
            return;
        }
        super::init();
        tracing::warn!("something to see");
    }

    #[test]
    fn a_log_written_to_a_pipe_carries_no_ansi_escapes() {
        let out = Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "logging::tests::child_logs_a_warning",
                "--nocapture",
            ])
            .env(CHILD, "1")
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .output()
            .unwrap();
        assert!(out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("something to see"), "no log line:\n{err}");
        assert!(
            !err.contains('\x1b'),
            "ANSI escapes in a piped log:\n{err:?}"
        );
    }
}
