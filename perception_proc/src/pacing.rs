//! Which live frames are worth a forward pass while the servo moves the arm.
//!
//! Control turns each estimate into a target fixed in the world, and the arm takes a few
//! hundred milliseconds to get there (speed caps, gains). A frame captured before the arm has
//! made much of that move shows what the last frame showed, and its estimate asks for the
//! same target: a forward pass spent on nothing. In particular the frame after the first
//! estimate is captured while the arm is still at rest. So perception waits for the arm to
//! make [`PacingConfig::progress`] of the last move, but never so long that control goes
//! without a fresh estimate for [`PacingConfig::max_gap_ms`] (keep that below control's
//! `estimate_timeout_ms`, or control halts the arm in between).

use crate::pipeline::StepTiming;
use nalgebra::Isometry3;

/// Pacing settings (the `[perception]` keys `pacing`, `pacing_progress`, `pacing_max_gap_ms`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PacingConfig {
    /// Skip frames at all (false: every frame the camera sends is perceived).
    pub enabled: bool,
    /// Share of the last estimate's move, in translation and in rotation, the arm makes
    /// before the next frame is perceived.
    pub progress: f64,
    /// Longest time between two estimates perception aims for, milliseconds: a frame is
    /// perceived anyway when waiting for the next would publish its estimate later.
    pub max_gap_ms: f64,
}

impl Default for PacingConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            progress: 0.7,
            max_gap_ms: 350.0,
        }
    }
}

/// Moves below these are not worth waiting for (the next estimate may end the servo).
const SETTLED_M: f64 = 0.001;
const SETTLED_RAD: f64 = 0.5 * std::f64::consts::PI / 180.0;
/// Forward passes whose median time a pass is expected to take.
const PASS_HISTORY: usize = 8;

/// What a perceived frame's step cost, and what the next one is expected to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepCost {
    /// The step's time, seconds.
    pub took_s: f64,
    /// Forward passes it ran (`StepTiming::passes`).
    pub passes: u32,
    /// Forward passes the next step is expected to run (`Perception::next_passes`): a step
    /// that images the crop as well takes twice as long, and the wait before it is cut by as
    /// much, so that its estimate still comes within the gap.
    pub next_passes: u32,
}

impl StepCost {
    /// The cost of a step with `timing`, the next expected to run `next_passes` passes.
    pub fn of(timing: &StepTiming, next_passes: u32) -> Self {
        Self {
            took_s: timing.total_ms * 1e-3,
            passes: timing.passes,
            next_passes,
        }
    }
}

/// What the last perceived frame asked for.
#[derive(Debug, Clone, Copy)]
struct Asked {
    /// The camera pose its estimate asks for (world from camera).
    target: Isometry3<f64>,
    /// The size of that move from where the frame was captured (metres, radians).
    size: (f64, f64),
    /// When its estimate was published (the caller's clock, nanoseconds).
    published_ns: u64,
    /// How long the next step is expected to take, seconds.
    next_s: f64,
}

/// The pacing state of one servo: the last estimate's move and recent pass times.
#[derive(Debug, Clone)]
pub struct Pacing {
    cfg: PacingConfig,
    asked: Option<Asked>,
    passes_s: Vec<f64>,
}

impl Pacing {
    /// Pacing with `cfg`, nothing perceived yet.
    pub fn new(cfg: PacingConfig) -> Self {
        Self {
            cfg,
            asked: None,
            passes_s: Vec::with_capacity(PASS_HISTORY),
        }
    }

    /// Records a perceived frame: captured from `from`, its estimate's `camera_delta` (None
    /// when there was no valid estimate: the next frame is perceived), published at
    /// `published_ns` after a step that cost `cost`.
    pub fn perceived(
        &mut self,
        from: &Isometry3<f64>,
        camera_delta: Option<&Isometry3<f64>>,
        published_ns: u64,
        cost: StepCost,
    ) {
        if cost.passes > 0 {
            if self.passes_s.len() == PASS_HISTORY {
                self.passes_s.remove(0);
            }
            self.passes_s
                .push(cost.took_s.max(0.0) / f64::from(cost.passes));
        }
        let next_s = self.pass_s() * f64::from(cost.next_passes.max(1));
        self.asked = camera_delta.map(|delta| Asked {
            target: from * delta,
            size: size(delta),
            published_ns,
            next_s,
        });
    }

    /// Forgets the last move (a new goal, a new servo).
    pub fn reset(&mut self) {
        self.asked = None;
    }

    /// Whether a frame captured from `now_from` at `now_ns` is worth a forward pass.
    pub fn worth_perceiving(&self, now_from: &Isometry3<f64>, now_ns: u64) -> bool {
        let Some(asked) = self.asked.filter(|_| self.cfg.enabled) else {
            return true;
        };
        let waited_s = now_ns.saturating_sub(asked.published_ns) as f64 * 1e-9;
        if (waited_s + asked.next_s) * 1e3 >= self.cfg.max_gap_ms {
            return true;
        }
        let (asked_m, asked_rad) = asked.size;
        let (left_m, left_rad) = size(&(now_from.inverse() * asked.target));
        let keep = 1.0 - self.cfg.progress;
        let moving = |asked: f64, left: f64, settled: f64| asked > settled && left > keep * asked;
        !(moving(asked_m, left_m, SETTLED_M) || moving(asked_rad, left_rad, SETTLED_RAD))
    }

