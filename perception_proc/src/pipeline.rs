//! The whole perception step without IPC: a model session, bottleneck views (with their
//! features cached on disk), and `step` = one live frame -> CLS embedding + alignment.
//!
//! Coarse to fine: the whole-frame estimate (stage 0) moves the arm; once it says the object
//! is within [`RefineConfig::below_m`] / [`RefineConfig::below_deg`], a second forward pass images the live
//! frame through the bottleneck crop's window (the same frame pixels, so both crops share
//! one scale and patches map back exactly), then matching (1), dense (2) and photometric (3)
//! stages refine it. Each stage that fails leaves the previous one's estimate; only refined
//! stages may end the servo (control's `converge_min_stage`).

use crate::align::{self, Alignment};
use crate::coarse;
use crate::components::CellMask;
use crate::crop_follow::{CROP_FOLLOW_FRAMES, CROP_FOLLOW_MAX_TURN_DEG, CropFollow};
use crate::cues;
use crate::dense::{self, DenseParams};
use crate::geometry::RgbdView;
use crate::model::{Dino, DinoOptions, FeatureTiming, Features, ModelError};
use crate::photometric::{self, PhotoParams};
use crate::pick::{self, PickMemo};
use crate::preprocess::CropMap;
use crate::rigid::{Dof, FitError};
use crate::view::{self, AlignConfig, AlignError, PreparedView};
use crate::window::{self, Foreground, Sight};
use crate::yaw_check::{self, TURNS_DEG, YawMemo, YawVerdict};
use nalgebra::Isometry3;
use shm_types::EstimateStatus;
use shm_types::RgbdImage;
use std::path::PathBuf;
use std::time::Instant;

/// File stem of the bottleneck observation inside a demo folder (`shm_types::rgbd`'s format:
/// `bottleneck.rgb.png`, `bottleneck.depth.png`, `bottleneck.json`).
pub const BOTTLENECK_STEM: &str = "bottleneck";

mod bottleneck;
pub use bottleneck::Bottleneck;

/// Why a perception step failed.
#[derive(Debug, thiserror::Error)]
pub enum PerceptionError {
    /// The model failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The alignment failed.
    #[error(transparent)]
    Align(#[from] AlignError),
    /// The bottleneck folder is unusable.
    #[error("bottleneck in `{dir}`: {reason}")]
    Bottleneck {
        /// Demo folder.
        dir: PathBuf,
        /// Why.
        reason: String,
    },
}

impl PerceptionError {
    /// The shared-memory status for this failure.
    pub fn status(&self) -> EstimateStatus {
        match self {
            PerceptionError::Align(e) => e.status(),
            PerceptionError::Model(_) => EstimateStatus::InferenceFailed,
            PerceptionError::Bottleneck { .. } => EstimateStatus::NoGoal,
        }
    }
}

/// Borrows an owned RGB-D image as a view.
pub fn view_of(image: &RgbdImage) -> RgbdView<'_> {
    RgbdView {
        width: image.width as usize,
        height: image.height as usize,
        rgb: &image.rgb,
        depth: &image.depth,
        depth_scale: image.depth_scale,
        intrinsics: image.intrinsics,
    }
}

/// Per-stage timings of one step, milliseconds.
#[derive(Debug, Clone, Copy, Default)]
pub struct StepTiming {
    /// Resize + normalisation.
    pub preprocess_ms: f64,
    /// Model run.
    pub inference_ms: f64,
    /// Lifting, foreground, best buddies, diversity.
    pub matching_ms: f64,
    /// RANSAC rigid fit.
    pub fit_ms: f64,
    /// Refinement stage (crop forward pass, matching, fit); 0 when it did not run.
    pub refine_ms: f64,
    /// Choosing the object among several (its crop passes included); 0 with one.
    pub pick_ms: f64,
    /// Forward passes the step ran (whole frame, crop, or both).
    pub passes: u32,
    /// Whole step.
    pub total_ms: f64,
}

/// Output of one live frame.
#[derive(Debug)]
pub struct StepOutput {
    /// L2-normalised CLS embedding (None if the model failed).
    pub cls: Option<Vec<f32>>,
    /// The alignment, or why there is none.
    pub alignment: Result<Alignment, PerceptionError>,
    /// Timings.
    pub timing: StepTiming,
}

