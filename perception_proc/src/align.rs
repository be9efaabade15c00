//! The estimate ([`Alignment`]): how the camera must move, from which stage, how sure, and
//! what shared memory carries of it; with the moves made from depth alone ([`seek`],
//! [`search`]) and the whole-view alignment of two prepared views ([`align`]).
//!
//! Convention: with object points `P_b` in the bottleneck camera frame and `P_l` in the live
//! camera frame, the fit is `P_l = T * P_b`. `T` (`camera_delta`) is the pose of the
//! bottleneck camera in the live camera frame: moving the live camera by `T` (expressed in its
//! own frame, `world_from_live * T`) makes it see the scene as the bottleneck camera did.

use crate::coarse::{self, CoarseFit, FitPair};
use crate::cues::ShapeCue;
use crate::dense::DenseFit;
use crate::geometry::Plane;
use crate::photometric::PhotoFit;
use crate::view::{AlignConfig, AlignError, PreparedView};
use crate::window::Foreground;
use crate::yaw_check::YawVerdict;
use nalgebra::{Isometry3, Point3, Vector3};
use shm_types::{AlignmentEstimate, EstimateStatus, Pose};

/// One alignment result.
#[derive(Debug, Clone, PartialEq)]
pub struct Alignment {
    /// Pose of the bottleneck camera in the live camera frame (see the module doc).
    pub camera_delta: Isometry3<f64>,
    /// Mean 3D distance of the inlier pairs after the fit, metres.
    pub residual_m: f64,
    /// Inlier count.
    pub inliers: usize,
    /// Best-buddy pairs before the diversity selection.
    pub candidates: usize,
    /// The pairs that entered the fit.
    pub pairs: Vec<FitPair>,
    /// RANSAC threshold used, metres.
    pub threshold_m: f64,
    /// 0: patch matching over the whole frame (without pairs: a [`seek`] towards an object
    /// the frame's edge cuts off, or a [`search`] for one out of view); 1: the same on a crop
    /// around the object,
    /// re-imaged at the full input size (see `pipeline`); 2: refined further by the dense
    /// feature-metric stage (`dense`), whose figures are in `dense`; 3: then by the
    /// photometric stage (`photometric`, same object only).
    pub stage: u32,
    /// The dense refinement's result (stage 2).
    pub dense: Option<DenseFit>,
    /// The photometric refinement's result (stage 3: the same object, pixel-aligned).
    pub photometric: Option<PhotoFit>,
    /// The object-level correction applied after the refinement (see [`crate::cues::with_shape`]).
    pub shape: Option<ShapeCue>,
    /// The yaw check's verdict on a refined estimate ([`crate::yaw_check`]), when it ran.
    pub yaw: Option<YawVerdict>,
    /// How far the photometric stage moved from this estimate, frame pixels, when it ran
    /// and went past its limit: the object's own pixels agree best well away from the pose
    /// the features give, so that pose is in doubt ([`CONTRADICTED_CONFIDENCE`]).
    pub contradicted_px: Option<f64>,
}

impl From<CoarseFit> for Alignment {
    /// A coarse fit as a stage-0 estimate, not yet refined.
    fn from(fit: CoarseFit) -> Self {
        Alignment {
            camera_delta: fit.camera_delta,
            residual_m: fit.residual_m,
            inliers: fit.inliers,
            candidates: fit.candidates,
            pairs: fit.pairs,
            threshold_m: fit.threshold_m,
            stage: 0,
            dense: None,
            photometric: None,
            shape: None,
            yaw: None,
            contradicted_px: None,
        }
    }
}

impl From<&Alignment> for AlignmentEstimate {
    /// The valid estimate shared memory carries for `a`; the trace, the goal and the capture
    /// pose are the caller's to fill in.
    fn from(a: &Alignment) -> Self {
        AlignmentEstimate {
            status: EstimateStatus::Valid,
            camera_delta: Pose::from(&a.camera_delta),
            residual_m: a.residual_m as f32,
            inliers: a.inliers as u32,
            pairs: a.pairs.len() as u32,
            // Only refined, confident estimates may end the servo (control.servo.converge_*).
            stage: a.stage,
            confidence: a.confidence(),
            ..AlignmentEstimate::default()
        }
    }
}

