//! Demonstrations an operator performs: the arm in velocity mode, driven by a teleoperation
//! device that publishes `TwistCommand`s (twist and gripper, end-effector frame) on
//! `control/twist`, and recorded from the robot state exactly as the simulator teacher's
//! demos are, so retrieval and replay cannot tell the two apart.

use crate::client::{PipelineClient, twist_at_rest};
use crate::memory::{Demo, DemoStore, NewDemo};
use crate::task::{Recorder, Timeouts};
use anyhow::{Result, bail};
use motion::trajectory::{Trajectory, TrajectorySample};
use shm_types::topics::TwistCommands;
use shm_types::{
    CommandKind, JobState, RobotState, Stage, SupervisorCommand, TwistCommand, monotonic_ns,
};
use std::cell::Cell;
use std::time::{Duration, Instant};

/// Below this change of the measured opening per sample, the gripper counts as still.
const STILL_GRIPPER: f32 = 1e-4;

/// How far a recording has come: what the operator's decision and the progress output see.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Progress {
    /// Since the arm entered velocity mode.
    pub elapsed: Duration,
    /// Robot states recorded.
    pub samples: usize,
    /// Length of the tool's path so far, metres.
    pub path_m: f64,
    /// The gripper command now (0 open, 1 closed).
    pub gripper: f32,
}

/// What the operator wants, asked about every millisecond while recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Keep recording.
    Record,
    /// End and store the demonstration.
    Store,
    /// End and store nothing.
    Discard,
}

/// Records one demonstration of `task` from the arm's current pose, which becomes the
/// bottleneck pose: the frame there and its embedding, then the arm's motion in velocity
/// mode until `verdict` says Store or Discard. The arm is halted either way. Rest before the
/// first motion and after the last is trimmed; a recording without motion or gripper change
/// is refused.
pub fn record(
    client: &mut PipelineClient,
    store: &DemoStore,
    task: &str,
    object_class: Option<&str>,
    timeouts: &Timeouts,
    mut verdict: impl FnMut(&Progress) -> Verdict,
) -> Result<Demo> {
    // No robot state at all is a pipeline that is not running, and says so.
    client.robot_state()?;
    client.wait_at_rest(Duration::from_secs(10))?;
    let (image, embedding) = client.frame_with_embedding(monotonic_ns(), timeouts.perception)?;
    let mut rec = Recorder::default();
    // Both closures see the figures: the states add to them, the verdict reads them.
    let progress = Cell::new(Progress::default());
    let mut last_stamp = None;
    let mut decided = Verdict::Record;
    let started = Instant::now();
    client.run_open_job(
        SupervisorCommand::new(node::names::CONTROL, CommandKind::VelocityMode),
        Duration::from_secs(5),
        |s| {
            rec.take(s);
            progress.set(advance(progress.get(), &mut last_stamp, s));
        },
        || {
            let now = Progress {
                elapsed: started.elapsed(),
                ..progress.get()
            };
            progress.set(now);
            decided = verdict(&now);
            decided != Verdict::Record
        },
    )?;
    let progress = progress.get();
    if decided == Verdict::Discard {
        bail!("the recording was discarded; nothing was stored");
    }
    let recording = rec.finish();
    let samples = trim_rest(&recording.trajectory.samples, &recording.gripper_positions);
    let Some(rate_hz) = rate_of(&samples) else {
        bail!(
            "the arm did not move and the gripper did not change in {:.1} s of recording; \
             nothing was stored (is a teleoperation device publishing on control/twist?)",
            progress.elapsed.as_secs_f64()
        );
    };
    let demo = store.save(&NewDemo {
        task,
        object_class,
        bottleneck: &image,
        trajectory: &Trajectory { samples },
        control_rate_hz: rate_hz,
    })?;
    demo.cache_embedding(embedding.model_tag, embedding.kind, embedding.as_slice())?;
    Ok(demo)
}

