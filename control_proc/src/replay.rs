//! Trajectory replay without touching the heap on the loop thread: a helper thread reads and
//! checks the file, copies it into one of a pool of preallocated buffers and hands the buffer
//! over; the loop plays it and hands it back.

use crate::handoff::{self, Receiver, Sender, TrySendError};
use motion::trajectory::{Trajectory, TrajectorySample};
use shm_types::{FixedStr, JobFailure};
use std::path::Path;

/// A trajectory in a buffer whose capacity was fixed when it was created.
#[derive(Debug)]
pub struct ReplayBuffer {
    samples: Vec<TrajectorySample>,
}

impl ReplayBuffer {
    /// An empty buffer that can hold `capacity` samples.
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            samples: Vec::with_capacity(capacity),
        }
    }

    /// The samples.
    pub fn samples(&self) -> &[TrajectorySample] {
        &self.samples
    }

    /// Duration, seconds.
    pub fn duration(&self) -> f64 {
        match (self.samples.first(), self.samples.last()) {
            (Some(a), Some(b)) => b.t - a.t,
            _ => 0.0,
        }
    }

    /// Copies `traj` in; false (and left empty) if it does not fit.
    fn fill(&mut self, traj: &Trajectory) -> bool {
        self.samples.clear();
        if traj.samples.len() > self.samples.capacity() {
            return false;
        }
        self.samples.extend_from_slice(&traj.samples);
        true
    }
}

/// What came back from the helper.
#[derive(Debug)]
pub enum Loaded {
    /// Ready to play.
    Ready {
        /// The job that asked.
        job_id: u64,
        /// The trajectory.
        buffer: ReplayBuffer,
    },
    /// Could not be loaded.
    Failed {
        /// The job that asked.
        job_id: u64,
        /// Why (one of the `Replay*` failures; the helper thread logs the full error).
        failure: JobFailure,
    },
}

// Boxing the path would allocate on the loop thread; channel slots are preallocated anyway.
#[allow(clippy::large_enum_variant)]
enum Request {
    Load { job_id: u64, path: FixedStr<256> },
    Return(ReplayBuffer),
}

/// The loop's handle on the loader thread.
#[derive(Debug)]
pub struct ReplayLoader {
    requests: Sender<Request>,
    results: Receiver<Loaded>,
    /// A buffer to hand back that did not fit in the channel last time.
    pending_return: Option<ReplayBuffer>,
}

impl std::fmt::Debug for Request {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Request::Load { job_id, path } => write!(f, "Load({job_id}, {path})"),
            Request::Return(_) => write!(f, "Return"),
        }
    }
}

const POOL: usize = 2;
const QUEUE: usize = 8;

impl ReplayLoader {
    /// Starts the helper with two buffers of `max_samples` each (allocated here, up front).
    pub fn spawn(max_samples: usize) -> std::io::Result<Self> {
        let (req_tx, req_rx) = handoff::bounded::<Request>(QUEUE);
        // Every result answers a request, and at most QUEUE requests wait: room for all.
        let (res_tx, res_rx) = handoff::bounded::<Loaded>(QUEUE + 1);
        let pool: Vec<ReplayBuffer> = (0..POOL)
            .map(|_| ReplayBuffer::with_capacity(max_samples))
            .collect();
        std::thread::Builder::new()
            .name("control-replay-loader".into())
            .spawn(move || serve(req_rx, res_tx, pool, max_samples))?;
        Ok(Self {
            requests: req_tx,
            results: res_rx,
            pending_return: None,
        })
    }

    /// Asks for `path` to be loaded for `job_id`; the answer comes from [`Self::poll`].
    pub fn request(&mut self, job_id: u64, path: FixedStr<256>) -> Result<(), JobFailure> {
        match self.requests.try_send(Request::Load { job_id, path }) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(_)) => Err(JobFailure::ReplayBusy),
            Err(TrySendError::Disconnected(_)) => Err(JobFailure::ReplayLoaderGone),
        }
    }

    /// Hands a played buffer back for reuse.
    pub fn give_back(&mut self, buffer: ReplayBuffer) {
        if let Err(TrySendError::Full(Request::Return(b))) =
            self.requests.try_send(Request::Return(buffer))
        {
            // Keep it rather than freeing it here; it goes back on a later poll.
            self.pending_return = Some(b);
        }
    }

    /// The next finished load, if any.
    pub fn poll(&mut self) -> Option<Loaded> {
        if let Some(b) = self.pending_return.take() {
            self.give_back(b);
        }
        self.results.try_recv()
    }
}

