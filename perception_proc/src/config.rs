//! The `[perception]` table of `dinobot.toml`.
//!
//! ```toml
//! [perception]
//! input_size = 224              # model input side: 224, 336, 448 (multiple of 14)
//! threads = 2                   # ONNX Runtime intra-op threads
//! cpu_affinity = []             # CPUs the whole process may run on ([] = any); at most
//!                               # `threads` of them busy, so give it threads = its CPU count
//! provider = "cpu"              # "cpu" | "cuda" | "tensorrt" (GPU build of ONNX Runtime)
//! block = 9                     # descriptor block (key facet), 0..11
//! patch_stride = 14             # model pixels between patches: 14 (the model's own, a 16x16
//!                               # grid at 224) or 7 (overlapping patches, 31x31 at 224)
//! fine_grid = "crop"            # where patch_stride applies: "crop" (the refinement's crop
//!                               # passes) or "all" (the whole-frame passes too)
//! precision = "auto"            # weight MatMuls: "int8" (dynamic quantisation), "fp32", or
//!                               # "auto": int8 where the CPU has AVX-512 VNNI or AVX-VNNI
//! # ort_library = "/path/libonnxruntime.so.1.32.0"   # else $ORT_DYLIB_PATH, else fetched
//! foreground = "both"           # "depth" (above the table) | "saliency" | "both"
//! saliency_threshold = 0.05
//! min_height_m = 0.01           # above the support plane to count as object
//! pairs = 32                    # K, after the diversity selection
//! ransac_threshold_patches = 1.0  # inlier distance in patch footprints
//! # ransac_threshold_m = 0.02   # or in metres (overrides)
//! ransac_iterations = 300
//! min_inliers = 3
//! dof = 4                       # 4 (x, y, z, yaw) or 6
//! subpatch = true               # refine matches below the patch grid
//! log_binned = true             # reference log-binned descriptors (17 x 384 dims)
//! refine = true                 # coarse to fine: re-image a crop around the object (stage 1)
//! lean_crop = true              # the crop's pass stops at the descriptor block (no CLS or
//!                               # saliency; the crop's foreground is depth above the table)
//! outline_cues = false          # true: refined estimates on another object of the class turned
//!                               # by the depth outlines (handles, major axes, mirror axes:
//!                               # shapes of mugs, pears, apples), whose confidence may claim;
//!                               # off by default: they claimed on wrong poses (README)
//! pick_objects = true           # several objects above the table: align to the one DINO
//!                               # agrees is the demo's (false = all of them as one object)
//! yaw_check = false             # refined estimates that are not pixel-aligned checked against
//!                               # the whole circle by DINO agreement (`yaw_check`): a wrong
//!                               # basin is turned out of, a verified yaw may converge
//!                               # (experimental: no success it adds is measured yet)
//! search_height_m = 0.65        # nothing on the table in view: raise the camera this high
//!                               # above it to look wider (0 = no search)
//! max_stage = 3                 # highest stage run: 0 coarse, 1 crop, 2 dense, 3 photometric
//! refine_below_mm = 20.0        # refinement takes over when the coarse move is below this...
//! refine_below_deg = 15.0       # ...and its turn below this
//! refine_min_inliers = 12       # crop inliers a stage-1 (refined) estimate needs
//! dense_step_tol_patches = 0.001  # dense LM has converged when a step moves samples less
//! dense_min_eigen = 0.001       # dense fit must fix the pose this well (conditioning)
//! photometric_min_zncc = 0.9    # photometric result kept only when intensities agree this well
//! depth_window = 2              # depth median window half-size, pixels
//! seed = 7
//! pacing = true                 # while servoing, skip frames taken before the arm has made
//! pacing_progress = 0.7         # this share of the last estimate's move (`pacing`)...
//! pacing_max_gap_ms = 350       # ...unless the next estimate would come later than this
//!                               # after the last (keep below control's estimate_timeout_ms)
//! frame_timeout_ms = 100        # longest blocking wait between frames
//! embedding = "crop_patch_set"  # retrieval embedding: "crop_patch_set" (the object's patch
//!                               # descriptors in a crop around it as a set, with the crop's
//!                               # CLS, compared by gist and part by part: too long to
//!                               # publish, so the supervisor embeds the live frame itself
//!                               # while perception publishes their mean), "crop_patch_mean"
//!                               # (mean of those descriptors),
//!                               # "crop_patch_mean_cls" (the mean plus the crop's CLS),
//!                               # "crop_cls" (that crop's CLS) or "cls" (the whole frame's CLS)
//! retrieval_turns = 12          # a demo's crop embedded at this many turns over the circle
//!                               # (`turns`), a live view scoring by its best (1 = as it lay)
//! artificial_delay_ms = 0       # fault tests: extra latency per frame
//! ```