/// The estimate shared memory carries for one frame's result: the alignment's, or for a
/// failure its status and no transform (no transform leaves perception without a Valid
/// status). The trace, the goal and the capture pose are the caller's to fill in.
pub fn estimate_of(result: Result<&Alignment, EstimateStatus>) -> AlignmentEstimate {
    match result {
        Ok(a) => AlignmentEstimate::from(a),
        Err(status) => AlignmentEstimate {
            status,
            camera_delta: Pose::IDENTITY,
            ..AlignmentEstimate::default()
        },
    }
}

/// A move towards an object the frame's edge cuts off, from depth alone: the translation
/// along the live support plane that carries the bottleneck's foreground centroid onto the
/// live one (no rotation, no pairs, confidence 0, stage 0).
///
/// Too little of such an object is in view for patches to match, and without an estimate
/// the servo never moves. The visible part's centroid lies towards the image centre from the
/// object's, so the move falls short and brings more of the object into view, until
/// matching takes over. The component along the plane's normal is left out: a partial
/// view's centroid says nothing reliable about the height.
pub fn seek(bottleneck: &Foreground, live: &Foreground) -> Alignment {
    let offset = live.centroid - bottleneck.centroid;
    let normal = live.plane.normal.into_inner();
    let along_plane = offset - normal * normal.dot(&offset);
    // A direction more than a target: the next frames steer on, and a long move would be
    // taken for an outlier (`control.servo.max_correction_m`).
    Alignment {
        camera_delta: Isometry3::translation(along_plane.x, along_plane.y, along_plane.z),
        ..seek_move()
    }
    .shortened(SEEK_MAX_STEP_M)
}

/// Longest move one seek asks for, metres.
pub const SEEK_MAX_STEP_M: f64 = 0.15;

/// Longest camera move one matched estimate asks for, metres. An object far from the demo's
/// start pose (found from the search height, say) asks for more than control takes from one
/// estimate (`control.servo.max_correction_m`, 0.3 m by default, an outlier filter); shortened
/// along its own direction, the arm closes on it in steps that each new frame checks.
pub const MATCH_MAX_STEP_M: f64 = 0.25;

/// A move from depth alone, not from matches: no pairs, stage 0, so never a convergence.
fn seek_move() -> Alignment {
    Alignment {
        camera_delta: Isometry3::identity(),
        residual_m: 0.0,
        inliers: 0,
        candidates: 0,
        pairs: Vec::new(),
        threshold_m: 0.0,
        stage: 0,
        dense: None,
        photometric: None,
        shape: None,
        yaw: None,
        contradicted_px: None,
    }
}

/// A search for an object the view does not show: the camera straight up from the table
/// (`plane`, the live camera's frame) to `height_m` above it, which widens the view on the
/// table in the ratio of the two heights (stage 0, no pairs, confidence 0). None when
/// the camera is already within [`SEARCH_REACHED_M`] of that height, so that a search that
/// found nothing ends in invalid estimates (and the servo's `blind` rule) instead of going on.
///
/// The demo's start pose sees the object where the demo left it; a move of the object by
/// more than about the view's half-width (20 cm at the start height) leaves it wholly out
/// of view, and neither matching nor [`seek`] has anything to go on.
pub fn search(plane: &Plane, height_m: f64) -> Option<Alignment> {
    let now = plane.d;
    let rise = height_m - now;
    if !(now > 0.0 && rise > SEARCH_REACHED_M) {
        return None;
    }
    // The goal camera lies `rise` further from the table: P_live = P_goal + rise * normal.
    let up = plane.normal.into_inner() * rise;
    Some(Alignment {
        camera_delta: Isometry3::translation(up.x, up.y, up.z),
        ..seek_move()
    })
}

/// Within this of the search height, metres, the camera counts as there.
pub const SEARCH_REACHED_M: f64 = 0.02;

/// The most confidence an estimate the photometric stage contradicted
/// ([`Alignment::contradicted_px`]) keeps: under the servo's claim gate, so it still moves
/// the arm but never ends a servo. Measured (`perception_proc/tests/turned_claims.rs`): an
/// orange turned 23 degrees on the spot, read by the dense stage as 4 degrees at confidence
/// 0.84; the photometric stage started there moved 25 px, past its 15, towards the truth.
/// Started at the truth, it stays there.
pub const CONTRADICTED_CONFIDENCE: f32 = 0.5;

/// Inliers at which a fit's support counts as full: fewer scale the confidence down, since
/// a handful of consistent pairs can agree by chance on a coarse grid.
pub const FULL_SUPPORT_INLIERS: usize = 12;

