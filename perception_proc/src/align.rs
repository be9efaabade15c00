//! One alignment step: foreground patches of both views, best-buddy pairs, 3D lifting, RANSAC
//! rigid fit.
//!
//! Convention: with object points `P_b` in the bottleneck camera frame and `P_l` in the live
//! camera frame, the fit is `P_l = T * P_b`. `T` (`camera_delta`) is the pose of the
//! bottleneck camera in the live camera frame: moving the live camera by `T` (expressed in its
//! own frame, `world_from_live * T`) makes it see the scene as the bottleneck camera did.

use crate::geometry::{self, DepthMap, Plane, RgbdView, ViewError};
use crate::matching::{self, PatchPair};
use crate::model::Features;
use crate::preprocess::CropMap;
use crate::rigid::{self, Dof, FitError, RansacParams};
use crate::window::Foreground;
use nalgebra::{Isometry3, Point3, Unit, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use shm_types::EstimateStatus;

/// Which patches may be matched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ForegroundMode {
    /// Above the support plane (from depth).
    Depth,
    /// Saliency above the threshold.
    Saliency,
    /// Both.
    #[default]
    Both,
}

/// Alignment settings (the matching/fit part of `[perception]`).
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlignConfig {
    /// Which patches count as the object.
    pub foreground: ForegroundMode,
    /// Min-max normalised saliency a patch needs (modes `saliency`, `both`).
    pub saliency_threshold: f32,
    /// Height above the support plane a patch needs to be foreground, metres.
    pub min_height_m: f64,
    /// Pairs kept by the diversity selection (K).
    pub pairs: usize,
    /// RANSAC inlier distance in patch footprints (one patch's side on the object).
    pub ransac_threshold_patches: f64,
    /// RANSAC inlier distance in metres; overrides the footprint-relative value when set.
    pub ransac_threshold_m: Option<f64>,
    /// RANSAC hypotheses.
    pub ransac_iterations: usize,
    /// Inliers a valid fit needs (at least 3).
    pub min_inliers: usize,
    /// 4 (x, y, z, yaw about the world vertical) or 6 DOF.
    pub dof: Dof,
    /// Half-size of the depth median window, pixels.
    pub depth_window: usize,
    /// Seed of RANSAC and k-means (results are reproducible).
    pub seed: u64,
    /// Refine each live match below the patch grid (parabola through the similarity of the
    /// bottleneck descriptor to the live patch and its 4 neighbours).
    pub subpatch: bool,
    /// Log-binned descriptors (the reference recipe): the 3x3 neighbourhood of each patch
    /// plus 8 cells at offset 3 of a 3x3-pooled map, 17 x 384 dims; more context per match.
    pub log_binned: bool,
    /// Coarse to fine: once the coarse estimate is small, re-image a square crop around the
    /// bottleneck's object at the full input size in both views and align again (stage 1).
    pub refine: bool,
    /// When depth shows the table but nothing on it, raise the camera to this height above
    /// the table to widen the view ([`search`]); 0 turns the search off.
    pub search_height_m: f64,
}

impl Default for AlignConfig {
    fn default() -> Self {
        Self {
            foreground: ForegroundMode::Both,
            saliency_threshold: 0.05,
            min_height_m: 0.01,
            pairs: 32,
            ransac_threshold_patches: 1.0,
            ransac_threshold_m: None,
            ransac_iterations: 300,
            min_inliers: 3,
            dof: Dof::Four,
            depth_window: 2,
            seed: 7,
            subpatch: true,
            log_binned: true,
            refine: true,
            search_height_m: 0.65,
        }
    }
}