use crate::model::{DinoOptions, Provider};
use crate::pacing::PacingConfig;
use crate::pipeline::{Perception, PerceptionError, RefineConfig};
use crate::quantize::Precision;
use crate::rigid::Dof;
use crate::view::{AlignConfig, ForegroundMode};
use serde::Deserialize;
use shm_types::EmbeddingKind;
use std::path::{Path, PathBuf};

/// Why the configuration is unusable: every process's one config error.
pub use node::config::ConfigError;

/// Which retrieval embedding perception publishes (and retrieval compares demos by).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EmbeddingSetting {
    /// The mean of the object's patch descriptors in a crop around it
    /// ([`EmbeddingKind::ObjectPatches`]).
    CropPatchMean,
    /// Those patch descriptors as a set with the crop's CLS, compared by gist and part by
    /// part ([`EmbeddingKind::ObjectPatchSet`]). A set does not fit an embedding payload:
    /// perception publishes the mean ([`EmbeddingSetting::published`]) and the supervisor
    /// embeds the set from the live frame in its own process.
    #[default]
    CropPatchSet,
    /// The patch mean plus the crop's CLS token, normalised
    /// ([`EmbeddingKind::ObjectPatchesCls`]).
    CropPatchMeanCls,
    /// The CLS token of that crop ([`EmbeddingKind::ObjectCrop`]).
    CropCls,
    /// The CLS token of the whole frame ([`EmbeddingKind::Whole`]).
    Cls,
}

impl EmbeddingSetting {
    /// The embedding kind it names.
    pub fn kind(self) -> EmbeddingKind {
        match self {
            Self::CropPatchMean => EmbeddingKind::ObjectPatches,
            Self::CropPatchSet => EmbeddingKind::ObjectPatchSet,
            Self::CropPatchMeanCls => EmbeddingKind::ObjectPatchesCls,
            Self::CropCls => EmbeddingKind::ObjectCrop,
            Self::Cls => EmbeddingKind::Whole,
        }
    }

    /// The kind perception publishes for it ([`EmbeddingKind::published`]).
    pub fn published(self) -> EmbeddingKind {
        self.kind().published()
    }
}

/// Which passes run at `patch_stride` (the others at the model's own stride).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FineGrid {
    /// The refinement's crop passes: bottleneck crop, live crop, yaw check.
    #[default]
    Crop,
    /// Every pass, the whole frame's (coarse alignment, retrieval) too.
    All,
}

/// CPU numbers a `cpu_affinity` may name (the kernel's CPU_SETSIZE).
pub const MAX_CPUS: usize = 1024;