impl Alignment {
    /// Confidence in [0, 1]. Matching stages: the inlier fraction, scaled down when fewer
    /// than [`FULL_SUPPORT_INLIERS`] pairs support the fit; the dense stage caps it by the
    /// share of samples that agree at its solution; the photometric stage (accepted only
    /// when pixels agree) reports the aligned intensities' correlation; a dense estimate
    /// whose yaw the outlines fixed, [`ShapeCue::yaw_confidence`]. The matching figures
    /// count for at most [`CONTRADICTED_CONFIDENCE`] when the photometric stage
    /// contradicted them.
    pub fn confidence(&self) -> f32 {
        if self.pairs.is_empty() {
            return 0.0;
        }
        let fraction = self.inliers as f32 / self.pairs.len() as f32;
        let support = (self.inliers as f32 / FULL_SUPPORT_INLIERS as f32).min(1.0);
        let matched = fraction * support;
        if let Some(p) = &self.photometric {
            return p.zncc.clamp(0.0, 1.0) as f32;
        }
        if self.dense.is_some()
            && let Some(sure) = self.shape.as_ref().and_then(ShapeCue::yaw_confidence)
        {
            return sure;
        }
        let fitted = match &self.dense {
            Some(d) => matched.min(d.agreement as f32),
            None => matched,
        };
        // The features' own figure only: a yaw the outlines or the yaw check fixed is
        // theirs to vouch for, and another object's pixels never agree anyway.
        let fitted = match self.contradicted_px {
            Some(_) => fitted.min(CONTRADICTED_CONFIDENCE),
            None => fitted,
        };
        // Another object of the class: its patches match parts that look alike, so the
        // matching figures stay low however right the pose. The whole circle's DINO
        // agreement singling this yaw out says the estimate is in the right basin, and only
        // the outlines' centroids (`shape`) fix its translation: matches of look-alike parts
        // leave it centimetres off (closed-loop bench, two hammers: 21-23 mm).
        match self.yaw.as_ref().and_then(YawVerdict::confidence) {
            Some(sure) if self.dense.is_some() && self.shape.is_some() => sure.max(fitted),
            _ => fitted,
        }
    }

    /// This estimate turned by the yaw check's `deg`: the live crop's content turned by `deg`
    /// (image coordinates: clockwise on screen) matches the bottleneck's, so the live object
    /// stands turned by that about its centre; the turn is made about `vertical` through the
    /// object's centre, the mean of the bottleneck crop's `points` under `mask` moved by the
    /// estimate.
    pub fn turn_about_object(
        &mut self,
        points: &[Option<Point3<f64>>],
        mask: &[bool],
        vertical: &nalgebra::Unit<Vector3<f64>>,
        deg: f64,
    ) {
        let object: Vec<Vector3<f64>> = (points.iter().zip(mask))
            .filter_map(|(p, &m)| p.filter(|_| m).map(|p| p.coords))
            .collect();
        if object.is_empty() {
            return;
        }
        let mean = object.iter().sum::<Vector3<f64>>() / object.len() as f64;
        let centre = self.camera_delta * Point3::from(mean);
        // The optical axis points down at the table: a clockwise turn on screen is a turn by
        // -deg about the world's up.
        let turn = nalgebra::UnitQuaternion::from_axis_angle(vertical, -deg.to_radians());
        let about = Isometry3::from_parts(centre.coords.into(), turn)
            * Isometry3::translation(-centre.x, -centre.y, -centre.z);
        self.camera_delta = about * self.camera_delta;
    }

    /// This estimate with the camera's move shortened to at most `max_m` metres along its
    /// own direction, the turn kept: a step towards the goal, not the goal.
    pub fn shortened(mut self, max_m: f64) -> Self {
        let t = &mut self.camera_delta.translation.vector;
        let norm = t.norm();
        if norm > max_m {
            *t *= max_m / norm;
        }
        self
    }

    /// How far the estimate moves the object: (displacement of the inliers' bottleneck
    /// centroid in metres, rotation angle in radians).
    pub fn motion_size(&self) -> (f64, f64) {
        let inl: Vec<&FitPair> = self.pairs.iter().filter(|p| p.inlier).collect();
        let centre = if inl.is_empty() {
            Point3::origin()
        } else {
            Point3::from(
                inl.iter()
                    .map(|p| p.bottleneck.coords)
                    .sum::<Vector3<f64>>()
                    / inl.len() as f64,
            )
        };
        (
            (self.camera_delta * centre - centre).norm(),
            self.camera_delta.rotation.angle(),
        )
    }
}