pub use crate::view::CROP_MARGIN;
/// Smallest crop side in model-input pixels' worth of frame pixels (1: one frame pixel per
/// model pixel; finer crops only upsample).
const MIN_CROP_SCALE: f64 = 1.0;
/// A coarse estimate this many times the refinement's gates leaves a next frame that stays
/// coarse ([`Perception::next_passes`]). Coarse estimates of a far object fall short, and the
/// arm makes most of the move before pacing lets the next frame through: in the closed-loop
/// bench, estimates of 40-75 mm (two to four times the gate) were often followed by a frame
/// that handed over to the refinement.
const FAR_FROM_REFINING: f64 = 4.0;
/// Default: the refinement runs when the coarse estimate moves the object less than this,
/// metres (`perception.refine_below_mm`).
pub const REFINE_BELOW_M: f64 = 0.02;
/// ... and turns it by less than this, degrees (the coarse dead zone hides about 10;
/// `perception.refine_below_deg`).
pub const REFINE_BELOW_DEG: f64 = 15.0;

/// When the refinement takes over and what it must show to be kept (the `[perception]`
/// keys `max_stage`, `refine_below_mm`, `refine_below_deg`, `refine_min_inliers`,
/// `dense_step_tol_patches`, `dense_min_eigen`, `photometric_min_zncc`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineConfig {
    /// Highest stage that may run: 0 coarse only, 1 crop re-imaged, 2 dense, 3 photometric.
    pub max_stage: u8,
    /// The refinement runs when the coarse estimate moves the object less than this, metres.
    pub below_m: f64,
    /// ... and turns it by less than this, degrees.
    pub below_deg: f64,
    /// Crop inliers a stage-1 estimate needs to count as refined.
    pub min_inliers: usize,
    /// Dense feature-metric stage settings.
    pub dense: DenseParams,
    /// Photometric stage settings.
    pub photo: PhotoParams,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            max_stage: 3,
            below_m: REFINE_BELOW_M,
            below_deg: REFINE_BELOW_DEG,
            min_inliers: align::FULL_SUPPORT_INLIERS,
            dense: DenseParams::default(),
            photo: PhotoParams::default(),
        }
    }
}

/// Model session plus alignment settings.
pub struct Perception {
    dino: Dino,
    /// Alignment settings.
    pub config: AlignConfig,
    /// Refinement stages and gates.
    pub refine: RefineConfig,
    /// Correct refined estimates that are not pixel-aligned (stage < 3) by the objects'
    /// outlines from depth ([`cues::with_shape`]): centroid for translation, major axis for
    /// the yaw of elongated objects.
    pub shape_cue: bool,
    /// Check the yaw of refined estimates that are not pixel-aligned against the whole
    /// circle by DINO agreement ([`yaw_check`]): a wrong basin is turned out of, a verified
    /// yaw lends the estimate its confidence.
    pub yaw_check: bool,
    /// Pick the demonstrated object out of several above the table ([`pick`]); off, every
    /// stage reads all that stands above the table as one object (as before components).
    pub pick_objects: bool,
    /// The last check, reused while the camera stays where it was.
    yaw_memo: Option<YawMemo>,
    /// What the last refined estimate leaves for the next frame to image only the crop.
    follow: Option<CropFollow>,
    /// The last estimate's stage and motion size (metres, radians), for [`Self::next_passes`].
    last: Option<(u32, (f64, f64))>,
    /// The live object last chosen among several ([`pick`]), for the frames after it.
    pick_memo: Option<PickMemo>,
    /// This step's live object when the frame shows several (its patches and outline are
    /// the only ones read); None with one, where the whole foreground is the object.
    live_object: Option<CellMask>,
}

impl Perception {
    /// Opens the model (first use fetches and prepares it).
    pub fn new(options: DinoOptions, config: AlignConfig) -> Result<Self, PerceptionError> {
        Ok(Self {
            dino: Dino::new(options)?,
            config,
            refine: RefineConfig::default(),
            shape_cue: true,
            pick_objects: true,
            yaw_check: false,
            yaw_memo: None,
            follow: None,
            last: None,
            pick_memo: None,
            live_object: None,
        })
    }

