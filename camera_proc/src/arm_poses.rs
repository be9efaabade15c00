//! The arm's poses as the camera process keeps them: every robot state's pose by its
//! `Captured` stamp, so a frame is labelled with the pose at its own capture stamp
//! (`[camera] pose_at = "capture"`), not with the newest state (`"latest"`), which on
//! hardware is newer by the camera's latency.

use crate::source::RobotView;
use motion::pose_history::{Lookup, PoseHistory, Stamped};
use nalgebra::Isometry3;
use serde::Deserialize;
use shm_types::{Pose, RgbdFrame, RobotState, Stage};

/// Poses kept: two seconds of a 1 kHz loop, more than any camera's latency.
pub const CAPACITY: usize = 2048;

/// How far past the newest pose a capture stamp may lie and still get it: a few control
/// periods, the next state not yet received.
pub const HOLD_NS: u64 = 20_000_000;

/// Which pose labels a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PoseAt {
    /// The arm's pose at the frame's capture stamp, interpolated from the history.
    #[default]
    Capture,
    /// The newest robot state when the frame is published (the behaviour before the
    /// history; kept to measure what it costs).
    Latest,
}

/// How a frame got its pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Label {
    /// Interpolated at its capture stamp.
    AtCapture,
    /// The newest state (by configuration).
    Latest,
    /// No robot state yet: the source's own pose is kept.
    NoState,
    /// The capture stamp lies outside the history (older than kept, or newer than the
    /// newest state by more than [`HOLD_NS`]): the newest state is used, and the camera's
    /// heartbeat says so.
    OutsideHistory,
}

/// The robot states seen so far.
#[derive(Debug, Clone)]
pub struct ArmPoses {
    history: PoseHistory,
    latest: Option<RobotView>,
}

impl Default for ArmPoses {
    fn default() -> Self {
        Self::new()
    }
}

impl ArmPoses {
    /// Nothing seen yet.
    pub fn new() -> Self {
        Self {
            history: PoseHistory::new(CAPACITY, HOLD_NS),
            latest: None,
        }
    }

    /// The newest state's view.
    pub fn latest(&self) -> Option<&RobotView> {
        self.latest.as_ref()
    }

    /// Takes one robot state; a non-finite pose is refused (`false`) and not kept.
    pub fn take(&mut self, state: &RobotState) -> bool {
        if !(state.world_from_ee.is_finite() && state.ee_from_camera.is_finite()) {
            return false;
        }
        let view = RobotView {
            world_from_ee: state.world_from_ee.to_isometry(),
            ee_from_camera: state.ee_from_camera.to_isometry(),
            seq: state.trace.seq,
        };
        let stamp = state
            .trace
            .at(Stage::Captured)
            .or(state.trace.at(Stage::Published));
        if let Some(stamp_ns) = stamp {
            let sample = Stamped {
                stamp_ns,
                pose: view.world_from_ee,
                seq: view.seq,
            };
            // A state repeating the newest measurement's stamp (a ROS 2 arm's pose arrives
            // at its own rate, control publishes every cycle) adds nothing. Stamps going
            // backwards are a new producer's states: the old ones say nothing of this arm.
            let repeated = self
                .history
                .newest()
                .is_some_and(|n| n.stamp_ns == stamp_ns);
            if !repeated && !self.history.push(sample) {
                self.history.clear();
                self.history.push(sample);
            }
        }
        self.latest = Some(view);
        true
    }

    /// The arm as it was at `stamp_ns`, the newest extrinsic with it; the newest state when
    /// the history does not reach that far.
    pub fn view_at(&self, stamp_ns: u64) -> Option<RobotView> {
        let latest = self.latest?;
        Some(match self.history.at(stamp_ns) {
            found @ (Lookup::Interpolated { .. } | Lookup::Held(_)) => RobotView {
                world_from_ee: found.pose().unwrap_or(latest.world_from_ee),
                seq: found.seq().unwrap_or(latest.seq),
                ..latest
            },
            Lookup::TooOld | Lookup::TooNew => latest,
        })
    }

    /// Writes the pose that `pose_at` asks for into `frame` (from its `Captured` stamp).
    pub fn label(&self, frame: &mut RgbdFrame, pose_at: PoseAt) -> Label {
        let Some(latest) = self.latest else {
            return Label::NoState;
        };
        let (view, label) = match (pose_at, frame.trace.at(Stage::Captured)) {
            (PoseAt::Latest, _) => (latest, Label::Latest),
            (PoseAt::Capture, None) => (latest, Label::OutsideHistory),
            (PoseAt::Capture, Some(stamp)) => match self.history.at(stamp) {
                Lookup::Interpolated { pose, seq } => {
                    (with_pose(latest, pose, seq), Label::AtCapture)
                }
                Lookup::Held(s) => (with_pose(latest, s.pose, s.seq), Label::AtCapture),
                Lookup::TooOld | Lookup::TooNew => (latest, Label::OutsideHistory),
            },
        };
        frame.world_from_ee = Pose::from(&view.world_from_ee);
        frame.world_from_camera = Pose::from(&view.world_from_camera());
        frame.robot_state_seq = view.seq;
        label
    }
}