/// Why a view or an alignment failed; no transform is produced.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AlignError {
    /// The image is malformed.
    #[error(transparent)]
    View(#[from] ViewError),
    /// No patch has a depth reading.
    #[error("{0} image has no valid depth under any patch")]
    NoDepth(&'static str),
    /// No patch qualifies as foreground.
    #[error("{0} image has no foreground patch (nothing above the table / salient)")]
    NoForeground(&'static str),
    /// Too few correspondences.
    #[error("{found} best-buddy pairs between the views, {need} needed")]
    TooFewMatches {
        /// Pairs found.
        found: usize,
        /// Pairs needed.
        need: usize,
    },
    /// The rigid fit failed.
    #[error("rigid fit: {0}")]
    Fit(#[from] FitError),
}

impl AlignError {
    /// The shared-memory status this error reports.
    pub fn status(&self) -> EstimateStatus {
        match self {
            AlignError::TooFewMatches { .. }
            | AlignError::Fit(FitError::TooFewPairs { .. } | FitError::NoConsensus { .. }) => {
                EstimateStatus::TooFewMatches
            }
            _ => EstimateStatus::Degenerate,
        }
    }
}

/// A view ready for matching: features plus per-patch 3D points and foreground.
#[derive(Debug, Clone)]
pub struct PreparedView {
    /// Model output, as matched (log-binned when configured).
    pub features: Features,
    /// The model's own descriptor map, for the dense refinement (`dense`).
    pub dense: Features,
    /// Camera-frame point at each patch centre (None: no reliable depth).
    pub points: Vec<Option<Point3<f64>>>,
    /// Patches allowed in matching.
    pub mask: Vec<bool>,
    /// Support plane found in depth, if any.
    pub plane: Option<Plane>,
    /// World vertical in this camera's frame (the 4-DOF rotation axis).
    pub vertical: Unit<Vector3<f64>>,
    /// Side of one patch on the foreground, metres.
    pub patch_footprint_m: f64,
    /// The depth image, to lift refined (sub-patch) pixel positions.
    pub depth: DepthMap,
}

/// Cells of a log-binned descriptor (the patch's own cell is number 4).
const LOG_BINNED_CELLS: usize = 17;

/// Samples per patch side for the depth foreground test.
const SAMPLES: usize = 4;

/// Lifts patches to 3D and decides the foreground. `world_from_camera` (when known) gives
/// the vertical for 4-DOF fits; otherwise the optical axis is used (a top-down camera).
pub fn prepare_view(
    features: Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
    cfg: &AlignConfig,
    which: &'static str,
) -> Result<PreparedView, AlignError> {
    prepare_view_on(features, rgbd, world_from_camera, None, cfg, which)
}

/// [`prepare_view`] with the support plane already known (a crop of a view whose plane was
/// found in the whole frame: inside a tight crop the table may not dominate).
pub fn prepare_view_on(
    features: Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
    known_plane: Option<Plane>,
    cfg: &AlignConfig,
    which: &'static str,
) -> Result<PreparedView, AlignError> {
    rgbd.validate()?;
    let map = features.map;
    let grid = features.grid;
    let n = features.patches();
    let centres: Vec<(f64, f64)> = (0..n)
        .map(|i| map.patch_centre(i / grid, i % grid))
        .collect();
    let points: Vec<Option<Point3<f64>>> = centres
        .iter()
        .map(|&(u, v)| rgbd.point_near(u, v, cfg.depth_window))
        .collect();
    if points.iter().all(Option::is_none) {
        return Err(AlignError::NoDepth(which));
    }
    // Depth samples spread over each patch: the plane fit's input and the height test's.
    let step = map.patch_pixels() / SAMPLES as f64;
    let samples: Vec<Vec<Point3<f64>>> = centres
        .iter()
        .map(|&(u, v)| {
            let mut s = Vec::with_capacity(SAMPLES * SAMPLES);
            for j in 0..SAMPLES {
                for i in 0..SAMPLES {
                    let du = (i as f64 + 0.5 - SAMPLES as f64 / 2.0) * step;
                    let dv = (j as f64 + 0.5 - SAMPLES as f64 / 2.0) * step;
                    s.extend(rgbd.point_near(u + du, v + dv, 0));
                }
            }
            s
        })
        .collect();
    let all: Vec<Point3<f64>> = samples.iter().flatten().copied().collect();
    let median_z = median(all.iter().map(|p| p.z).collect()).unwrap_or(0.5);
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let plane_tol = (0.01 * median_z).max(0.004);
    let plane =
        known_plane.or_else(|| geometry::dominant_plane(&all, plane_tol, 150, 0.3, &mut rng));
    let above = |s: &Vec<Point3<f64>>| match &plane {
        Some(pl) => {
            let up = s.iter().filter(|p| pl.height(p) > cfg.min_height_m).count();
            !s.is_empty() && up * 2 >= s.len()
        }
        // No dominant plane: the object fills the view, every patch with depth counts.
        None => !s.is_empty(),
    };
    let mask: Vec<bool> = (0..n)
        .map(|i| {
            let depth_ok = above(&samples[i]);
            // A lean pass has no saliency: nothing is salient (its views use depth alone).
            let salient = || {
                features
                    .saliency
                    .get(i)
                    .is_some_and(|&s| s > cfg.saliency_threshold)
            };
            let fg = match cfg.foreground {
                ForegroundMode::Depth => depth_ok,
                ForegroundMode::Saliency => salient(),
                ForegroundMode::Both => depth_ok && salient(),
            };
            fg && points[i].is_some()
        })
        .collect();
    if !mask.iter().any(|&m| m) {
        return Err(AlignError::NoForeground(which));
    }
    let dense = features.clone();
    let features = if cfg.log_binned {
        // Only foreground patches and their neighbours (read by the sub-patch refinement)
        // are ever compared: build those.
        matching::log_binned(&features, &dilate(&mask, grid))
    } else {
        features
    };
    let fg_z = median(
        points
            .iter()
            .zip(&mask)
            .filter(|(_, m)| **m)
            .filter_map(|(p, _)| p.map(|p| p.z))
            .collect(),
    )
    .unwrap_or(median_z);
    let vertical = world_from_camera
        .map(|t| t.rotation.inverse() * Vector3::z_axis())
        .unwrap_or_else(Vector3::z_axis);
    Ok(PreparedView {
        patch_footprint_m: map.patch_pixels() * fg_z / rgbd.intrinsics.fx,
        features,
        dense,
        points,
        mask,
        plane,
        vertical,
        depth: rgbd.depth_map(),
    })
}

/// The square crop, re-imaged at `view`'s input size, that holds its foreground with a
/// margin: `margin` times the foreground's larger extent (never smaller than `min_side`
/// frame pixels), centred on it and moved inside the `width x height` frame. None without
/// a foreground, or when the crop would not be finer than the whole view.
pub fn object_window(
    view: &PreparedView,
    width: usize,
    height: usize,
    margin: f64,
    min_side: f64,
) -> Option<CropMap> {
    let map = view.features.map;
    let grid = view.features.grid;
    let half = map.patch_pixels() / 2.0;
    let (mut lo, mut hi) = (
        (f64::INFINITY, f64::INFINITY),
        (f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    for i in (0..view.mask.len()).filter(|&i| view.mask[i]) {
        let (u, v) = map.patch_centre(i / grid, i % grid);
        lo = (lo.0.min(u - half), lo.1.min(v - half));
        hi = (hi.0.max(u + half), hi.1.max(v + half));
    }
    if !lo.0.is_finite() {
        return None;
    }
    let side = ((hi.0 - lo.0).max(hi.1 - lo.1) * margin).max(min_side);
    if side >= map.side() as f64 * 0.9 {
        return None;
    }
    let centre = ((lo.0 + hi.0) / 2.0, (lo.1 + hi.1) / 2.0);
    let side_px = side.round() as usize;
    Some(CropMap::window(
        width,
        height,
        (centre.0 - side / 2.0).round() as i64,
        (centre.1 - side / 2.0).round() as i64,
        side_px,
        map.size,
    ))
}

/// `mask` grown by one patch in the 8 directions.
fn dilate(mask: &[bool], grid: usize) -> Vec<bool> {
    let g = grid as i64;
    (0..mask.len())
        .map(|i| {
            let (r, c) = ((i / grid) as i64, (i % grid) as i64);
            (-1..=1).any(|dr| {
                (-1..=1).any(|dc| {
                    let (rr, cc) = (r + dr, c + dc);
                    rr >= 0 && cc >= 0 && rr < g && cc < g && mask[(rr * g + cc) as usize]
                })
            })
        })
        .collect()
}

/// Median (upper for an even count); None when empty.
pub(crate) fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    v.select_nth_unstable_by(mid, f64::total_cmp);
    Some(v[mid])
}

/// A matched pair that entered the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitPair {
    /// The patch pair.
    pub pair: PatchPair,
    /// Bottleneck point.
    pub bottleneck: Point3<f64>,
    /// Live point.
    pub live: Point3<f64>,
    /// Whether RANSAC kept it.
    pub inlier: bool,
}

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
    pub dense: Option<crate::dense::DenseFit>,
    /// The photometric refinement's result (stage 3: the same object, pixel-aligned).
    pub photometric: Option<crate::photometric::PhotoFit>,
    /// The object-level correction applied after the refinement (see [`with_shape`]).
    pub shape: Option<ShapeCue>,
}

/// What the object-level cue changed in a refined estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeCue {
    /// How far the centroids moved the estimate's object centre, metres.
    pub shift_m: f64,
    /// The yaw correction the outlines made (None: the yaw is DINO's).
    pub turn: Option<YawTurn>,
}

/// A yaw correction from the outlines.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YawTurn {
    /// The correction, degrees.
    pub deg: f64,
    /// The outlines' feature that made it.
    pub by: TurnCue,
}