fn serve(
    requests: Receiver<Request>,
    results: Sender<Loaded>,
    mut pool: Vec<ReplayBuffer>,
    max_samples: usize,
) {
    for req in requests {
        match req {
            Request::Return(b) => {
                if pool.len() < POOL {
                    pool.push(b);
                }
            }
            Request::Load { job_id, path } => {
                let mut answer =
                    load_into(&mut pool, job_id, Path::new(path.as_str()), max_samples);
                // The loop polls every cycle: a full queue empties within one.
                loop {
                    match results.try_send(answer) {
                        Ok(()) => break,
                        Err(TrySendError::Full(a)) => {
                            answer = a;
                            std::thread::sleep(std::time::Duration::from_millis(1));
                        }
                        Err(TrySendError::Disconnected(_)) => return,
                    }
                }
            }
        }
    }
}

fn load_into(pool: &mut Vec<ReplayBuffer>, job_id: u64, path: &Path, max_samples: usize) -> Loaded {
    let traj = match Trajectory::load(path) {
        Ok(t) => t,
        Err(e) => {
            tracing::warn!("replay job {job_id}: {e}");
            return Loaded::Failed {
                job_id,
                failure: JobFailure::ReplayFile,
            };
        }
    };
    // The helper may allocate: a buffer is only new here if the loop still holds both.
    let mut buffer = pool
        .pop()
        .unwrap_or_else(|| ReplayBuffer::with_capacity(max_samples));
    if !buffer.fill(&traj) {
        tracing::warn!(
            "replay job {job_id}: {} has {} samples, more than control.replay_max_samples = {max_samples}",
            path.display(),
            traj.samples.len()
        );
        pool.push(buffer);
        return Loaded::Failed {
            job_id,
            failure: JobFailure::ReplayTooLong,
        };
    }
    Loaded::Ready { job_id, buffer }
}

/// Where a played trajectory is at time `t` since its start: the index of the sample in force
/// (zero-order hold at the recorded rate), or None once past the end.
pub fn sample_at(samples: &[TrajectorySample], from: usize, t: f64) -> Option<usize> {
    let first = samples.first()?.t;
    let last = samples.last()?.t;
    // The last sample holds for one recorded period, so every sample plays for its slot.
    let period = if samples.len() > 1 {
        (last - first) / (samples.len() - 1) as f64
    } else {
        0.0
    };
    if t > last - first + period {
        return None;
    }
    let mut i = from.min(samples.len() - 1);
    while i + 1 < samples.len() && samples[i + 1].t - first <= t {
        i += 1;
    }
    Some(i)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn traj(n: usize) -> Trajectory {
        Trajectory {
            samples: (0..n)
                .map(|i| TrajectorySample {
                    t: 1.0 + i as f64 * 0.1,
                    twist: [i as f64, 0.0, 0.0, 0.0, 0.0, 0.0],
                    gripper: 0.0,
                })
                .collect(),
        }
    }

    #[test]
    fn sample_lookup_holds_each_sample_for_its_slot() {
        let t = traj(5);
        let s = &t.samples;
        assert_eq!(sample_at(s, 0, 0.0), Some(0));
        assert_eq!(sample_at(s, 0, 0.15), Some(1));
        assert_eq!(sample_at(s, 1, 0.4), Some(4));
        assert_eq!(sample_at(s, 4, 0.49), Some(4));
        assert_eq!(sample_at(s, 4, 0.51), None);
        assert_eq!(sample_at(&[], 0, 0.0), None);
    }

    #[test]
    fn loader_hands_over_and_refuses_bad_files() {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.traj");
        traj(10).save(&good).unwrap();
        let long = dir.path().join("long.traj");
        traj(50).save(&long).unwrap();
        std::fs::write(dir.path().join("bad.traj"), b"DBTRAJ01garbage").unwrap();
        let mut loader = ReplayLoader::spawn(20).unwrap();
        let ask = |l: &mut ReplayLoader, id, name: &str| {
            let p = dir.path().join(name);
            l.request(id, FixedStr::new(p.to_str().unwrap())).unwrap();
            loop {
                if let Some(r) = l.poll() {
                    return r;
                }
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
        };
        match ask(&mut loader, 1, "good.traj") {
            Loaded::Ready { job_id, buffer } => {
                assert_eq!(job_id, 1);
                assert_eq!(buffer.samples().len(), 10);
                assert!(buffer.samples.capacity() >= 20);
                loader.give_back(buffer);
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            ask(&mut loader, 2, "long.traj"),
            Loaded::Failed {
                job_id: 2,
                failure: JobFailure::ReplayTooLong
            }
        ));
        assert!(matches!(
            ask(&mut loader, 3, "bad.traj"),
            Loaded::Failed {
                failure: JobFailure::ReplayFile,
                ..
            }
        ));
        assert!(matches!(
            ask(&mut loader, 4, "missing.traj"),
            Loaded::Failed {
                failure: JobFailure::ReplayFile,
                ..
            }
        ));
    }
}