    /// Forward passes the next step towards the same goal is expected to run: 1 for a
    /// crop-only step (the last estimate was refined and small enough to follow) or for a
    /// whole frame that stays coarse (the last estimate was coarse and more than
    /// `FAR_FROM_REFINING` times the refinement's gates), else 2: a whole frame that may
    /// image the crop too. Pacing budgets its wait by it.
    pub fn next_passes(&self) -> u32 {
        let below = |(m, rad): (f64, f64), below_m: f64, below_deg: f64| {
            m < below_m && rad.to_degrees() < below_deg
        };
        let (gate_m, gate_deg) = (self.refine.below_m, self.refine.below_deg);
        let follow_deg = CROP_FOLLOW_MAX_TURN_DEG.max(gate_deg);
        let far = FAR_FROM_REFINING;
        match (&self.follow, self.last) {
            (Some(f), _)
                if f.frames < CROP_FOLLOW_FRAMES
                    && below(f.last.motion_size(), gate_m, follow_deg) =>
            {
                1
            }
            (_, Some((0, motion))) if !below(motion, far * gate_m, far * gate_deg) => 1,
            (_, None) => 1,
            _ => 2,
        }
    }

    /// Forgets what the last steps leave for the next (the crop followed, the live object
    /// picked, the yaw check's memo): the next step starts afresh, as towards a new goal
    /// from a new view.
    pub fn forget(&mut self) {
        self.yaw_memo = None;
        self.follow = None;
        self.last = None;
        self.pick_memo = None;
        self.live_object = None;
    }

    /// The live object the last step read, when its frame showed several (None: the whole
    /// foreground was the object).
    pub fn live_object(&self) -> Option<&CellMask> {
        self.live_object.as_ref()
    }

    /// The model session.
    pub fn dino(&mut self) -> &mut Dino {
        &mut self.dino
    }

    /// First 8 bytes of the prepared model's sha256, big-endian (the embeddings' model tag).
    pub fn model_tag(&self) -> u64 {
        let sha = &self.dino.model().sha256;
        sha.get(..16)
            .and_then(|h| u64::from_str_radix(h, 16).ok())
            .unwrap_or(0)
    }

    /// Features of an image's coarse window (the largest square, on the object when depth
    /// shows one: [`window::coarse_window`]), with timings.
    pub fn features(
        &mut self,
        view: &RgbdView<'_>,
    ) -> Result<(Features, FeatureTiming), PerceptionError> {
        let foreground = self.foreground(view);
        self.features_on(view, foreground.as_ref())
    }

    fn features_on(
        &mut self,
        view: &RgbdView<'_>,
        foreground: Option<&Foreground>,
    ) -> Result<(Features, FeatureTiming), PerceptionError> {
        let map = self.window_on(view, foreground);
        Ok(self
            .dino
            .features_in(view.rgb, view.width, view.height, map)?)
    }

    /// What depth shows above the table in `view` (the foreground of [`window::sight`]).
    pub fn foreground(&self, view: &RgbdView<'_>) -> Option<Foreground> {
        self.sight(view).foreground
    }

    /// The table and what stands on it in `view` ([`window::sight`]).
    pub fn sight(&self, view: &RgbdView<'_>) -> Sight {
        window::sight(view, self.config.min_height_m, self.config.seed)
    }

    /// The window [`Self::features`] images.
    pub fn coarse_window(&self, view: &RgbdView<'_>) -> CropMap {
        self.window_on(view, self.foreground(view).as_ref())
    }

    fn window_on(&self, view: &RgbdView<'_>, foreground: Option<&Foreground>) -> CropMap {
        let o = self.dino.options();
        window::coarse_window(view, foreground, o.input_size).with_stride(o.frame_stride)
    }

    /// One live frame: a forward pass, then (with a bottleneck) the alignment.
    pub fn step(
        &mut self,
        bottleneck: Option<&Bottleneck>,
        live: &RgbdView<'_>,
        world_from_camera: Option<&Isometry3<f64>>,
    ) -> StepOutput {
        let out = self.step_inner(bottleneck, live, world_from_camera);
        if out.alignment.is_err() {
            // The next frame chooses among the objects afresh.
            self.pick_memo = None;
        }
        self.last = out
            .alignment
            .as_ref()
            .ok()
            .map(|a| (a.stage, a.motion_size()));
        out
    }

