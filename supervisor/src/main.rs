//! `supervisor`: run, inspect and stop the DINOBot-rs pipeline declared in `dinobot.toml`.

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use supervisor::endpoint::{self, EndpointError, Request, Response};
use supervisor::{Config, Supervisor, status};

#[derive(Parser)]
#[command(
    version,
    about = "Launches, watches and stops the DINOBot-rs processes"
)]
struct Cli {
    /// The process graph and settings file.
    #[arg(long, global = true, default_value = "dinobot.toml")]
    config: PathBuf,
    /// Bus namespace; wins over DINOBOT_NAMESPACE and `[pipeline] namespace`.
    #[arg(long, global = true)]
    namespace: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Start the pipeline and supervise it until Ctrl-C or `supervisor stop`.
    Run,
    /// Show each process: pid, state, uptime, restarts, heartbeat age, rate.
    Status {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Without a running supervisor: how long to listen to heartbeats, ms.
        #[arg(long, default_value_t = 500)]
        listen_ms: u64,
    },
    /// Restart one process while the others keep running.
    Restart {
        /// Process name, as in `[[process]] name`.
        name: String,
    },
    /// Halt the arm, then stop every process and the supervisor.
    Stop,
    /// Benchmarks: frame transport, control loop jitter (figures, not pass/fail).
    Bench {
        #[command(subcommand)]
        which: supervisor::bench::BenchCommand,
    },
}

fn main() -> ExitCode {
    match run_cli() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line with the whole cause chain; a backtrace helps nobody running this.
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run_cli() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    // iceoryx2 warns on every start that it uses its default config; that is intended here.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    match cli.command {
        Command::Run => run(&cli.config, cli.namespace),
        Command::Status { json, listen_ms } => {
            let ns = namespace_for_client(&cli.config, cli.namespace)?;
            show_status(&ns, json, Duration::from_millis(listen_ms))
        }
        Command::Restart { name } => {
            let ns = namespace_for_client(&cli.config, cli.namespace)?;
            expect_done(endpoint::ask(&ns, &Request::Restart { name })?)
        }
        Command::Stop => {
            let ns = namespace_for_client(&cli.config, cli.namespace)?;
            expect_done(endpoint::ask(&ns, &Request::Stop)?)
        }
        Command::Bench { which } => Ok(supervisor::bench::run(which, &cli.config)?),
    }
}

fn namespace(flag: Option<String>, config: Option<&Config>) -> String {
    let env = std::env::var(shm_types::bus::NAMESPACE_ENV).ok();
    supervisor::config::resolve_namespace(flag, env, config)
}

/// Clients read the config only to learn the namespace, and do without one if it is absent.
fn namespace_for_client(path: &Path, flag: Option<String>) -> anyhow::Result<String> {
    if flag.is_some() || !path.exists() {
        return Ok(namespace(flag, None));
    }
    Ok(namespace(flag, Some(&Config::load(path)?)))
}

fn run(path: &Path, flag: Option<String>) -> anyhow::Result<()> {
    let config = Config::load(path)?;
    let ns = namespace(flag, Some(&config));
    let interrupted = Arc::new(AtomicBool::new(false));
    let flag = interrupted.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C / SIGTERM handler")?;
    let outcome = Supervisor::new(config, ns, interrupted)?.run()?;
    if outcome.failed {
        bail!("pipeline stopped: {}", outcome.reason);
    }
    tracing::info!(reason = %outcome.reason, "supervisor exiting");
    Ok(())
}

fn show_status(ns: &str, json: bool, listen: Duration) -> anyhow::Result<()> {
    let report = match endpoint::ask(ns, &Request::Status) {
        Ok(Response::Status(r)) => r,
        Ok(other) => bail!("unexpected answer to status: {other:?}"),
        Err(EndpointError::NotRunning { .. }) => status::from_heartbeats(ns, listen)?,
        Err(e) => return Err(e.into()),
    };
    let text = if json {
        serde_json::to_string_pretty(&report)? + "\n"
    } else {
        report.to_table()
    };
    print_out(&text)
}

/// Writes to stdout; a closed pipe (`status | head`) is not an error worth a panic.
fn print_out(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    match std::io::stdout().write_all(text.as_bytes()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other?),
    }
}

fn expect_done(response: Response) -> anyhow::Result<()> {
    match response {
        Response::Done { message } => print_out(&format!("{message}\n")),
        Response::Error { message } => bail!("{message}"),
        Response::Status(_) => bail!("unexpected status answer"),
    }
}
