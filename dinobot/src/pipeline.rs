//! The process pipeline a job runs on, started in-process on a thread of its own. The
//! lifecycle (the supervisor) hands in how to start it as a [`Launch`], so this crate and the
//! evaluation harness drive the pipeline without depending on the lifecycle crate.

use crate::client::PipelineClient;
use anyhow::{Result, bail};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How a pipeline run ended, as the supervisor judged it.
#[derive(Debug, Clone)]
pub struct Stopped {
    /// What stopped it.
    pub reason: String,
    /// Whether it stopped because something failed (a critical process given up on).
    pub failed: bool,
}

/// Runs the whole pipeline until the flag it is given is set, then stops it safely.
pub type Launch = Box<dyn FnOnce(Arc<AtomicBool>) -> Result<Stopped> + Send>;

/// How long the first start may take: the first run fetches and prepares the model.
const START_LIMIT: Duration = Duration::from_secs(600);

/// A pipeline running on its own thread (iceoryx2 ports are single-threaded, so the
/// supervisor is built there too).
pub struct Running {
    thread: JoinHandle<Result<Stopped>>,
    stop: Arc<AtomicBool>,
}

impl Running {
    /// Starts `launch`; setting `stop` (or [`Running::stop`]) ends the run.
    pub fn start(launch: Launch, stop: Arc<AtomicBool>) -> Self {
        let flag = stop.clone();
        Self {
            thread: std::thread::spawn(move || launch(flag)),
            stop,
        }
    }

    /// Whether the pipeline has already stopped.
    pub fn is_finished(&self) -> bool {
        self.thread.is_finished()
    }

    /// Waits until perception publishes an embedding (every process up, the model loaded),
    /// or fails when the pipeline stops or `interrupted` is set first.
    pub fn wait_until_up(
        &self,
        client: &mut PipelineClient,
        interrupted: &AtomicBool,
    ) -> Result<()> {
        let end = Instant::now() + START_LIMIT;
        let since = shm_types::monotonic_ns();
        while Instant::now() < end {
            if self.is_finished() {
                bail!("the pipeline stopped while starting (see the log above)");
            }
            if interrupted.load(Ordering::SeqCst) {
                bail!("interrupted while the pipeline was starting");
            }
            if client
                .embedding_after(since, Duration::from_millis(500))
                .is_ok()
            {
                return Ok(());
            }
        }
        bail!(
            "perception published no embedding within {} s",
            START_LIMIT.as_secs()
        )
    }

    /// Stops the pipeline and waits for it; the launch's own failure (a missing binary, a bad
    /// config) is the error.
    pub fn stop(self) -> Result<Stopped> {
        self.stop.store(true, Ordering::SeqCst);
        self.thread
            .join()
            .map_err(|_| anyhow::anyhow!("the pipeline's thread panicked"))?
            .map_err(|e| e.context("the pipeline failed"))
    }
}