/// Aligns the live view to the bottleneck view: [`coarse::correspond`] then
/// [`coarse::fit`], as a stage-0 estimate.
pub fn align(
    bottleneck: &PreparedView,
    live: &PreparedView,
    cfg: &AlignConfig,
) -> Result<Alignment, AlignError> {
    let matches = coarse::correspond(bottleneck, live, cfg)?;
    Ok(coarse::fit(bottleneck, live, &matches, cfg)?.into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cues::{
        HANDLE_SURE_CELLS, MIRROR_MIN_CONTRAST, MIRROR_SURE_CONTRAST, TurnCue, YawTurn,
    };
    use crate::matching::PatchPair;
    use nalgebra::{Translation3, Unit, UnitQuaternion};

    /// Shared memory carries the estimate's move, figures and stage, marked valid.
    #[test]
    fn an_alignment_becomes_a_valid_estimate_with_its_figures() {
        let a = Alignment {
            camera_delta: Isometry3::translation(0.01, -0.02, 0.03),
            residual_m: 0.002,
            inliers: 5,
            stage: 2,
            ..seek_move()
        };
        let est = AlignmentEstimate::from(&a);
        assert_eq!(est.status, EstimateStatus::Valid);
        assert_eq!(est.camera_delta, Pose::from(&a.camera_delta));
        assert_eq!((est.inliers, est.pairs, est.stage), (5, 0, 2));
        assert_eq!((est.residual_m, est.confidence), (0.002, a.confidence()));
    }

    /// A long matched move becomes a step of [`MATCH_MAX_STEP_M`] in the same direction with
    /// the same turn; a short one is left as it is.
    #[test]
    fn a_long_move_is_shortened_to_a_step_along_it_and_keeps_its_turn() {
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3);
        let with = |x: f64, y: f64, z: f64| Alignment {
            camera_delta: Isometry3::from_parts(Translation3::new(x, y, z), turn),
            ..seek_move()
        };
        let far = with(0.3, -0.2, 0.24).shortened(MATCH_MAX_STEP_M);
        let t = far.camera_delta.translation.vector;
        assert!((t.norm() - MATCH_MAX_STEP_M).abs() < 1e-12, "{t:?}");
        assert!((t.normalize() - Vector3::new(0.3, -0.2, 0.24).normalize()).norm() < 1e-12);
        assert_eq!(far.camera_delta.rotation, turn);
        let near = with(0.1, 0.05, 0.0);
        assert_eq!(
            near.clone().shortened(MATCH_MAX_STEP_M).camera_delta,
            near.camera_delta
        );
    }

    /// A seek moves along the table towards the live foreground, at most
    /// [`SEEK_MAX_STEP_M`] at a time; the height difference is left alone.
    #[test]
    fn seek_moves_along_the_table_and_at_most_its_step() {
        let plane = Plane {
            normal: -Vector3::z_axis(),
            d: 0.43,
        };
        let at = |x: f64, y: f64, z: f64| Foreground {
            plane,
            centre_px: (0.0, 0.0),
            centroid: Point3::new(x, y, z),
            samples: 100,
            at_edge: true,
        };
        let near = seek(&at(0.0, 0.0, 0.40), &at(0.05, -0.02, 0.35));
        let t = near.camera_delta.translation.vector;
        assert!((t - Vector3::new(0.05, -0.02, 0.0)).norm() < 1e-12, "{t:?}");
        assert_eq!((near.stage, near.confidence()), (0, 0.0));
        let far = seek(&at(0.0, 0.0, 0.40), &at(0.3, 0.4, 0.40));
        let t = far.camera_delta.translation.vector;
        assert!((t.norm() - SEEK_MAX_STEP_M).abs() < 1e-12, "{t:?}");
        assert!((t.normalize() - Vector3::new(0.6, 0.8, 0.0)).norm() < 1e-12);
    }

    /// A search raises the camera along the table's normal to the search height, tilted
    /// table or not, and stops once there (or with no sensible plane).
    #[test]
    fn search_rises_to_the_height_and_then_stops() {
        let tilted = Unit::new_normalize(Vector3::new(0.1, 0.0, -1.0));
        let plane = Plane {
            normal: tilted,
            d: 0.43,
        };
        let a = search(&plane, 0.65).expect("a search from 0.43 m");
        assert_eq!((a.stage, a.confidence(), a.pairs.len()), (0, 0.0, 0));
        // The goal camera's origin, in the live frame, is 0.22 m further from the table.
        let goal = a.camera_delta * Point3::origin();
        assert!((plane.height(&goal) - 0.65).abs() < 1e-12, "{goal:?}");
        assert!(
            (goal.coords.cross(&tilted)).norm() < 1e-12,
            "not along the normal"
        );
        for d in [0.64, 0.7, 0.0, -0.2] {
            assert_eq!(
                search(&Plane { normal: tilted, d }, 0.65).map(|a| a.stage),
                None
            );
        }
        assert!(search(&plane, 0.0).is_none(), "0 turns the search off");
    }

    /// A dense estimate on another object: only an outline axis that fixed the yaw makes it
    /// sure, by how elongated the outlines are; round outlines leave the matching figures.
    #[test]
    fn confidence_of_a_shape_fixed_estimate_follows_elongation() {
        let pair = FitPair {
            pair: PatchPair {
                a: 0,
                b: 0,
                similarity: 0.9,
                saliency: 0.5,
            },
            bottleneck: Point3::origin(),
            live: Point3::origin(),
            inlier: true,
        };
        let mut pairs = vec![pair; 24];
        pairs[12..].iter_mut().for_each(|p| p.inlier = false);
        let dense = crate::dense::DenseFit {
            camera_delta: Isometry3::identity(),
            warp: (0.0, 0.0, 0.0),
            samples: 40,
            agreement: 0.8,
            min_eigen: 0.1,
            residual_m: 0.001,
            iterations: 5,
        };
        let mut a = Alignment {
            camera_delta: Isometry3::identity(),
            residual_m: 0.001,
            inliers: 12,
            candidates: 30,
            pairs,
            threshold_m: 0.02,
            stage: 2,
            dense: Some(dense.clone()),
            photometric: None,
            shape: None,
            yaw: None,
            contradicted_px: None,
        };
        assert!(
            (a.confidence() - 0.5).abs() < 1e-6,
            "inlier fraction, capped"
        );
        // Every pair an inlier and the dense samples agreeing: sure, unless the pixels'
        // own fit moved far off it.
        let sure = Alignment {
            pairs: vec![pair; 24],
            inliers: 24,
            dense: Some(crate::dense::DenseFit {
                agreement: 0.95,
                ..dense.clone()
            }),
            ..a.clone()
        };
        assert!((sure.confidence() - 0.95).abs() < 1e-6);
        let doubted = Alignment {
            contradicted_px: Some(20.0),
            ..sure
        };
        assert_eq!(doubted.confidence(), CONTRADICTED_CONFIDENCE);
        let cue = |axis: Option<f64>, elongation| ShapeCue {
            shift_m: 0.004,
            turn: axis.map(|deg| YawTurn {
                deg,
                by: TurnCue::Axes { elongation },
            }),
        };
        a.shape = Some(cue(None, 1.05));
        assert!(
            (a.confidence() - 0.5).abs() < 1e-6,
            "a round outline fixes no yaw"
        );
        a.shape = Some(cue(Some(2.0), 1.40));
        assert_eq!(a.confidence(), 1.0);
        a.shape = Some(cue(Some(2.0), 1.22));
        assert!((a.confidence() - 0.4).abs() < 1e-3, "{}", a.confidence());
        a.shape = Some(cue(Some(-3.0), 1.40));
        assert!(
            (a.confidence() - 0.5).abs() < 1e-3,
            "the axes and DINO disagree by 3°"
        );
        // Handles: sure once the smaller opening is well sampled, whatever DINO's turn.
        let turned = |by| ShapeCue {
            shift_m: 0.004,
            turn: Some(YawTurn { deg: 20.0, by }),
        };
        a.shape = Some(turned(TurnCue::Handles {
            cells: HANDLE_SURE_CELLS,
        }));
        assert_eq!(a.confidence(), 1.0);
        a.shape = Some(turned(TurnCue::Handles {
            cells: crate::cues::opening::HANDLE_MIN_CELLS,
        }));
        assert_eq!(a.confidence(), 0.0);
        // Mirror axes: likewise, as clearly as the bodies single them out.
        for (contrast, sure) in [
            (MIRROR_SURE_CONTRAST, 1.0),
            (0.06, 0.5),
            (MIRROR_MIN_CONTRAST, 0.0),
        ] {
            a.shape = Some(turned(TurnCue::Mirrors { contrast }));
            assert!((a.confidence() - sure).abs() < 1e-6, "{contrast}");
        }
    }
}