/// Streams `twist` (end-effector frame, m/s and rad/s) and `gripper` (None: as it is) to the
/// arm for `seconds` at 100 Hz, in the velocity mode of whoever started it (a recording by
/// the operator), or else in one of its own, which it ends by halting the arm. Refused while
/// control runs another job (a servo, a replay, a go-to-pose), which its own would end.
/// Control's speed and acceleration limits apply as to any twist. Returns the arm's state
/// once at rest.
pub fn jog(
    client: &mut PipelineClient,
    twist: [f64; 6],
    gripper: Option<f32>,
    seconds: f64,
) -> Result<RobotState> {
    if !(twist.iter().all(|v| v.is_finite()) && seconds.is_finite() && seconds > 0.0) {
        bail!("a jog needs a finite twist and a positive duration");
    }
    let now = client.robot_state()?;
    if runs_another_job(&now) {
        bail!(
            "control is running job {} ({:?}), which a jog would end: wait for it, or stop it \
             (`supervisor stop`)",
            now.job_id,
            now.job_kind
        );
    }
    let gripper = gripper.unwrap_or(now.gripper_command).clamp(0.0, 1.0);
    let twists = client.bus().publisher::<TwistCommands>()?;
    let mut seq = 0;
    let mut send = |twist: [f64; 6]| -> Result<()> {
        seq += 1;
        twists
            .send_copy(TwistCommand::now(seq, twist, gripper))
            .map(|_| ())
            .map_err(|e| anyhow::anyhow!("sending a twist: {e:?}"))
    };
    let duration = Duration::from_secs_f64(seconds);
    // Timed from the first twist sent, not from the command that starts velocity mode.
    let (mut first, mut last) = (None::<Instant>, None::<Instant>);
    let mut stream = || -> Result<bool> {
        if last.is_none_or(|l| l.elapsed() >= JOG_PERIOD) {
            send(twist)?;
            last = Some(Instant::now());
        }
        Ok(first.get_or_insert_with(Instant::now).elapsed() >= duration)
    };
    if in_velocity_mode(&now) {
        while !stream()? {
            std::thread::sleep(Duration::from_millis(1));
        }
        // Stop now, not when control's twist watchdog notices the stream has ended.
        send([0.0; 6])?;
    } else {
        let mut failed = None;
        client.run_open_job(
            SupervisorCommand::new(node::names::CONTROL, CommandKind::VelocityMode),
            Duration::from_secs(5),
            |_| {},
            || {
                stream().unwrap_or_else(|e| {
                    failed = Some(e);
                    true
                })
            },
        )?;
        if let Some(e) = failed {
            return Err(e);
        }
    }
    let after = client.wait_at_rest(Duration::from_secs(5))?;
    let (moved_m, turned_rad) = sim::teacher::pose_difference(
        &now.world_from_ee.to_isometry(),
        &after.world_from_ee.to_isometry(),
    );
    let (v, w) = shm_types::convert::twist_parts(&twist);
    let (want_m, want_rad) = (v.norm() * seconds, w.norm() * seconds);
    // Another job may have taken over since, or the workspace box held the arm.
    let (asked_lin, asked_ang) = (want_m > 1e-3, want_rad > 1e-2);
    let followed =
        (asked_lin && moved_m >= 0.1 * want_m) || (asked_ang && turned_rad >= 0.1 * want_rad);
    if (asked_lin || asked_ang) && !followed {
        bail!(
            "the arm did not follow the twist (control: {:?}, job {} {:?} {:?}): did another \
             job take over, or is the arm at its workspace's edge?",
            after.mode,
            after.job_id,
            after.job_kind,
            after.job_state
        );
    }
    Ok(after)
}

/// Twists of a jog go out this often: well inside control's 100 ms twist watchdog.
const JOG_PERIOD: Duration = Duration::from_millis(10);

/// Whether control runs a job other than velocity mode, which a jog's own would end.
fn runs_another_job(s: &RobotState) -> bool {
    s.job_state == JobState::Running && s.job_kind != CommandKind::VelocityMode
}

/// Whether control runs a velocity-mode job (fed, or held by its watchdog).
fn in_velocity_mode(s: &RobotState) -> bool {
    s.job_kind == CommandKind::VelocityMode && s.job_state == JobState::Running
}

/// The progress figures with one more robot state.
fn advance(mut progress: Progress, last_stamp: &mut Option<u64>, s: &RobotState) -> Progress {
    let stamp = s.trace.at(Stage::Captured).unwrap_or(0);
    if let Some(last) = last_stamp.replace(stamp) {
        let (v, _) = shm_types::convert::twist_parts(&s.ee_twist);
        progress.path_m += v.norm() * stamp.saturating_sub(last) as f64 * 1e-9;
    }
    progress.samples += 1;
    progress.gripper = s.gripper_command;
    progress
}