    fn step_inner(
        &mut self,
        bottleneck: Option<&Bottleneck>,
        live: &RgbdView<'_>,
        world_from_camera: Option<&Isometry3<f64>>,
    ) -> StepOutput {
        let t0 = Instant::now();
        let mut timing = StepTiming::default();
        if let Some(b) = bottleneck
            && let Some(a) = self.follow_crop(b, live, world_from_camera, &mut timing)
        {
            timing.total_ms = ms(t0);
            // No whole-frame pass, so no embedding of the view (the crop's would not rank demos).
            return StepOutput {
                cls: None,
                alignment: Ok(a),
                timing,
            };
        }
        let mut sight = self.sight(live);
        self.live_object = None;
        let picked = match bottleneck {
            Some(b) => self.pick_live(b, &mut sight, live, world_from_camera, &mut timing),
            None => Ok(()),
        };
        let features = picked.and_then(|()| self.features_on(live, sight.foreground.as_ref()));
        let (features, ft) = match features {
            Ok(v) => v,
            Err(e) => {
                timing.total_ms = ms(t0);
                return StepOutput {
                    cls: None,
                    alignment: Err(e),
                    timing,
                };
            }
        };
        // Added to: a crop-only attempt that failed may have run the model already.
        timing.preprocess_ms += ft.preprocess_ms;
        timing.inference_ms += ft.inference_ms;
        timing.passes += 1;
        let cls = Some(features.cls.clone());
        let whole = bottleneck.and(world_from_camera).map(|_| features.clone());
        let alignment = match bottleneck {
            None => Err(PerceptionError::Bottleneck {
                dir: PathBuf::new(),
                reason: "no goal set".into(),
            }),
            Some(b) => self
                .align_features(b, features, live, world_from_camera, &mut timing)
                .or_else(|e| look_on_failure(e, b, &sight, self.config.search_height_m)),
        };
        self.follow = match (bottleneck, whole, world_from_camera, &alignment) {
            (Some(b), Some(whole), Some(seen_from), Ok(a)) => CropFollow::after_whole_frame(
                b.fine.as_ref(),
                whole,
                live,
                seen_from,
                a,
                &self.config,
            ),
            _ => None,
        };
        timing.total_ms = ms(t0);
        StepOutput {
            cls,
            alignment,
            timing,
        }
    }

    fn align_features(
        &mut self,
        bottleneck: &Bottleneck,
        features: Features,
        live: &RgbdView<'_>,
        world_from_camera: Option<&Isometry3<f64>>,
        timing: &mut StepTiming,
    ) -> Result<Alignment, PerceptionError> {
        let t = Instant::now();
        let view = view::prepare_view(features, live, world_from_camera, &self.config, "live")?;
        let view = match &self.live_object {
            Some(object) => view.keep_only(object, "live")?,
            None => view,
        };
        let matches = coarse::correspond(&bottleneck.view, &view, &self.config);
        timing.matching_ms = ms(t);
        let t = Instant::now();
        let fit = coarse::fit(&bottleneck.view, &view, &matches?, &self.config);
        timing.fit_ms = ms(t);
        let coarse = Alignment::from(fit?).shortened(align::MATCH_MAX_STEP_M);
        let refining = self.config.refine && self.refine.max_stage >= 1;
        let Some(fine) = bottleneck.fine.as_ref().filter(|_| refining) else {
            return Ok(coarse);
        };
        let (moved_m, turned_rad) = coarse.motion_size();
        if moved_m >= self.refine.below_m || turned_rad.to_degrees() >= self.refine.below_deg {
            return Ok(coarse);
        }
        let t = Instant::now();
        match self.refine(bottleneck, fine, &view, live, world_from_camera, timing) {
            Ok(mut a) => {
                self.correct_refined(&mut a, bottleneck, fine, &view, live);
                self.check_yaw(&mut a, fine, live, world_from_camera, timing);
                timing.refine_ms = ms(t);
                Ok(a)
            }
            Err(e) => {
                timing.refine_ms = ms(t);
                // The coarse estimate still moves the arm; only stage 1 may claim convergence.
                tracing::debug!("refinement failed, publishing the coarse estimate: {e}");
                Ok(coarse)
            }
        }
    }