    /// The time a forward pass is expected to take: the median of the recent ones (0 before
    /// any).
    fn pass_s(&self) -> f64 {
        let mut s = self.passes_s.clone();
        s.sort_by(f64::total_cmp);
        s.get(s.len() / 2).copied().unwrap_or(0.0)
    }
}

/// Translation (metres) and rotation angle (radians) of a pose change.
fn size(delta: &Isometry3<f64>) -> (f64, f64) {
    (delta.translation.vector.norm(), delta.rotation.angle())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    const MS: u64 = 1_000_000;

    /// A move along x and a turn about z.
    fn moved(x: f64, yaw_deg: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()),
        )
    }

    /// A camera 0.4 m up, moved that much from x = 0.
    fn at(x: f64, yaw_deg: f64) -> Isometry3<f64> {
        Translation3::new(0.0, 0.0, 0.4) * moved(x, yaw_deg)
    }

    /// One pass of 200 ms, one expected next.
    const ONE_PASS: StepCost = StepCost {
        took_s: 0.2,
        passes: 1,
        next_passes: 1,
    };

    /// Pacing that waits for half of each move and aims for estimates within 400 ms.
    fn pacing() -> Pacing {
        Pacing::new(PacingConfig {
            enabled: true,
            progress: 0.5,
            max_gap_ms: 400.0,
        })
    }

    /// Perceived from x = 0 in one pass of 200 ms published at 200 ms, asking for `delta`.
    fn after(delta: Isometry3<f64>) -> Pacing {
        let mut p = pacing();
        p.perceived(&at(0.0, 0.0), Some(&delta), 200 * MS, ONE_PASS);
        p
    }

    #[test]
    fn the_first_frame_and_one_after_a_failure_are_perceived() {
        let mut p = pacing();
        assert!(p.worth_perceiving(&at(0.0, 0.0), 0));
        p.perceived(&at(0.0, 0.0), None, 200 * MS, ONE_PASS);
        assert!(p.worth_perceiving(&at(0.0, 0.0), 210 * MS));
    }

    #[test]
    fn a_frame_before_the_arm_has_made_half_the_move_is_skipped() {
        let p = after(moved(0.1, 0.0));
        assert!(
            !p.worth_perceiving(&at(0.0, 0.0), 210 * MS),
            "not moved yet"
        );
        assert!(
            !p.worth_perceiving(&at(0.04, 0.0), 250 * MS),
            "40 % of the way"
        );
        assert!(
            p.worth_perceiving(&at(0.06, 0.0), 250 * MS),
            "60 % of the way"
        );
    }

    #[test]
    fn translation_and_rotation_must_both_have_progressed() {
        let p = after(moved(0.01, 20.0));
        assert!(
            !p.worth_perceiving(&at(0.009, 5.0), 250 * MS),
            "turn left 75 %"
        );
        assert!(p.worth_perceiving(&at(0.009, 15.0), 250 * MS));
    }

    #[test]
    fn a_move_too_small_to_wait_for_is_perceived_at_once() {
        let p = after(moved(0.0005, 0.2));
        assert!(p.worth_perceiving(&at(0.0, 0.0), 210 * MS));
    }

    #[test]
    fn the_gap_between_estimates_stays_under_its_bound() {
        // 200 ms steps: a frame at 200 ms past the last estimate would publish at 400.
        let p = after(moved(0.1, 0.0));
        assert!(!p.worth_perceiving(&at(0.0, 0.0), 399 * MS));
        assert!(p.worth_perceiving(&at(0.0, 0.0), 400 * MS));
    }

    #[test]
    fn a_step_expected_to_image_the_crop_too_waits_less() {
        // Passes of 100 ms (a two-pass step of 200 ms), the next expected to run two: a
        // frame 200 ms past the last estimate would publish at 400.
        let mut p = pacing();
        let two = StepCost {
            took_s: 0.2,
            passes: 2,
            next_passes: 2,
        };
        p.perceived(&at(0.0, 0.0), Some(&moved(0.1, 0.0)), 200 * MS, two);
        assert!(!p.worth_perceiving(&at(0.0, 0.0), 399 * MS));
        assert!(p.worth_perceiving(&at(0.0, 0.0), 400 * MS));
    }

    #[test]
    fn disabled_pacing_perceives_every_frame() {
        let mut p = Pacing::new(PacingConfig {
            enabled: false,
            ..PacingConfig::default()
        });
        p.perceived(&at(0.0, 0.0), Some(&moved(0.1, 0.0)), 200 * MS, ONE_PASS);
        assert!(p.worth_perceiving(&at(0.0, 0.0), 210 * MS));
    }
}
