//! The node scaffold: a process implements [`Node`] (its own step, and the hooks it needs),
//! and [`Runner`] owns the rest, the same for every process: the bus node and its signal
//! handling, supervisor commands (`Shutdown` ends the loop), heartbeats every
//! [`heartbeat::PERIOD`](crate::heartbeat::PERIOD), start-up work that keeps beating
//! `Starting` while it runs, and an orderly stop with a last `Stopping` beat.
//!
//! ```no_run
//! use node::task::{Context, Health, Next, Node, Runner};
//! use std::time::{Duration, Instant};
//!
//! struct Counter { n: u64 }
//!
//! impl Node for Counter {
//!     fn step(&mut self, _ctx: &Context, _until: Instant) -> anyhow::Result<Next> {
//!         self.n += 1;
//!         Ok(Next::At(Instant::now() + Duration::from_millis(50)))
//!     }
//!     fn health(&mut self) -> Health {
//!         Health::running(20.0, format!("{} steps", self.n))
//!     }
//! }
//!
//! fn main() -> anyhow::Result<()> {
//!     let mut runner = Runner::open("counter")?;
//!     let Some(mut node) = runner.prepare("starting", || Ok(Counter { n: 0 }))? else {
//!         return Ok(()); // stopped while preparing
//!     };
//!     runner.run(&mut node)
//! }
//! ```
//!
//! The control process does not run in it: its 500 Hz `SCHED_FIFO` loop must neither allocate
//! nor take iceoryx2's signal-handler lock per cycle, so it uses the pieces (config, heartbeat
//! builder, names, logging) around its own timed loop (see `control_proc::process`).

use crate::heartbeat::{self, HeartbeatBuilder};
use anyhow::{Context as _, Result, anyhow};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use shm_types::bus::Ipc;
use shm_types::topics::{Commands, Heartbeats};
use shm_types::{Bus, CommandKind, Heartbeat, LoopTiming, ProcessState, SupervisorCommand};
use std::time::{Duration, Instant};

/// What a node's hooks see of the runner.
pub struct Context<'a> {
    /// The process's bus node (open more ports with it).
    pub bus: &'a Bus,
    /// The process name: node name, heartbeat name and command address.
    pub name: &'a str,
}

/// When the runner calls [`Node::step`] again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// At this instant (or earlier, for a heartbeat or a command).
    At(Instant),
    /// As soon as commands and signals are looked at: the step has waited on its own inputs.
    Now,
}

/// What the next heartbeat reports.
#[derive(Debug, Clone, PartialEq)]
pub struct Health {
    /// Life-cycle state.
    pub state: ProcessState,
    /// The main output's rate over the last second, Hz.
    pub rate_hz: f32,
    /// The status line (`supervisor status` shows it).
    pub detail: String,
}

impl Health {
    /// Doing its job.
    pub fn running(rate_hz: f32, detail: impl Into<String>) -> Self {
        Self {
            state: ProcessState::Running,
            rate_hz,
            detail: detail.into(),
        }
    }

    /// Running but not able to do its job; `detail` says why.
    pub fn degraded(rate_hz: f32, detail: impl Into<String>) -> Self {
        Self {
            state: ProcessState::Degraded,
            rate_hz,
            detail: detail.into(),
        }
    }
}

/// One process's work, in the shape of copper-rs's `CuTask`: the runner calls `start` once,
/// then `step` in a loop (with `on_command` for each command addressed to the process and
/// `health` before each heartbeat), then `stop` once. Only `step` and `health` are required.
pub trait Node {
    /// Once, before the first step (open ports, start a source).
    fn start(&mut self, _ctx: &Context) -> Result<()> {
        Ok(())
    }

    /// One turn of the process. It may block on its own inputs, but not past `until` (the
    /// next heartbeat); it returns when it wants to be called again. An error ends the process.
    fn step(&mut self, ctx: &Context, until: Instant) -> Result<Next>;

    /// A supervisor command addressed to this process, other than `Shutdown` (the runner's).
    fn on_command(&mut self, _ctx: &Context, _cmd: &SupervisorCommand) -> Result<()> {
        Ok(())
    }

    /// What the next heartbeat says.
    fn health(&mut self) -> Health;

    /// Once, after the loop ended (signal, `Shutdown` or an error), after the `Stopping` beat.
    fn stop(&mut self) {}
}

/// Owns a process's loop: bus, commands, heartbeats, signals, shutdown.
pub struct Runner {
    bus: Bus,
    name: String,
    heartbeats: Publisher<Ipc, Heartbeat, ()>,
    commands: Subscriber<Ipc, SupervisorCommand, ()>,
    beats: HeartbeatBuilder,
    /// Commands that came while preparing, for the node once it runs.
    early: Vec<SupervisorCommand>,
}

impl Runner {
    /// Opens the bus node `name` with iceoryx2's SIGINT/SIGTERM handling, and the heartbeat
    /// and command ports.
    pub fn open(name: &str) -> Result<Self> {
        Self::on(Bus::new(name, true)?, name)
    }