/// Which feature of the two outlines turned the estimate, with what says how sure it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TurnCue {
    /// The handles' openings; cells of the smaller.
    Handles { cells: usize },
    /// The major axes; the less elongated outline's ratio of principal spreads.
    Axes { elongation: f64 },
    /// The bodies' mirror axes; the smaller contrast ([`geometry::Mirror::contrast`]).
    Mirrors { contrast: f64 },
}

impl ShapeCue {
    /// How sure a dense estimate on another object of the class is when this cue fixed its
    /// yaw (None: it fixed none, and the matching figures stand). Its patches match parts
    /// that look alike, not the same spots, so the matching figures say little; the pose
    /// comes from depth instead, the centroids giving the object's frame.
    pub fn yaw_confidence(&self) -> Option<f32> {
        let turn = self.turn?;
        let ramp = |value: f64, zero: f64, full: f64| {
            ((value - zero) / (full - zero).max(1e-12)).clamp(0.0, 1.0) as f32
        };
        Some(match turn.by {
            // A mug: its handle fixes its yaw whatever DINO's matches say (they carry no
            // turn between drawings of round bodies), as surely as the smaller opening is
            // well sampled.
            TurnCue::Handles { cells } => ramp(
                cells as f64,
                crate::opening::HANDLE_MIN_CELLS as f64,
                HANDLE_SURE_CELLS as f64,
            ),
            // The major axes, with the dense fit choosing the axis's direction: as sure as
            // the outlines are elongated and the dense fit's own yaw agrees with the axes.
            TurnCue::Axes { elongation } => {
                let axis = ramp(elongation, SHAPE_MIN_ELONGATION, SHAPE_SURE_ELONGATION);
                let agree = 1.0 - (turn.deg.abs() - SHAPE_AGREE_DEG) / SHAPE_AGREE_DEG;
                axis.min(agree.clamp(0.0, 1.0) as f32)
            }
            // An apple: like a handle, the stem's side fixes the direction whatever DINO
            // says; as sure as both bodies single their axes out.
            TurnCue::Mirrors { contrast } => {
                ramp(contrast, MIRROR_MIN_CONTRAST, MIRROR_SURE_CONTRAST)
            }
        })
    }
}