/// The samples from the first that moves (not [`twist_at_rest`]: the seconds the operator
/// took to start and to reach for the key are dropped) or changes the gripper to the last
/// that does, with times from 0. `gripper_positions` (measured, one per sample) keep the
/// samples while the gripper still opens or closes, so the demo waits for it as the operator
/// did. Empty when nothing happens.
pub fn trim_rest(samples: &[TrajectorySample], gripper_positions: &[f32]) -> Vec<TrajectorySample> {
    let active = |i: usize| {
        let s = &samples[i];
        let commanded = i > 0 && s.gripper != samples[i - 1].gripper;
        let moving = i > 0
            && gripper_positions
                .get(i)
                .zip(gripper_positions.get(i - 1))
                .is_some_and(|(now, before)| (now - before).abs() > STILL_GRIPPER);
        !twist_at_rest(&s.twist) || commanded || moving
    };
    let (Some(first), Some(last)) = (
        (0..samples.len()).find(|&i| active(i)),
        (0..samples.len()).rfind(|&i| active(i)),
    ) else {
        return Vec::new();
    };
    let t0 = samples[first].t;
    samples[first..=last]
        .iter()
        .map(|s| TrajectorySample { t: s.t - t0, ..*s })
        .collect()
}

/// The rate the samples were recorded at, Hz (None for fewer than two, or no time between).
fn rate_of(samples: &[TrajectorySample]) -> Option<f64> {
    let span = samples.last()?.t - samples.first()?.t;
    (samples.len() >= 2 && span > 0.0).then(|| (samples.len() - 1) as f64 / span)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::ControlMode;

    /// A stale servo and a velocity job waiting for twists both read `WatchdogStop`: the
    /// job's kind tells a jog which one it may feed and which one it must leave alone.
    #[test]
    fn a_jog_feeds_velocity_jobs_and_leaves_other_running_jobs_alone() {
        let state = |kind, job_state| RobotState {
            mode: ControlMode::WatchdogStop,
            job_id: 3,
            job_kind: kind,
            job_state,
            ..RobotState::default()
        };
        let velocity = state(CommandKind::VelocityMode, JobState::Running);
        assert!(in_velocity_mode(&velocity) && !runs_another_job(&velocity));
        for kind in [
            CommandKind::StartServo,
            CommandKind::StartReplay,
            CommandKind::GoToPose,
        ] {
            let busy = state(kind, JobState::Running);
            assert!(
                !in_velocity_mode(&busy) && runs_another_job(&busy),
                "{kind:?}"
            );
            let ended = state(kind, JobState::Failed);
            assert!(
                !in_velocity_mode(&ended) && !runs_another_job(&ended),
                "{kind:?}"
            );
        }
        let idle = RobotState::default();
        assert!(!in_velocity_mode(&idle) && !runs_another_job(&idle));
    }

    fn sample(t: f64, vx: f64, gripper: f32) -> TrajectorySample {
        TrajectorySample {
            t,
            twist: [vx, 0.0, 0.0, 0.0, 0.0, 0.0],
            gripper,
        }
    }

    #[test]
    fn rest_at_either_end_is_trimmed_and_times_start_at_zero() {
        let samples: Vec<_> = (0..10)
            .map(|i| {
                let t = i as f64 * 0.002;
                match i {
                    3..=5 => sample(t, 0.05, 0.0),
                    // The gripper closing while still is part of the demo.
                    6 => sample(t, 0.0, 1.0),
                    7.. => sample(t, 0.0, 1.0),
                    _ => sample(t, 0.0, 0.0),
                }
            })
            .collect();
        // The gripper, told to close at sample 6, closes over samples 7 and 8.
        let measured = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 1.0, 1.0];
        let kept = trim_rest(&samples, &measured);
        assert_eq!(kept.len(), 6, "{kept:?}");
        assert_eq!(kept[0].t, 0.0);
        assert!((kept[5].t - 0.010).abs() < 1e-12);
        assert_eq!(kept[3].gripper, 1.0);
        assert!((rate_of(&kept).unwrap() - 500.0).abs() < 1e-6);
        // Without the measured opening, the demo ends at the command.
        assert_eq!(trim_rest(&samples, &[]).len(), 4);
    }

    #[test]
    fn a_recording_without_motion_or_gripper_change_keeps_nothing() {
        let still: Vec<_> = (0..5)
            .map(|i| sample(i as f64 * 0.002, 1e-4, 0.0))
            .collect();
        assert!(trim_rest(&still, &[0.0; 5]).is_empty());
        assert_eq!(rate_of(&[]), None);
        assert_eq!(rate_of(&still[..1]), None);
    }
}
