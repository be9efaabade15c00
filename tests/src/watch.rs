//! The watcher: robot states, alignment estimates and heartbeats recorded on a thread of
//! its own while a test acts on the pipeline.

use crate::TestEnv;
use anyhow::{Context, Result, bail};
use shm_types::Bus;
use shm_types::topics::{Heartbeats, RobotStates};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// One robot state as the watcher saw it.
#[derive(Debug, Clone, Copy)]
pub struct SeenState {
    /// When it was received.
    pub at: Instant,
    /// Control mode.
    pub mode: shm_types::ControlMode,
    /// Linear speed, m/s.
    pub speed: f64,
    /// Angular speed, rad/s.
    pub turn: f64,
    /// Job id and state.
    pub job: (u64, shm_types::JobState),
    /// Job steps (servo: estimates applied).
    pub steps: u32,
}

/// One alignment estimate as the watcher saw it.
#[derive(Debug, Clone, Copy)]
pub struct SeenEstimate {
    /// When it was received.
    pub at: Instant,
    /// Its status.
    pub status: shm_types::EstimateStatus,
    /// Goal id.
    pub goal_id: u64,
    /// Sequence number of the frame it was computed on.
    pub seq: u64,
}

/// One heartbeat as the watcher saw it.
#[derive(Debug, Clone)]
pub struct SeenBeat {
    /// When it was received.
    pub at: Instant,
    /// Process name.
    pub name: String,
    /// Its pid.
    pub pid: u32,
    /// Reported state.
    pub state: shm_types::ProcessState,
    /// Reported rate.
    pub rate_hz: f32,
    /// Loop timing (control).
    pub timing: shm_types::LoopTiming,
    /// Detail line.
    pub detail: String,
}

/// Everything the watcher saw so far.
#[derive(Debug, Default, Clone)]
pub struct Seen {
    /// Robot states, in order.
    pub states: Vec<SeenState>,
    /// Alignment estimates, in order.
    pub estimates: Vec<SeenEstimate>,
    /// Heartbeats, in order.
    pub beats: Vec<SeenBeat>,
}

impl Seen {
    /// Heartbeats of process `name`.
    pub fn beats_of<'a>(&'a self, name: &'a str) -> impl Iterator<Item = &'a SeenBeat> + 'a {
        self.beats.iter().filter(move |b| b.name == name)
    }

    /// Robot states received in `[from, to]`.
    pub fn states_between(&self, from: Instant, to: Instant) -> Vec<SeenState> {
        self.states
            .iter()
            .filter(|s| s.at >= from && s.at <= to)
            .copied()
            .collect()
    }
}

/// Records robot states, alignment estimates and heartbeats on a thread of its own, draining
/// faster than the 500 Hz robot state fills its buffer, while the test acts on the pipeline.
pub struct Watch {
    seen: std::sync::Arc<std::sync::Mutex<Seen>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<Result<()>>>,
}

impl Watch {
    /// Starts watching `env`'s pipeline.
    pub fn start(env: &TestEnv) -> Result<Self> {
        use shm_types::topics::Alignments;
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Seen::default()));
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let namespace = env.namespace.clone();
        let (seen2, stop2) = (seen.clone(), stop.clone());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        // iceoryx2 ports stay on the thread that made them.
        let thread = std::thread::spawn(move || -> Result<()> {
            let bus = Bus::with_namespace("test-watch", &namespace, false)?;
            let states = bus.subscriber::<RobotStates>()?;
            let estimates = bus.subscriber::<Alignments>()?;
            let beats = bus.subscriber::<Heartbeats>()?;
            let _ = ready_tx.send(());
            while !stop2.load(Ordering::Relaxed) {
                let mut batch = Seen::default();
                while let Some(s) = states.receive()? {
                    let (v, w) = shm_types::convert::twist_parts(&s.ee_twist);
                    batch.states.push(SeenState {
                        at: Instant::now(),
                        mode: s.mode,
                        speed: v.norm(),
                        turn: w.norm(),
                        job: (s.job_id, s.job_state),
                        steps: s.job_steps,
                    });
                }
                while let Some(e) = estimates.receive()? {
                    batch.estimates.push(SeenEstimate {
                        at: Instant::now(),
                        status: e.status,
                        goal_id: e.goal_id,
                        seq: e.trace.seq,
                    });
                }
                while let Some(h) = beats.receive()? {
                    batch.beats.push(SeenBeat {
                        at: Instant::now(),
                        name: h.process.as_str().to_string(),
                        pid: h.pid,
                        state: h.state,
                        rate_hz: h.rate_hz,
                        timing: h.timing,
                        detail: h.detail.as_str().to_string(),
                    });
                }
                {
                    let mut all = seen2.lock().expect("watch lock");
                    all.states.append(&mut batch.states);
                    all.estimates.append(&mut batch.estimates);
                    all.beats.append(&mut batch.beats);
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            Ok(())
        });
        ready_rx
            .recv_timeout(Duration::from_secs(10))
            .context("the watch thread did not connect to the bus")?;
        Ok(Self {
            seen,
            stop,
            thread: Some(thread),
        })
    }

    /// A copy of what was seen so far.
    pub fn seen(&self) -> Seen {
        self.seen.lock().expect("watch lock").clone()
    }

    /// Waits until `ok` holds for what was seen, polling every 10 ms.
    pub fn wait(&self, what: &str, timeout: Duration, ok: impl Fn(&Seen) -> bool) -> Result<Seen> {
        let end = Instant::now() + timeout;
        loop {
            {
                let seen = self.seen.lock().expect("watch lock");
                if ok(&seen) {
                    return Ok(seen.clone());
                }
            }
            if Instant::now() > end {
                bail!("timed out after {timeout:?} waiting for {what}");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Watch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