fn with_pose(view: RobotView, world_from_ee: Isometry3<f64>, seq: u64) -> RobotView {
    RobotView {
        world_from_ee,
        seq,
        ..view
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use motion::geometry::pose_from_xyz_rpy_deg;

    fn state(seq: u64, stamp_ns: u64, x: f64) -> RobotState {
        let mut s = RobotState::default();
        s.trace.seq = seq;
        s.trace.stamps_ns[Stage::Captured as usize] = stamp_ns;
        s.world_from_ee = Pose::from(&pose_from_xyz_rpy_deg([x, 0.0, 0.4], [180.0, 0.0, 0.0]));
        s.ee_from_camera = Pose::from(&Isometry3::translation(0.0, 0.06, 0.0));
        s
    }

    fn frame_captured_at(stamp_ns: u64) -> Box<RgbdFrame> {
        let mut slot = Box::<RgbdFrame>::new_zeroed();
        let frame = RgbdFrame::init_in_place(&mut slot, 1);
        frame.trace.stamps_ns[Stage::Captured as usize] = stamp_ns;
        // SAFETY: zeroed memory is a valid frame and its header was written above.
        unsafe { slot.assume_init() }
    }

    #[test]
    fn a_frame_gets_the_pose_at_its_capture_stamp_not_the_newest() {
        let mut arm = ArmPoses::new();
        // The arm moves 0.1 m/s along x, one state every 2 ms for 100 ms.
        for i in 0..=50u64 {
            assert!(arm.take(&state(
                i + 1,
                1_000_000_000 + i * 2_000_000,
                i as f64 * 0.0002
            )));
        }
        // Captured 45 ms before the newest state (a camera's latency), between two states.
        let mut frame = frame_captured_at(1_000_000_000 + 55_000_000);
        assert_eq!(arm.label(&mut frame, PoseAt::Capture), Label::AtCapture);
        let x = frame.world_from_ee.to_isometry().translation.x;
        assert!((x - 0.0055).abs() < 1e-9, "{x}");
        let cam = frame.world_from_camera.to_isometry();
        assert!((cam.translation.x - 0.0055).abs() < 1e-9);
        assert_eq!(frame.robot_state_seq, 29);
        // The newest state instead is 4.5 mm further on.
        assert_eq!(arm.label(&mut frame, PoseAt::Latest), Label::Latest);
        let x = frame.world_from_ee.to_isometry().translation.x;
        assert!((x - 0.01).abs() < 1e-9, "{x}");
    }

    #[test]
    fn states_repeating_a_measurement_keep_the_history() {
        let mut arm = ArmPoses::new();
        // Control publishes every 2 ms; the pose it read was measured only every 4 ms.
        for i in 0..=50u64 {
            let measured = 1_000_000_000 + (i / 2) * 4_000_000;
            assert!(arm.take(&state(i + 1, measured, (i / 2) as f64 * 0.0004)));
        }
        let mut frame = frame_captured_at(1_000_000_000 + 42_000_000);
        assert_eq!(arm.label(&mut frame, PoseAt::Capture), Label::AtCapture);
        let x = frame.world_from_ee.to_isometry().translation.x;
        assert!((x - 0.0042).abs() < 1e-9, "{x}");
    }

    #[test]
    fn a_stamp_outside_the_history_falls_back_to_the_newest_and_says_so() {
        let mut arm = ArmPoses::new();
        let mut frame = frame_captured_at(5);
        assert_eq!(arm.label(&mut frame, PoseAt::Capture), Label::NoState);
        arm.take(&state(1, 1_000, 0.0));
        arm.take(&state(2, 2_000, 0.1));
        assert_eq!(
            arm.label(&mut frame, PoseAt::Capture),
            Label::OutsideHistory
        );
        assert_eq!(frame.robot_state_seq, 2);
        let mut late = frame_captured_at(2_000 + HOLD_NS + 1);
        assert_eq!(arm.label(&mut late, PoseAt::Capture), Label::OutsideHistory);
        // A restarted producer (stamps going back) starts the history over.
        arm.take(&state(1, 1_500, 0.2));
        let mut frame = frame_captured_at(1_500);
        assert_eq!(arm.label(&mut frame, PoseAt::Capture), Label::AtCapture);
        let x = frame.world_from_ee.to_isometry().translation.x;
        assert!((x - 0.2).abs() < 1e-12, "{x}");
    }

    #[test]
    fn a_non_finite_state_is_refused() {
        let mut arm = ArmPoses::new();
        let mut s = state(1, 1_000, 0.0);
        s.world_from_ee.translation[0] = f64::NAN;
        assert!(!arm.take(&s));
        assert!(arm.latest().is_none());
    }
}