    /// Stage 1: the live frame imaged through the bottleneck crop's window (same frame
    /// pixels, so both views see the object at the same, finer scale), matched and fitted.
    fn refine(
        &mut self,
        bottleneck: &Bottleneck,
        fine: &PreparedView,
        coarse_live: &PreparedView,
        live: &RgbdView<'_>,
        world_from_camera: Option<&Isometry3<f64>>,
        timing: &mut StepTiming,
    ) -> Result<Alignment, PerceptionError> {
        let (features, ft) =
            self.dino
                .descriptors_in(live.rgb, live.width, live.height, fine.features.map)?;
        timing.preprocess_ms += ft.preprocess_ms;
        timing.inference_ms += ft.inference_ms;
        timing.passes += 1;
        let view = view::prepare_view_on(
            features,
            live,
            world_from_camera,
            coarse_live.plane,
            &self.crop_config(),
            "live crop",
        )?;
        let view = match &self.live_object {
            Some(object) => view.keep_only(object, "live crop")?,
            None => view,
        };
        let matches = coarse::correspond(fine, &view, &self.config)?;
        let mut a = Alignment::from(coarse::fit(fine, &view, &matches, &self.config)?);
        if a.inliers < self.refine.min_inliers {
            // Too thin to be called refined (and so allowed to end the servo).
            return Err(AlignError::Fit(FitError::NoConsensus {
                best: a.inliers,
                pairs: a.pairs.len(),
                need: self.refine.min_inliers,
            })
            .into());
        }
        a.stage = 1;
        if self.config.dof != Dof::Four || self.refine.max_stage < 2 {
            // Both later stages model the motion as an in-image rotation and shift: a
            // rotation about the optical axis, which only the 4-DOF (top-down) case is.
            return Ok(a);
        }
        match dense::refine(
            fine,
            &view,
            &a.camera_delta,
            self.config.depth_window,
            &self.refine.dense,
        ) {
            Ok(d) => {
                a.camera_delta = d.camera_delta;
                a.residual_m = d.residual_m;
                a.stage = 2;
                a.dense = Some(d);
            }
            Err(e) => tracing::debug!("dense refinement failed, keeping the crop stage: {e}"),
        }
        if self.refine.max_stage < 3 {
            return Ok(a);
        }
        let goal = photometric::Goal {
            bottleneck: &view_of(&bottleneck.image),
            fine,
            object: bottleneck.object.as_ref().map(|o| &o.cells),
        };
        match photometric::refine(
            goal,
            live,
            &view.vertical,
            &a.camera_delta,
            &self.config,
            &self.refine.photo,
        ) {
            Ok(p) => {
                a.camera_delta = p.camera_delta;
                a.residual_m = p.residual_m;
                a.stage = 3;
                a.photometric = Some(p);
            }
            Err(photometric::PhotoError::Drifted(px)) => {
                tracing::debug!("photometric refinement moved {px:.1} px: the pose is in doubt");
                a.contradicted_px = Some(px);
            }
            Err(e) => tracing::debug!("photometric refinement not used: {e}"),
        }
        Ok(a)
    }
}

/// A move from depth in place of a failed match, when the failure is a matter of view, not
/// of the object: an [`align::seek`] when the frame's edge cuts the object off, an
/// [`align::search`] when depth shows the table and nothing on it; the error otherwise.
fn look_on_failure(
    error: PerceptionError,
    bottleneck: &Bottleneck,
    live: &Sight,
    search_height_m: f64,
) -> Result<Alignment, PerceptionError> {
    let unmatched = matches!(
        error,
        PerceptionError::Align(
            AlignError::TooFewMatches { .. } | AlignError::Fit(_) | AlignError::NoForeground(_)
        )
    );
    let Some(goal) = bottleneck.foreground.as_ref().filter(|_| unmatched) else {
        return Err(error);
    };
    match &live.foreground {
        Some(seen) if seen.at_edge => {
            tracing::debug!("{error}; the object is cut off by the frame's edge: seeking it");
            Ok(align::seek(goal, seen))
        }
        Some(_) => Err(error),
        None => match live
            .plane
            .and_then(|plane| align::search(&plane, search_height_m))
        {
            Some(search) => {
                tracing::debug!("{error}; nothing above the table: raising the camera");
                Ok(search)
            }
            None => Err(error),
        },
    }
}

