//! The perception worker thread: owns the model and the current goal, takes one job at a time.
//!
//! The process's main thread stays on the bus (commands, newest frame, heartbeats at 10 Hz)
//! while a forward pass runs here, so a slow frame (448 input, a loaded CPU) never silences
//! the heartbeat. Nothing here persists across a restart except the atomically written
//! feature cache, so a restart at any moment cannot corrupt state.

use crate::align::Alignment;
use crate::object_crop::{self, Fallback};
use crate::pipeline::{Bottleneck, Perception, StepTiming, view_of};
use nalgebra::Isometry3;
use shm_types::RgbdImage;
use shm_types::{EmbeddingKind, EstimateStatus, Trace};
use std::path::PathBuf;
use std::sync::mpsc::{self, Receiver, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A live frame copied out of shared memory.
#[derive(Debug, Clone)]
pub struct LiveFrame {
    /// The frame's trace (already stamped `Received`).
    pub trace: Trace,
    /// Pixels and camera model.
    pub image: RgbdImage,
    /// World-from-camera at capture.
    pub world_from_camera: Isometry3<f64>,
}

/// Work for the worker.
#[derive(Debug)]
pub enum Job {
    /// Process one frame.
    Frame(Box<LiveFrame>),
    /// Align to the demo in `dir` from now on.
    SetGoal {
        /// Goal id.
        id: u64,
        /// Demo folder.
        dir: PathBuf,
    },
    /// Stop aligning.
    ClearGoal,
}

/// The outcome of one frame.
#[derive(Debug)]
pub struct FrameResult {
    /// The frame's trace, stamped `Processed`.
    pub trace: Trace,
    /// Goal aligned to (0 = none).
    pub goal_id: u64,
    /// World-from-camera of the live frame.
    pub world_from_camera: Isometry3<f64>,
    /// Retrieval embedding: without a goal [`object_crop::DEFAULT_KIND`] (or its fallback),
    /// with one the whole frame's CLS (the forward pass the alignment needs anyway).
    pub cls: Option<Vec<f32>>,
    /// What `cls` embeds.
    pub kind: EmbeddingKind,
    /// The alignment, or the status and reason why none.
    pub alignment: Result<Alignment, (EstimateStatus, String)>,
    /// Stage timings.
    pub timing: StepTiming,
    /// Forward passes the next frame towards this goal is expected to run
    /// ([`Perception::next_passes`]; pacing budgets its wait by it).
    pub next_passes: u32,
}

/// What the worker reports.
#[derive(Debug)]
pub enum Event {
    /// A frame was processed.
    Frame(Box<FrameResult>),
    /// A goal was (or could not be) loaded.
    Goal {
        /// Goal id.
        id: u64,
        /// Error text, if it failed.
        error: Option<String>,
    },
}

/// Starts the worker with a ready model. `delay` is added to every frame (fault tests);
/// without a goal, frames are embedded as `kind` (`[perception] embedding`), or as the
/// kind a payload carries for it ([`EmbeddingKind::published`]).
pub fn spawn(
    mut perception: Perception,
    delay: Duration,
    kind: EmbeddingKind,
) -> (Sender<Job>, Receiver<Event>, JoinHandle<()>) {
    let kind = kind.published();
    let (job_tx, job_rx) = mpsc::channel::<Job>();
    let (event_tx, event_rx) = mpsc::channel::<Event>();
    let handle = std::thread::Builder::new()
        .name("perception-worker".into())
        .spawn(move || {
            let mut goal: Option<(u64, Bottleneck)> = None;
            let mut fallback = None;
            // Ends when the main thread drops its sender, or stops listening.
            while let Ok(job) = job_rx.recv() {
                if matches!(job, Job::SetGoal { .. } | Job::ClearGoal) {
                    // A new servo, even towards the same demo: the object has moved since,
                    // and a choice remembered where it was may now be a distractor's.
                    perception.forget();
                }
                let event = match job {
                    Job::SetGoal { id, dir } => match perception.load_bottleneck(&dir) {
                        Ok(b) => {
                            goal = Some((id, b));
                            Event::Goal { id, error: None }
                        }
                        Err(e) => {
                            // A bad goal clears the old one: aligning to a stale goal is worse.
                            goal = None;
                            Event::Goal {
                                id,
                                error: Some(e.to_string()),
                            }
                        }
                    },
                    Job::ClearGoal => {
                        goal = None;
                        continue;
                    }
                    Job::Frame(frame) => {
                        if !delay.is_zero() {
                            std::thread::sleep(delay);
                        }
                        let r = match &goal {
                            Some(g) => process(&mut perception, g, *frame),
                            None => embed_only(&mut perception, *frame, kind, &mut fallback),
                        };
                        Event::Frame(Box::new(r))
                    }
                };
                if event_tx.send(event).is_err() {
                    break;
                }
            }
        })
        .expect("spawning a thread only fails when the OS is out of resources");
    (job_tx, event_rx, handle)
}

/// A frame with a goal: the forward pass, the alignment, and the whole frame's CLS.
fn process(perception: &mut Perception, goal: &(u64, Bottleneck), frame: LiveFrame) -> FrameResult {
    let out = perception.step(
        Some(&goal.1),
        &view_of(&frame.image),
        Some(&frame.world_from_camera),
    );
    let mut trace = frame.trace;
    trace.stamp(shm_types::Stage::Processed);
    FrameResult {
        trace,
        goal_id: goal.0,
        world_from_camera: frame.world_from_camera,
        cls: out.cls,
        kind: EmbeddingKind::Whole,
        alignment: out.alignment.map_err(|e| (e.status(), e.to_string())),
        timing: out.timing,
        next_passes: perception.next_passes(),
    }
}

/// A frame without a goal: only the retrieval embedding. A view without an object crop
/// (no depth, nothing above the table, object filling the view) is embedded whole; the
/// change is logged once each way, not every frame.
fn embed_only(
    perception: &mut Perception,
    frame: LiveFrame,
    kind: EmbeddingKind,
    fallback: &mut Option<Fallback>,
) -> FrameResult {
    let t0 = Instant::now();
    let view = view_of(&frame.image);
    let mut timing = StepTiming::default();
    let mut trace = frame.trace;
    let mut result = |cls, kind, alignment, timing: StepTiming| {
        trace.stamp(shm_types::Stage::Processed);
        FrameResult {
            trace,
            goal_id: 0,
            world_from_camera: frame.world_from_camera,
            cls,
            kind,
            alignment,
            timing,
            next_passes: 1,
        }
    };
    let (features, ft) = match perception.features(&view) {
        Ok(f) => f,
        Err(e) => {
            // A failed forward pass is reported as such: it makes the process Degraded.
            timing.total_ms = ms_since(t0);
            return result(
                None,
                EmbeddingKind::Whole,
                Err((e.status(), e.to_string())),
                timing,
            );
        }
    };
    timing.preprocess_ms = ft.preprocess_ms;
    timing.inference_ms = ft.inference_ms;
    let wfc = Some(&frame.world_from_camera);
    let embedded = object_crop::embed(perception, &features, &view, wfc, kind);
    timing.total_ms = ms_since(t0);
    let no_goal = Err((EstimateStatus::NoGoal, "no goal set".to_string()));
    match embedded {
        Ok(e) => {
            note_fallback(fallback, e.fallback, kind);
            result(Some(e.values), e.kind, no_goal, timing)
        }
        Err(e) if e.status() == EstimateStatus::InferenceFailed => result(
            None,
            EmbeddingKind::Whole,
            Err((e.status(), e.to_string())),
            timing,
        ),
        Err(e) => {
            // A view the crop cannot use (malformed depth) still has its whole-frame CLS.
            tracing::debug!("retrieval crop failed, embedding the whole frame: {e}");
            result(Some(features.cls), EmbeddingKind::Whole, no_goal, timing)
        }
    }
}

fn note_fallback(last: &mut Option<Fallback>, now: Option<Fallback>, kind: EmbeddingKind) {
    if *last == now {
        return;
    }
    match now {
        // Normal whenever the arm is close to the object (replay, a grasp): not a warning.
        Some(why) => tracing::info!(
            "retrieval embedding: {why}, publishing the whole frame's CLS instead of `{}`",
            kind.name()
        ),
        None => tracing::info!("retrieval embedding: `{}` again", kind.name()),
    }
    *last = now;
}

fn ms_since(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64() * 1e3
}

/// Whether perception can do its job, for the heartbeat: Degraded while frames have stopped
/// coming or the model fails on them, Running again as soon as both are fine.
#[derive(Debug)]
pub struct Health {
    stall_after: Duration,
    last_frame: Instant,
    inference_error: Option<String>,
}

impl Health {
    /// Frames count as stopped after `stall_after` without one; the clock starts at `now`.
    pub fn new(stall_after: Duration, now: Instant) -> Self {
        Self {
            stall_after,
            last_frame: now,
            inference_error: None,
        }
    }

    /// A frame arrived from the camera at `now`.
    pub fn frame_arrived(&mut self, now: Instant) {
        self.last_frame = now;
    }

    /// The worker finished a frame.
    pub fn frame_done(&mut self, r: &FrameResult) {
        self.inference_error = match &r.alignment {
            Err((EstimateStatus::InferenceFailed, why)) => Some(why.clone()),
            _ => None,
        };
    }

    /// Why perception is degraded at `now`, or None when it is running fine.
    pub fn degraded(&self, now: Instant) -> Option<String> {
        let quiet = now.saturating_duration_since(self.last_frame);
        if quiet >= self.stall_after {
            return Some(format!(
                "no camera frames for {:.1} s (is camera_proc running?)",
                quiet.as_secs_f64()
            ));
        }
        self.inference_error
            .as_ref()
            .map(|e| format!("inference failed: {e}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(alignment: Result<Alignment, (EstimateStatus, String)>) -> FrameResult {
        FrameResult {
            trace: Trace::default(),
            goal_id: 0,
            world_from_camera: Isometry3::identity(),
            cls: None,
            kind: EmbeddingKind::Whole,
            alignment,
            timing: StepTiming::default(),
            next_passes: 1,
        }
    }

    #[test]
    fn stopped_frames_degrade_until_the_next_frame() {
        let t0 = Instant::now();
        let mut h = Health::new(Duration::from_millis(500), t0);
        assert_eq!(h.degraded(t0 + Duration::from_millis(400)), None);
        let why = h.degraded(t0 + Duration::from_millis(1200)).unwrap();
        assert!(why.contains("no camera frames for 1.2 s"), "{why}");
        h.frame_arrived(t0 + Duration::from_millis(1300));
        assert_eq!(h.degraded(t0 + Duration::from_millis(1350)), None);
    }

    #[test]
    fn a_failed_forward_pass_degrades_until_one_succeeds() {
        let t0 = Instant::now();
        let mut h = Health::new(Duration::from_secs(1), t0);
        h.frame_done(&result(Err((
            EstimateStatus::InferenceFailed,
            "onnx: out of memory".into(),
        ))));
        let why = h.degraded(t0).unwrap();
        assert!(
            why.contains("inference failed: onnx: out of memory"),
            "{why}"
        );
        // Poor matches are not a fault of the process.
        h.frame_done(&result(Err((
            EstimateStatus::TooFewMatches,
            "2 pairs".into(),
        ))));
        assert_eq!(h.degraded(t0), None);
    }
}