    /// A runner on a bus node made elsewhere (another namespace, signals handled by the
    /// caller), for the process called `name`.
    pub fn on(bus: Bus, name: &str) -> Result<Self> {
        // iceoryx2 installs its SIGINT/SIGTERM handler on the first wait: do one now, so a stop
        // request during slow start-up work still ends us cleanly.
        let _ = bus.sleep(Duration::ZERO);
        Ok(Self {
            heartbeats: bus.publisher::<Heartbeats>()?,
            commands: bus.subscriber::<Commands>()?,
            bus,
            name: name.to_string(),
            beats: HeartbeatBuilder::new(name),
            early: Vec::new(),
        })
    }

    /// The bus node.
    pub fn bus(&self) -> &Bus {
        &self.bus
    }

    /// The process name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Sends one heartbeat now.
    pub fn beat(&mut self, state: ProcessState, rate_hz: f32, detail: &str) {
        let hb = self
            .beats
            .beat(state, rate_hz, LoopTiming::default(), detail);
        if let Err(e) = self.heartbeats.send_copy(hb) {
            tracing::warn!("heartbeat not sent: {e:?}");
        }
    }

    /// Runs slow start-up work (fetching or loading a model, loading textures) on a thread
    /// while this one keeps beating `Starting` with `what` as the detail, so the supervisor
    /// sees a process that is preparing, not a hung one. Commands that come meanwhile (a goal
    /// sent at the first heartbeat) reach the node once it runs. `None` when a stop request
    /// (signal or `Shutdown`) came first: the work is abandoned with the process.
    pub fn prepare<T, F>(&mut self, what: &str, work: F) -> Result<Option<T>>
    where
        T: Send + 'static,
        F: FnOnce() -> Result<T> + Send + 'static,
    {
        let worker = std::thread::Builder::new()
            .name("prepare".into())
            .spawn(work)
            .context("starting the preparation thread")?;
        loop {
            self.beat(ProcessState::Starting, 0.0, what);
            if worker.is_finished() {
                return match worker.join() {
                    Ok(result) => result.map(Some),
                    Err(_) => Err(anyhow!("{what}: the preparation panicked")),
                };
            }
            if !self.bus.sleep(heartbeat::PERIOD) || self.keep_commands_until_shutdown()? {
                tracing::info!("stop requested while {what}");
                return Ok(None);
            }
        }
    }

    /// Keeps the commands addressed to us for the node; true at a `Shutdown`.
    fn keep_commands_until_shutdown(&mut self) -> Result<bool> {
        while let Some(sample) = self
            .commands
            .receive()
            .map_err(|e| anyhow!("commands: {e:?}"))?
        {
            let cmd = *sample.payload();
            drop(sample);
            if cmd.is_for(&self.name) {
                if cmd.kind == CommandKind::Shutdown {
                    return Ok(true);
                }
                self.early.push(cmd);
            }
        }
        Ok(false)
    }

    /// Runs `node` until a signal, a `Shutdown` command or an error; the last heartbeat says
    /// `Stopping`.
    pub fn run<N: Node>(mut self, node: &mut N) -> Result<()> {
        let bus = &self.bus;
        let ctx = Context {
            bus,
            name: &self.name,
        };
        node.start(&ctx)?;
        let early = std::mem::take(&mut self.early);
        let result = early
            .iter()
            .try_for_each(|cmd| node.on_command(&ctx, cmd))
            .and_then(|()| self.run_loop(node));
        self.beat(ProcessState::Stopping, 0.0, "stopping");
        node.stop();
        result
    }

    fn run_loop<N: Node>(&mut self, node: &mut N) -> Result<()> {
        let mut next_beat = Instant::now();
        let mut wait = Duration::ZERO;
        loop {
            // Split borrows: the commands go to the node while the context borrows the bus.
            let Self {
                bus,
                name,
                commands,
                ..
            } = self;
            let ctx = Context { bus, name };
            if !bus.sleep(wait) {
                tracing::info!("termination signal received");
                return Ok(());
            }
            while let Some(sample) = commands.receive().map_err(|e| anyhow!("commands: {e:?}"))? {
                let cmd = *sample.payload();
                drop(sample);
                if !cmd.is_for(name) {
                    continue;
                }
                if cmd.kind == CommandKind::Shutdown {
                    tracing::info!("shutdown command received");
                    return Ok(());
                }
                node.on_command(&ctx, &cmd)?;
            }
            let next = node.step(&ctx, next_beat)?;
            let now = Instant::now();
            if now >= next_beat {
                let h = node.health();
                self.beat(h.state, h.rate_hz, &h.detail);
                next_beat = next_deadline(next_beat, heartbeat::PERIOD, now);
            }
            wait = match next {
                Next::Now => Duration::ZERO,
                Next::At(t) => t.min(next_beat).saturating_duration_since(Instant::now()),
            };
        }
    }
}

/// The next deadline of a fixed-rate loop: one period after the last, so the rate does not
/// drift; after a stall, one period from now instead of a burst of catch-up cycles.
pub fn next_deadline(last: Instant, period: Duration, now: Instant) -> Instant {
    let next = last + period;
    if next <= now { now + period } else { next }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_deadline_keeps_the_rate_and_skips_after_a_stall() {
        let t0 = Instant::now();
        let p = Duration::from_millis(10);
        assert_eq!(next_deadline(t0, p, t0 + Duration::from_millis(3)), t0 + p);
        let late = t0 + Duration::from_millis(35);
        assert_eq!(next_deadline(t0, p, late), late + p);
    }
}