/// The `[perception]` table, every key optional.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerceptionConfig {
    /// Model input side.
    pub input_size: usize,
    /// Intra-op threads.
    pub threads: usize,
    /// CPUs the process (and so ONNX Runtime's threads) may run on; empty = any.
    pub cpu_affinity: Vec<usize>,
    /// Execution provider.
    pub provider: Provider,
    /// Descriptor block.
    pub block: usize,
    /// Model pixels between patches (`graph_edit::STRIDES`).
    pub patch_stride: usize,
    /// Which passes run at `patch_stride`.
    pub fine_grid: FineGrid,
    /// Precision of the weight MatMuls.
    pub precision: Precision,
    /// ONNX Runtime library override (relative to the config file).
    pub ort_library: Option<PathBuf>,
    /// Foreground rule.
    pub foreground: ForegroundMode,
    /// Saliency threshold.
    pub saliency_threshold: f32,
    /// Height above the table, metres.
    pub min_height_m: f64,
    /// K.
    pub pairs: usize,
    /// RANSAC threshold in patch footprints.
    pub ransac_threshold_patches: f64,
    /// RANSAC threshold in metres (overrides).
    pub ransac_threshold_m: Option<f64>,
    /// RANSAC hypotheses.
    pub ransac_iterations: usize,
    /// Inliers needed.
    pub min_inliers: usize,
    /// 4 or 6.
    pub dof: u32,
    /// Sub-patch refinement.
    pub subpatch: bool,
    /// Log-binned descriptors.
    pub log_binned: bool,
    /// Coarse-to-fine refinement on a crop around the object.
    pub refine: bool,
    /// The crop's pass runs the network only up to the descriptor block.
    pub lean_crop: bool,
    /// Refined estimates that are not photometric are corrected by the objects' depth
    /// outlines (`cues`): rules shaped for handles, elongated and mirror-symmetric bodies.
    /// Off by default: their confidence claimed on wrong poses after a wrong retrieval.
    pub outline_cues: bool,
    /// With several objects above the table, pick the demonstrated one (`pick`).
    pub pick_objects: bool,
    /// Refined estimates that are not pixel-aligned are checked against the whole circle of
    /// yaws by DINO agreement (`yaw_check`).
    pub yaw_check: bool,
    /// Camera height above the table a search for an unseen object rises to, metres (0: none).
    pub search_height_m: f64,
    /// Highest refinement stage run (0..=3).
    pub max_stage: u8,
    /// Refinement takes over below this coarse move, mm.
    pub refine_below_mm: f64,
    /// ... and below this coarse turn, degrees.
    pub refine_below_deg: f64,
    /// Crop inliers a refined estimate needs.
    pub refine_min_inliers: usize,
    /// Dense stage's step tolerance, patches.
    pub dense_step_tol_patches: f64,
    /// Dense stage's conditioning floor (smallest eigenvalue, patch units).
    pub dense_min_eigen: f64,
    /// Photometric stage's ZNCC gate.
    pub photometric_min_zncc: f64,
    /// Depth window half-size.
    pub depth_window: usize,
    /// Seed.
    pub seed: u64,
    /// Skip frames taken before the arm has made `pacing_progress` of the last move.
    pub pacing: bool,
    /// Share of the last estimate's move the arm makes before the next frame is perceived.
    pub pacing_progress: f64,
    /// Longest time between two estimates pacing aims for, ms.
    pub pacing_max_gap_ms: f64,
    /// Longest blocking wait between frames, ms.
    pub frame_timeout_ms: u64,
    /// Extra latency per frame (fault tests), ms.
    pub artificial_delay_ms: u64,
    /// The retrieval embedding published while no goal is set.
    pub embedding: EmbeddingSetting,
    /// Turns over the circle a demo's crop is embedded at for retrieval ([`crate::turns`]);
    /// 1 = only as it lay.
    pub retrieval_turns: usize,
}

/// Turns a demo's crop is embedded at by default: 30° apart (README: retrieval figures).
pub const DEFAULT_RETRIEVAL_TURNS: usize = 12;
/// Most turns: 10° apart, already finer than the yaw a crop pass tells apart.
pub const MAX_RETRIEVAL_TURNS: usize = 36;