impl Perception {
    /// Which of several live objects is the bottleneck's ([`pick`]): the one found where the
    /// last choice was, or the one DINO agrees with best (crop passes added to `timing`).
    /// It becomes `sight`'s foreground (the coarse window's and a seek's) and
    /// `self.live_object`. With one object or none, or a bottleneck without an object
    /// embedding, nothing changes.
    fn pick_live(
        &mut self,
        bottleneck: &Bottleneck,
        sight: &mut Sight,
        live: &RgbdView<'_>,
        world_from_camera: Option<&Isometry3<f64>>,
        timing: &mut StepTiming,
    ) -> Result<(), PerceptionError> {
        let Some(goal) = bottleneck
            .object_embedding
            .as_ref()
            .filter(|_| self.pick_objects)
        else {
            return Ok(());
        };
        if sight.components.len() < 2 {
            return Ok(());
        }
        let t = Instant::now();
        let remembered = self
            .pick_memo
            .as_ref()
            .zip(world_from_camera)
            .and_then(|(memo, now)| memo.find(goal, sight, now));
        let index = match remembered {
            Some(i) => i,
            None => match pick::by_agreement(&mut self.dino, live, sight, goal, &self.config)? {
                Some(choice) => {
                    timing.passes += choice.passes;
                    tracing::debug!("live objects' agreement with the goal: {:?}", choice.scores);
                    choice.index
                }
                None => {
                    tracing::debug!("no live object has an embedding: the whole foreground");
                    timing.pick_ms = ms(t);
                    return Ok(());
                }
            },
        };
        let chosen = sight.components[index].clone();
        self.pick_memo = world_from_camera.map(|now| PickMemo {
            goal: goal.clone(),
            at: now * chosen.foreground.centroid,
        });
        sight.foreground = Some(chosen.foreground);
        self.live_object = Some(chosen.cells);
        timing.pick_ms = ms(t);
        Ok(())
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl Perception {
    /// A step on the crop alone, when the last estimate was refined for this goal, predicts
    /// a motion inside the refinement gate and the crop stage succeeds; None otherwise (the
    /// caller images the whole frame).
    fn follow_crop(
        &mut self,
        bottleneck: &Bottleneck,
        live: &RgbdView<'_>,
        world_from_camera: Option<&Isometry3<f64>>,
        timing: &mut StepTiming,
    ) -> Option<Alignment> {
        let follow = self.follow.take()?;
        let now = world_from_camera?;
        let fine = bottleneck.fine.as_ref()?;
        let (moved_m, turned_rad) = follow.predicted_motion(now);
        let usable = self.config.refine
            && self.refine.max_stage >= 1
            && follow.frames < CROP_FOLLOW_FRAMES
            && follow.goal_cls == fine.features.cls
            && moved_m < self.refine.below_m
            && turned_rad.to_degrees() < CROP_FOLLOW_MAX_TURN_DEG.max(self.refine.below_deg);
        if !usable {
            return None;
        }
        let t = Instant::now();
        self.live_object = None;
        let sight = match self.pick_objects {
            true => self.sight(live),
            false => Sight::default(),
        };
        if sight.components.len() >= 2 {
            // Only the object chosen on a whole frame, found where it was; else a whole frame.
            let goal = bottleneck.object_embedding.as_ref()?;
            let i = self.pick_memo.as_ref()?.find(goal, &sight, now)?;
            self.live_object = Some(sight.components[i].cells.clone());
        }
        let whole = follow.whole_view_from(now);
        let mut a = match self.refine(bottleneck, fine, &whole, live, Some(now), timing) {
            Ok(a) => a,
            Err(e) => {
                timing.refine_ms = ms(t);
                tracing::debug!("crop-only step failed, imaging the whole frame: {e}");
                return None;
            }
        };
        self.correct_refined(&mut a, bottleneck, fine, &whole, live);
        self.check_yaw(&mut a, fine, live, Some(now), timing);
        timing.refine_ms = ms(t);
        self.follow = Some(CropFollow {
            last: a.clone(),
            last_from: *now,
            frames: follow.frames + 1,
            ..follow
        });
        Some(a)
    }

    /// The corrections after the refinement of a crop: the outlines' shape cue, the one
    /// place a step consults [`cues`]. Only for 4-DOF estimates that are not pixel-aligned
    /// (the cue turns about the vertical; a photometric fit is finer than the outlines).
    fn correct_refined(
        &mut self,
        a: &mut Alignment,
        bottleneck: &Bottleneck,
        fine: &PreparedView,
        view: &PreparedView,
        live: &RgbdView<'_>,
    ) {
        let wanted = self.config.dof == Dof::Four && a.photometric.is_none();
        let (true, Some(outline), Some(plane)) = (wanted, &bottleneck.outline, view.plane) else {
            return;
        };
        let min_height = self.config.min_height_m;
        let corrected = cues::correct(
            &a.camera_delta,
            outline,
            live,
            &plane,
            fine,
            min_height,
            &view.vertical,
            self.shape_cue,
            self.live_object.as_ref(),
        );
        if let Some((delta, cue)) = corrected {
            a.camera_delta = delta;
            a.shape = Some(cue);
        }
    }

    /// The yaw check of a refined estimate that is not pixel-aligned and asks for little
    /// motion (near its basin's bottom, where a wrong basin would stall the servo): turned to
    /// a candidate that agrees better, or marked verified. One crop pass per candidate, so a
    /// verdict is reused while the camera stays near ([`YawMemo`]).
    fn check_yaw(
        &mut self,
        a: &mut Alignment,
        fine: &PreparedView,
        live: &RgbdView<'_>,
        now: Option<&Isometry3<f64>>,
        timing: &mut StepTiming,
    ) {
        let wanted = self.yaw_check
            && self.config.dof == Dof::Four
            && a.stage >= 2
            && a.photometric.is_none()
            && a.shape.is_none_or(|s| s.turn.is_none());
        if !wanted {
            return;
        }
        let (moved_m, turned_rad) = a.motion_size();
        if moved_m > YAW_CHECK_BELOW_M || turned_rad.to_degrees() > YAW_CHECK_BELOW_DEG {
            return;
        }
        if let (Some(memo), Some(now)) = (&self.yaw_memo, now)
            && memo.goal == fine.features.cls
            && memo.holds_at(now)
        {
            a.yaw = Some(memo.verdict);
            return;
        }
        let size = (live.width, live.height);
        let window = fine.features.map;
        let scores =
            match yaw_check::score(&mut self.dino, fine, live.rgb, size, window, &TURNS_DEG) {
                Ok(s) => s,
                Err(e) => {
                    tracing::debug!("yaw check not run: {e}");
                    return;
                }
            };
        timing.passes += TURNS_DEG.len() as u32;
        let verdict = YawVerdict::of(&scores);
        tracing::debug!("yaw check: {verdict:?} {:?}", scores.scores);
        if let YawVerdict::Turned { deg, .. } = verdict {
            a.turn_about_object(&fine.points, &fine.mask, &fine.vertical, deg);
            // A turn out of a wrong basin only moves the arm; the next refined frame decides.
            a.stage = 0;
        }
        a.yaw = Some(verdict);
        self.yaw_memo = match (verdict, now) {
            (YawVerdict::Turned { .. }, _) | (_, None) => None,
            (_, Some(now)) => Some(YawMemo::new(&fine.features.cls, now, verdict)),
        };
    }
}

/// Refined estimates asking for more than this move (metres) or turn (degrees) are not yet
/// at the bottom of their basin: their yaw is checked later.
pub const YAW_CHECK_BELOW_M: f64 = 0.01;
/// See [`YAW_CHECK_BELOW_M`].
pub const YAW_CHECK_BELOW_DEG: f64 = 8.0;