/// Both outlines must be at least this elongated for their major axes to fix the yaw.
pub const SHAPE_MIN_ELONGATION: f64 = 1.2;
/// The bodies' mirror axes may correct DINO's yaw by at most this (degrees). DINO's turn
/// between two drawings of a round class wanders by up to about 20°; further off is a wrong
/// axis.
pub const SHAPE_MAX_MIRROR_TURN_DEG: f64 = 40.0;
/// Contrast ([`geometry::Mirror::contrast`]) below which a mirror axis fixes nothing; an
/// apple's body scores 0.10-0.13, a disc's sampling noise a few hundredths.
pub const MIRROR_MIN_CONTRAST: f64 = 0.04;
/// Contrast at which a mirror axis fixes the yaw for certain.
pub const MIRROR_SURE_CONTRAST: f64 = 0.08;
/// The axes may correct DINO's yaw by at most this (degrees): a larger disagreement is a
/// wrong axis (a near-round outline) or a wrong match, and neither is trusted.
pub const SHAPE_MAX_AXIS_TURN_DEG: f64 = 12.0;

/// The handles' openings may correct DINO's yaw by at most this (degrees). A handle has a
/// direction, so no half-turn ambiguity limits it; the gate only keeps a wrong opening (the
/// body's, the view's) from turning the arm far.
pub const SHAPE_MAX_HANDLE_TURN_DEG: f64 = 60.0;
/// Opening cells at which a handle fixes the yaw for certain; confidence ramps up to full
/// from [`crate::opening::HANDLE_MIN_CELLS`].
pub const HANDLE_SURE_CELLS: usize = 24;