impl Default for PerceptionConfig {
    fn default() -> Self {
        let d = DinoOptions::default();
        let a = AlignConfig::default();
        let r = RefineConfig::default();
        let p = PacingConfig::default();
        Self {
            input_size: d.input_size,
            threads: d.threads,
            cpu_affinity: Vec::new(),
            provider: d.provider,
            block: d.block,
            patch_stride: d.crop_stride,
            fine_grid: FineGrid::default(),
            precision: d.precision,
            ort_library: None,
            foreground: a.foreground,
            saliency_threshold: a.saliency_threshold,
            min_height_m: a.min_height_m,
            pairs: a.pairs,
            ransac_threshold_patches: a.ransac_threshold_patches,
            ransac_threshold_m: a.ransac_threshold_m,
            ransac_iterations: a.ransac_iterations,
            min_inliers: a.min_inliers,
            dof: 4,
            subpatch: a.subpatch,
            log_binned: a.log_binned,
            refine: a.refine,
            lean_crop: d.lean_crop,
            outline_cues: false,
            pick_objects: true,
            yaw_check: false,
            search_height_m: a.search_height_m,
            max_stage: r.max_stage,
            refine_below_mm: r.below_m * 1e3,
            refine_below_deg: r.below_deg,
            refine_min_inliers: r.min_inliers,
            dense_step_tol_patches: r.dense.step_tol_patches,
            dense_min_eigen: r.dense.min_eigen,
            photometric_min_zncc: r.photo.min_zncc,
            depth_window: a.depth_window,
            seed: a.seed,
            pacing: p.enabled,
            pacing_progress: p.progress,
            pacing_max_gap_ms: p.max_gap_ms,
            frame_timeout_ms: 100,
            artificial_delay_ms: 0,
            embedding: EmbeddingSetting::default(),
            retrieval_turns: DEFAULT_RETRIEVAL_TURNS,
        }
    }
}

impl PerceptionConfig {
    /// Reads `[perception]` from the config file (absent table = defaults).
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::from_toml(&node::config::read(path)?, path)
    }

    /// Parses config text as if it were the file at `path`.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let mut cfg: Self = node::config::table(path, text, "perception")?.unwrap_or_default();
        let base = path.parent().unwrap_or(Path::new("."));
        cfg.ort_library = cfg.ort_library.map(|p| base.join(p));
        cfg.validate(path)?;
        Ok(cfg)
    }

    fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |field: &str, problem: String| {
            Err(ConfigError::invalid(
                path,
                format!("perception.{field}"),
                problem,
            ))
        };
        if self.input_size == 0 || !self.input_size.is_multiple_of(14) || self.input_size > 1008 {
            return bad(
                "input_size",
                format!(
                    "must be a multiple of 14 up to 1008 (224, 336, 448), got {}",
                    self.input_size
                ),
            );
        }
        if !(1..=64).contains(&self.threads) {
            return bad("threads", format!("must be 1..=64, got {}", self.threads));
        }
        self.validate_affinity(path)?;
        if self.block >= crate::graph_edit::BLOCKS {
            return bad("block", format!("must be 0..=11, got {}", self.block));
        }
        if !crate::graph_edit::STRIDES.contains(&self.patch_stride) {
            return bad(
                "patch_stride",
                format!(
                    "must be 14 (the model's patches) or 7 (overlapping patches), got {}",
                    self.patch_stride
                ),
            );
        }
        if !(0.0..=1.0).contains(&self.saliency_threshold) {
            return bad(
                "saliency_threshold",
                format!("must be in [0, 1], got {}", self.saliency_threshold),
            );
        }
        if self.pairs < 3 {
            return bad("pairs", format!("must be at least 3, got {}", self.pairs));
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.ransac_threshold_patches)
            || self.ransac_threshold_m.is_some_and(|v| !positive(v))
        {
            return bad(
                "ransac_threshold_patches",
                "and ransac_threshold_m must be positive".into(),
            );
        }
        if self.ransac_iterations == 0 {
            return bad("ransac_iterations", "must be at least 1".into());
        }
        if self.dof != 4 && self.dof != 6 {
            return bad("dof", format!("must be 4 or 6, got {}", self.dof));
        }
        if !(1..=MAX_RETRIEVAL_TURNS).contains(&self.retrieval_turns) {
            return bad(
                "retrieval_turns",
                format!(
                    "must be in [1, {MAX_RETRIEVAL_TURNS}], got {}",
                    self.retrieval_turns
                ),
            );
        }
        self.validate_refinement(path)?;
        if !(self.pacing_progress.is_finite() && (0.0..1.0).contains(&self.pacing_progress)) {
            return bad(
                "pacing_progress",
                format!("must be in [0, 1), got {}", self.pacing_progress),
            );
        }
        if !(positive(self.pacing_max_gap_ms) && self.pacing_max_gap_ms <= 10_000.0) {
            return bad(
                "pacing_max_gap_ms",
                format!("must be in (0, 10000], got {}", self.pacing_max_gap_ms),
            );
        }
        if !self.min_height_m.is_finite() || self.min_height_m < 0.0 {
            return bad(
                "min_height_m",
                format!("must be >= 0, got {}", self.min_height_m),
            );
        }
        if !self.search_height_m.is_finite() || self.search_height_m < 0.0 {
            return bad(
                "search_height_m",
                format!("must be >= 0 (0: no search), got {}", self.search_height_m),
            );
        }
        Ok(())
    }

    fn validate_affinity(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |problem: String| {
            Err(ConfigError::invalid(
                path,
                "perception.cpu_affinity",
                problem,
            ))
        };
        // Whether the CPUs exist is for the process to find out when it applies them.
        if let Some(c) = self.cpu_affinity.iter().find(|&&c| c >= MAX_CPUS) {
            return bad(format!(
                "names CPU {c}; CPU numbers go up to {}",
                MAX_CPUS - 1
            ));
        }
        let set = self.cpu_affinity.len();
        if set > 0 && self.threads > set {
            return bad(format!(
                "has {set} CPU(s) for {} ONNX Runtime threads; they would take turns on one \
                 core. Set perception.threads = {set}, or list more CPUs",
                self.threads
            ));
        }
        Ok(())
    }

    fn validate_refinement(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |field: &str, problem: String| {
            Err(ConfigError::invalid(
                path,
                format!("perception.{field}"),
                problem,
            ))
        };
        if self.max_stage > 3 {
            return bad(
                "max_stage",
                format!(
                    "must be 0 (coarse), 1 (crop), 2 (dense) or 3 (photometric), got {}",
                    self.max_stage
                ),
            );
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        for (field, v) in [
            ("refine_below_mm", self.refine_below_mm),
            ("refine_below_deg", self.refine_below_deg),
            ("dense_step_tol_patches", self.dense_step_tol_patches),
            ("dense_min_eigen", self.dense_min_eigen),
        ] {
            if !positive(v) {
                return bad(field, format!("must be a positive number, got {v}"));
            }
        }
        if self.refine_min_inliers < 3 {
            return bad(
                "refine_min_inliers",
                format!("must be at least 3, got {}", self.refine_min_inliers),
            );
        }
        if !(self.photometric_min_zncc.is_finite()
            && (0.0..=1.0).contains(&self.photometric_min_zncc))
        {
            return bad(
                "photometric_min_zncc",
                format!("must be in [0, 1], got {}", self.photometric_min_zncc),
            );
        }
        Ok(())
    }

    /// The perception session this table describes: model, alignment and refinement
    /// settings. The process, the benches and retrieval all open it this way.
    pub fn open_session(&self) -> Result<Perception, PerceptionError> {
        let mut perception = Perception::new(self.dino(), self.align())?;
        perception.refine = self.refinement();
        perception.shape_cue = self.outline_cues;
        perception.pick_objects = self.pick_objects;
        perception.yaw_check = self.yaw_check;
        Ok(perception)
    }

    /// Refinement stages and gates.
    pub fn refinement(&self) -> RefineConfig {
        let d = RefineConfig::default();
        RefineConfig {
            max_stage: self.max_stage,
            below_m: self.refine_below_mm * 1e-3,
            below_deg: self.refine_below_deg,
            min_inliers: self.refine_min_inliers,
            dense: crate::dense::DenseParams {
                step_tol_patches: self.dense_step_tol_patches,
                min_eigen: self.dense_min_eigen,
                ..d.dense
            },
            photo: crate::photometric::PhotoParams {
                min_zncc: self.photometric_min_zncc,
                ..d.photo
            },
        }
    }

    /// Which frames a servo perceives.
    pub fn pacing(&self) -> PacingConfig {
        PacingConfig {
            enabled: self.pacing,
            progress: self.pacing_progress,
            max_gap_ms: self.pacing_max_gap_ms,
        }
    }

    /// Model options.
    pub fn dino(&self) -> DinoOptions {
        DinoOptions {
            input_size: self.input_size,
            threads: self.threads,
            provider: self.provider,
            block: self.block,
            ort_library: self.ort_library.clone(),
            lean_crop: self.lean_crop,
            frame_stride: match self.fine_grid {
                FineGrid::All => self.patch_stride,
                FineGrid::Crop => crate::graph_edit::PATCH,
            },
            crop_stride: self.patch_stride,
            precision: self.precision,
        }
    }

    /// Alignment options.
    pub fn align(&self) -> AlignConfig {
        AlignConfig {
            foreground: self.foreground,
            saliency_threshold: self.saliency_threshold,
            min_height_m: self.min_height_m,
            pairs: self.pairs,
            ransac_threshold_patches: self.ransac_threshold_patches,
            ransac_threshold_m: self.ransac_threshold_m,
            ransac_iterations: self.ransac_iterations,
            min_inliers: self.min_inliers,
            dof: if self.dof == 6 { Dof::Six } else { Dof::Four },
            depth_window: self.depth_window,
            seed: self.seed,
            subpatch: self.subpatch,
            log_binned: self.log_binned,
            refine: self.refine,
            search_height_m: self.search_height_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_overrides() {
        let p = Path::new("/etc/dinobot/dinobot.toml");
        let cfg = PerceptionConfig::from_toml("[camera]\nx = 1\n", p).unwrap();
        assert_eq!(cfg.input_size, 224);
        let cfg = PerceptionConfig::from_toml(
            "[perception]\ninput_size = 448\ndof = 6\nort_library = \"lib/ort.so\"\nforeground = \"depth\"\n",
            p,
        )
        .unwrap();
        assert_eq!(cfg.align().dof, Dof::Six);
        assert_eq!(cfg.dino().input_size, 448);
        assert_eq!(cfg.align().foreground, ForegroundMode::Depth);
        assert_eq!(
            cfg.ort_library.unwrap(),
            Path::new("/etc/dinobot/lib/ort.so")
        );
    }

    #[test]
    fn the_patch_stride_applies_to_the_passes_fine_grid_names() {
        let p = Path::new("d.toml");
        let strides = |t: &str| {
            let d = PerceptionConfig::from_toml(&format!("[perception]\n{t}\n"), p)
                .unwrap()
                .dino();
            (d.frame_stride, d.crop_stride)
        };
        assert_eq!(strides(""), (14, 14));
        assert_eq!(strides("patch_stride = 7"), (14, 7));
        assert_eq!(strides("patch_stride = 7\nfine_grid = \"all\""), (7, 7));
    }

    #[test]
    fn refinement_keys_default_to_the_pipeline_constants_and_override() {
        let p = Path::new("d.toml");
        let cfg = PerceptionConfig::from_toml("", p).unwrap();
        assert_eq!(cfg.refinement(), RefineConfig::default());
        let cfg = PerceptionConfig::from_toml(
            "[perception]\nmax_stage = 1\nrefine_below_mm = 5.0\nphotometric_min_zncc = 0.8\n",
            p,
        )
        .unwrap();
        let r = cfg.refinement();
        assert_eq!(r.max_stage, 1);
        assert!((r.below_m - 0.005).abs() < 1e-12);
        assert_eq!(r.photo.min_zncc, 0.8);
        assert_eq!(r.dense, RefineConfig::default().dense);
    }

    #[test]
    fn outline_cues_are_off_by_default_and_can_be_switched_on() {
        let p = Path::new("d.toml");
        assert!(!PerceptionConfig::from_toml("", p).unwrap().outline_cues);
        let text = "[perception]\noutline_cues = true\n";
        assert!(PerceptionConfig::from_toml(text, p).unwrap().outline_cues);
        assert!(!PerceptionConfig::from_toml("", p).unwrap().yaw_check);
        let text = "[perception]\nyaw_check = true\n";
        assert!(PerceptionConfig::from_toml(text, p).unwrap().yaw_check);
        let err = PerceptionConfig::from_toml("[perception]\noutline_cues = 1\n", p).unwrap_err();
        assert!(err.to_string().contains("outline_cues"), "{err}");
    }

    #[test]
    fn pacing_keys_default_to_the_pacing_defaults_and_override() {
        let p = Path::new("d.toml");
        let cfg = PerceptionConfig::from_toml("", p).unwrap();
        assert_eq!(cfg.pacing(), PacingConfig::default());
        let text = "[perception]\npacing = false\npacing_max_gap_ms = 250\n";
        let cfg = PerceptionConfig::from_toml(text, p).unwrap();
        assert!(!cfg.pacing().enabled);
        assert_eq!(cfg.pacing().max_gap_ms, 250.0);
    }

    #[test]
    fn retrieval_turns_default_to_twelve_and_are_bounded() {
        let p = Path::new("dinobot.toml");
        let turns = |text: &str| PerceptionConfig::from_toml(text, p).map(|c| c.retrieval_turns);
        assert_eq!(turns("").unwrap(), DEFAULT_RETRIEVAL_TURNS);
        assert_eq!(turns("[perception]\nretrieval_turns = 1\n").unwrap(), 1);
        for bad in ["0", "37"] {
            let e = turns(&format!("[perception]\nretrieval_turns = {bad}\n")).unwrap_err();
            assert!(e.to_string().contains("perception.retrieval_turns"), "{e}");
        }
    }

    #[test]
    fn the_embedding_key_names_each_kind() {
        let p = Path::new("d.toml");
        let kind = |t: &str| {
            PerceptionConfig::from_toml(&format!("[perception]\n{t}\n"), p)
                .unwrap()
                .embedding
                .kind()
        };
        assert_eq!(kind(""), crate::object_crop::DEFAULT_KIND);
        assert_eq!(
            kind("embedding = \"crop_patch_mean\""),
            EmbeddingKind::ObjectPatches
        );
        assert_eq!(
            kind("embedding = \"crop_patch_set\""),
            EmbeddingKind::ObjectPatchSet
        );
        assert_eq!(
            kind("embedding = \"crop_patch_mean_cls\""),
            EmbeddingKind::ObjectPatchesCls
        );
        assert_eq!(kind("embedding = \"crop_cls\""), EmbeddingKind::ObjectCrop);
        assert_eq!(kind("embedding = \"cls\""), EmbeddingKind::Whole);
    }

    #[test]
    fn bad_values_name_the_key() {
        let p = Path::new("d.toml");
        for (text, key) in [
            ("input_size = 225", "input_size"),
            ("patch_stride = 5", "perception.patch_stride"),
            ("patch_stride = 28", "overlapping patches"),
            ("fine_grid = \"coarse\"", "crop"),
            ("precision = \"fp16\"", "int8"),
            ("dof = 5", "dof"),
            ("pairs = 1", "pairs"),
            ("threads = 0", "threads"),
            ("cpu_affinity = [1]\nthreads = 2", "perception.threads = 1"),
            ("cpu_affinity = [4096]\nthreads = 1", "cpu_affinity"),
            ("typo_key = 1", "typo_key"),
            ("provider = \"tpu\"", "tpu"),
            ("max_stage = 4", "max_stage"),
            ("refine_below_mm = -1.0", "refine_below_mm"),
            ("refine_min_inliers = 2", "refine_min_inliers"),
            ("photometric_min_zncc = 1.5", "photometric_min_zncc"),
            ("search_height_m = -0.1", "search_height_m"),
            ("pacing_progress = 1.0", "pacing_progress"),
            ("pacing_max_gap_ms = 0", "pacing_max_gap_ms"),
            ("embedding = \"mean\"", "crop_patch_mean"),
        ] {
            let err =
                PerceptionConfig::from_toml(&format!("[perception]\n{text}\n"), p).unwrap_err();
            assert!(err.to_string().contains(key), "{err}");
        }
    }
}