/// An estimate `delta` (`P_live = delta * P_bottleneck`) corrected by the objects' outlines:
/// the yaw snapped to the handles' openings when both outlines enclose one (within
/// [`SHAPE_MAX_HANDLE_TURN_DEG`] of `delta`), else to the major axes when both are elongated
/// and agree with `delta` to [`SHAPE_MAX_AXIS_TURN_DEG`], else, when neither encloses a
/// handle, to the bodies' mirror axes (within [`SHAPE_MAX_MIRROR_TURN_DEG`]); then the
/// translation that maps the bottleneck centroid onto the live one. Patch matches on another
/// object of the class land on parts that look alike, not on the same spots, so their 3D fit
/// wanders by millimetres to centimetres; the centroid of all object points does not.
pub fn with_shape(
    delta: &Isometry3<f64>,
    bottleneck: &geometry::Shape,
    live: &geometry::Shape,
    vertical: &Unit<Vector3<f64>>,
) -> (Isometry3<f64>, ShapeCue) {
    let v = vertical.into_inner();
    // Signed angle about the vertical from where `delta` puts the bottleneck's direction `b`
    // to the live direction `l`.
    let turn_between = |b: &Vector3<f64>, l: &Vector3<f64>| {
        let predicted = delta.rotation * b;
        let p = predicted - v * v.dot(&predicted);
        v.dot(&p.cross(l)).atan2(p.dot(l)).to_degrees()
    };
    let within =
        |deg: f64, max: f64, by: TurnCue| (deg.abs() <= max).then_some(YawTurn { deg, by });
    let turn = match (bottleneck.handle, live.handle) {
        (Some(b), Some(l)) => within(
            turn_between(&b.direction, &l.direction),
            SHAPE_MAX_HANDLE_TURN_DEG,
            TurnCue::Handles {
                cells: b.cells.min(l.cells),
            },
        ),
        _ if bottleneck.elongation >= SHAPE_MIN_ELONGATION
            && live.elongation >= SHAPE_MIN_ELONGATION =>
        {
            // Folded to [-90°, 90°): an axis has no direction.
            let folded = (turn_between(&bottleneck.axis, &live.axis) + 90.0).rem_euclid(180.0);
            within(
                folded - 90.0,
                SHAPE_MAX_AXIS_TURN_DEG,
                TurnCue::Axes {
                    elongation: bottleneck.elongation.min(live.elongation),
                },
            )
        }
        // With one handle unseen the object is still a mug, whose body's mirror axis is no
        // frame of its own: the mugs' differ by 5° where their handles differ by 33°.
        (None, None) => match (bottleneck.mirror, live.mirror) {
            (Some(b), Some(l)) => within(
                turn_between(&b.direction, &l.direction),
                SHAPE_MAX_MIRROR_TURN_DEG,
                TurnCue::Mirrors {
                    contrast: b.contrast.min(l.contrast),
                },
            ),
            _ => None,
        },
        _ => None,
    };
    let rotation = match turn {
        Some(t) => {
            nalgebra::UnitQuaternion::from_axis_angle(vertical, t.deg.to_radians()) * delta.rotation
        }
        None => delta.rotation,
    };
    let translation = live.centroid.coords - rotation * bottleneck.centroid.coords;
    let corrected = Isometry3::from_parts(translation.into(), rotation);
    let shift_m = (corrected * bottleneck.centroid - delta * bottleneck.centroid).norm();
    (corrected, ShapeCue { shift_m, turn })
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

/// Elongation at which an outline's major axis fixes the yaw for certain: the snap starts at
/// [`SHAPE_MIN_ELONGATION`] and confidence in it ramps up to full here.
pub const SHAPE_SURE_ELONGATION: f64 = 1.25;
/// The dense fit's yaw and the axes' agree for certain within this (degrees); confidence
/// falls to zero at twice it.
pub const SHAPE_AGREE_DEG: f64 = 2.0;

/// Inliers at which a fit's support counts as full: fewer scale the confidence down, since
/// a handful of consistent pairs can agree by chance on a coarse grid.
pub const FULL_SUPPORT_INLIERS: usize = 12;

impl Alignment {
    /// Confidence in [0, 1]. Matching stages: the inlier fraction, scaled down when fewer
    /// than [`FULL_SUPPORT_INLIERS`] pairs support the fit; the dense stage caps it by the
    /// share of samples that agree at its solution; the photometric stage (accepted only
    /// when pixels agree) reports the aligned intensities' correlation; a dense estimate
    /// whose yaw the outlines fixed, [`ShapeCue::yaw_confidence`].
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
        match &self.dense {
            Some(d) => matched.min(d.agreement as f32),
            None => matched,
        }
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

/// Aligns the live view to the bottleneck view: [`correspond`] then [`fit`].
pub fn align(
    bottleneck: &PreparedView,
    live: &PreparedView,
    cfg: &AlignConfig,
) -> Result<Alignment, AlignError> {
    let matches = correspond(bottleneck, live, cfg)?;
    fit(bottleneck, live, &matches, cfg)
}

/// Correspondences between two views: the best buddies and the diverse subset kept.
#[derive(Debug, Clone, PartialEq)]
pub struct Matches {
    /// Best-buddy pairs before the selection.
    pub candidates: usize,
    /// The selected pairs (both patches have a 3D point).
    pub chosen: Vec<PatchPair>,
}

/// Best buddies over the foreground patches, then the diversity selection down to K.
pub fn correspond(
    bottleneck: &PreparedView,
    live: &PreparedView,
    cfg: &AlignConfig,
) -> Result<Matches, AlignError> {
    let need = cfg.min_inliers.max(3);
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let candidates = matching::best_buddies(
        &bottleneck.features,
        &bottleneck.mask,
        &live.features,
        &live.mask,
    );
    if candidates.len() < need {
        return Err(AlignError::TooFewMatches {
            found: candidates.len(),
            need,
        });
    }
    let dim = bottleneck.features.dim;
    let part = if cfg.log_binned {
        let raw = dim / LOG_BINNED_CELLS;
        4 * raw..5 * raw
    } else {
        0..dim
    };
    let chosen = matching::diverse(
        &candidates,
        &bottleneck.features,
        &live.features,
        cfg.pairs,
        part,
        &mut rng,
    );
    // The masks only admit patches with a point; the filter keeps that promise explicit.
    let chosen = chosen
        .into_iter()
        .filter(|p| bottleneck.points[p.a].is_some() && live.points[p.b].is_some())
        .collect();
    Ok(Matches {
        candidates: candidates.len(),
        chosen,
    })
}

/// Lifts the chosen pairs to 3D and fits `P_live = T * P_bottleneck` robustly.
pub fn fit(
    bottleneck: &PreparedView,
    live: &PreparedView,
    matches: &Matches,
    cfg: &AlignConfig,
) -> Result<Alignment, AlignError> {
    let need = cfg.min_inliers.max(3);
    let mut rng = StdRng::seed_from_u64(cfg.seed ^ 0x9e37_79b9);
    let (src, dst): (Vec<Point3<f64>>, Vec<Point3<f64>>) = matches
        .chosen
        .iter()
        .filter_map(|p| {
            let live_point = if cfg.subpatch {
                refined_point(bottleneck, live, p, cfg.depth_window).or(live.points[p.b])
            } else {
                live.points[p.b]
            };
            Some((bottleneck.points[p.a]?, live_point?))
        })
        .unzip();
    let threshold_m = cfg
        .ransac_threshold_m
        .unwrap_or(cfg.ransac_threshold_patches * live.patch_footprint_m);
    let params = RansacParams {
        threshold_m,
        iterations: cfg.ransac_iterations,
        min_inliers: need,
    };
    let fit = rigid::ransac(&src, &dst, cfg.dof, &live.vertical, &params, &mut rng)?;
    let pairs = matches
        .chosen
        .iter()
        .zip(src.iter().zip(&dst))
        .zip(&fit.inliers)
        .map(|((pair, (s, d)), &inlier)| FitPair {
            pair: *pair,
            bottleneck: *s,
            live: *d,
            inlier,
        })
        .collect();
    Ok(Alignment {
        camera_delta: fit.transform,
        residual_m: fit.residual_m,
        inliers: fit.inlier_count(),
        candidates: matches.candidates,
        pairs,
        threshold_m,
        stage: 0,
        dense: None,
        photometric: None,
        shape: None,
    })
}

/// Sub-patch offset of a peak from similarities at -1, 0, +1: the vertex of the parabola
/// through them, `(l - r) / (2 (l - 2c + r))`, positive towards the larger right neighbour,
/// within half a patch.
pub(crate) fn parabola_peak(left: Option<f32>, centre: f32, right: Option<f32>) -> f64 {
    match (left, right) {
        (Some(l), Some(r)) => {
            let curvature = l - 2.0 * centre + r;
            if curvature < -1e-6 {
                (0.5 * (l - r) / curvature).clamp(-0.5, 0.5) as f64
            } else {
                0.0
            }
        }
        _ => 0.0,
    }
}

/// The live point where the bottleneck patch's descriptor peaks, below the patch grid.
fn refined_point(
    bottleneck: &PreparedView,
    live: &PreparedView,
    pair: &PatchPair,
    window: usize,
) -> Option<Point3<f64>> {
    let f = &live.features;
    let g = f.grid as i64;
    let d = bottleneck.features.descriptor(pair.a);
    let sim = |r: i64, c: i64| -> Option<f32> {
        (r >= 0 && c >= 0 && r < g && c < g).then(|| {
            let e = f.descriptor((r * g + c) as usize);
            d.iter().zip(e).map(|(x, y)| x * y).sum()
        })
    };
    let (r, c) = ((pair.b / f.grid) as i64, (pair.b % f.grid) as i64);
    let centre = sim(r, c)?;
    let dr = parabola_peak(sim(r - 1, c), centre, sim(r + 1, c));
    let dc = parabola_peak(sim(r, c - 1), centre, sim(r, c + 1));
    let (u, v) = f.map.patch_point(r as f64 + dr, c as f64 + dc);
    live.depth.point_near(u, v, window)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn shape(centroid: Point3<f64>, axis_deg: f64, elongation: f64) -> geometry::Shape {
        let a = axis_deg.to_radians();
        geometry::Shape {
            centroid,
            axis: Unit::new_normalize(Vector3::new(a.cos(), a.sin(), 0.0)),
            elongation,
            pixels: 1000,
            border_pixels: 0,
            handle: None,
            mirror: None,
        }
    }

    /// A round outline without a handle whose mirror axis points `up_deg` from the camera's x.
    fn apple(centroid: Point3<f64>, up_deg: f64, contrast: f64) -> geometry::Shape {
        let a = up_deg.to_radians();
        geometry::Shape {
            mirror: Some(geometry::Mirror {
                direction: Unit::new_normalize(Vector3::new(a.cos(), a.sin(), 0.0)),
                contrast,
            }),
            ..shape(centroid, 0.0, 1.05)
        }
    }

    /// A round outline whose handle opening lies `handle_deg` from the camera's x.
    fn mug(centroid: Point3<f64>, handle_deg: f64, cells: usize) -> geometry::Shape {
        let a = handle_deg.to_radians();
        geometry::Shape {
            handle: Some(geometry::Handle {
                direction: Unit::new_normalize(Vector3::new(a.cos(), a.sin(), 0.0)),
                cells,
            }),
            ..shape(centroid, 0.0, 1.05)
        }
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

    /// A DINO yaw 3° short of the outlines' is snapped to them, the translation maps the
    /// centroids; a round outline or a far-off axis leaves the yaw alone.
    #[test]
    fn shape_cue_fixes_translation_and_the_yaw_of_elongated_objects() {
        let vertical = Vector3::z_axis();
        let b = shape(Point3::new(0.01, -0.02, 0.3), 10.0, 1.5);
        let l = shape(Point3::new(0.03, 0.01, 0.3), 10.0 + 8.0 + 180.0, 1.5);
        let delta = Isometry3::new(
            Vector3::new(0.01, 0.0, 0.0),
            Vector3::z() * 5f64.to_radians(),
        );
        let (t, cue) = with_shape(&delta, &b, &l, &vertical);
        assert!((t.rotation.angle().to_degrees() - 8.0).abs() < 1e-9);
        let turn = cue.turn.unwrap();
        assert!((turn.deg - 3.0).abs() < 1e-9, "{turn:?}");
        assert_eq!(turn.by, TurnCue::Axes { elongation: 1.5 });
        assert!((t * b.centroid - l.centroid).norm() < 1e-12);
        assert!(cue.shift_m > 0.005);
        let round = shape(l.centroid, 40.0, 1.05);
        let (t, cue) = with_shape(&delta, &b, &round, &vertical);
        assert_eq!(cue.turn, None);
        assert!((t.rotation.angle().to_degrees() - 5.0).abs() < 1e-9);
        assert!((t * b.centroid - l.centroid).norm() < 1e-12);
        let far = shape(l.centroid, 10.0 + 5.0 + 30.0, 1.5);
        assert_eq!(with_shape(&delta, &b, &far, &vertical).1.turn, None);
    }

    /// Handles fix the yaw of round outlines through the full circle, not folded like an
    /// axis, and win over a near-round outline's axis; one far off DINO's turn is not used.
    #[test]
    fn shape_cue_fixes_the_yaw_of_round_objects_by_their_handles() {
        let vertical = Vector3::z_axis();
        let delta = Isometry3::new(Vector3::zeros(), Vector3::z() * 5f64.to_radians());
        let b = mug(Point3::new(0.0, 0.0, 0.3), 170.0, 40);
        let l = mug(Point3::new(0.02, 0.0, 0.3), -160.0, 30);
        let (t, cue) = with_shape(&delta, &b, &l, &vertical);
        let turn = cue.turn.unwrap();
        assert!((turn.deg - 25.0).abs() < 1e-9, "{cue:?}");
        assert_eq!(turn.by, TurnCue::Handles { cells: 30 });
        assert!((t.rotation.angle().to_degrees() - 30.0).abs() < 1e-9);
        assert!((t * b.centroid - l.centroid).norm() < 1e-12);
        let far = mug(l.centroid, 170.0 + 5.0 + 70.0, 30);
        let (t, cue) = with_shape(&delta, &b, &far, &vertical);
        assert_eq!(cue.turn, None);
        assert!((t.rotation.angle().to_degrees() - 5.0).abs() < 1e-9);
        let plain = shape(l.centroid, 0.0, 1.05);
        assert_eq!(with_shape(&delta, &b, &plain, &vertical).1.turn, None);
    }

    /// Round outlines without handles turn by their mirror axes, through the full circle;
    /// one far off DINO's turn is not used, and neither is a mirror axis when one outline
    /// encloses a handle (a mug whose other handle went unseen).
    #[test]
    fn shape_cue_fixes_the_yaw_of_round_objects_by_their_mirror_axes() {
        let vertical = Vector3::z_axis();
        let delta = Isometry3::new(Vector3::zeros(), Vector3::z() * (-10f64).to_radians());
        let b = apple(Point3::new(0.0, 0.0, 0.3), 175.0, 0.12);
        let l = apple(Point3::new(0.01, 0.02, 0.3), -170.0, 0.09);
        let (t, cue) = with_shape(&delta, &b, &l, &vertical);
        let turn = cue.turn.unwrap();
        assert!((turn.deg - 25.0).abs() < 1e-9, "{cue:?}");
        assert_eq!(turn.by, TurnCue::Mirrors { contrast: 0.09 });
        assert!((t.rotation.angle().to_degrees() - 15.0).abs() < 1e-9);
        assert!((t * b.centroid - l.centroid).norm() < 1e-12);
        let far = apple(l.centroid, 175.0 - 10.0 + 50.0, 0.12);
        assert_eq!(with_shape(&delta, &b, &far, &vertical).1.turn, None);
        let half_mug = geometry::Shape {
            handle: mug(l.centroid, 0.0, 30).handle,
            ..l
        };
        assert_eq!(with_shape(&delta, &b, &half_mug, &vertical).1.turn, None);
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
            dense: Some(dense),
            photometric: None,
            shape: None,
        };
        assert!(
            (a.confidence() - 0.5).abs() < 1e-6,
            "inlier fraction, capped"
        );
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
            cells: crate::opening::HANDLE_MIN_CELLS,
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

    #[test]
    fn parabola_peak_points_to_the_larger_neighbour() {
        assert!((parabola_peak(Some(0.0), 1.0, Some(0.5)) - 1.0 / 6.0).abs() < 1e-6);
        assert!(parabola_peak(Some(0.5), 1.0, Some(0.0)) < 0.0);
        assert_eq!(parabola_peak(Some(0.2), 1.0, Some(0.2)), 0.0);
        assert_eq!(parabola_peak(None, 1.0, Some(0.9)), 0.0);
        // A flat or inverted neighbourhood is no peak: no shift.
        assert_eq!(parabola_peak(Some(1.0), 1.0, Some(1.0)), 0.0);
    }
}
