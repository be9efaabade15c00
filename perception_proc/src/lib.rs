//! Perception for DINOBot: DINOv2 ViT-S/14 features through ONNX Runtime (model preparation
//! included), best-buddy correspondences, and robust rigid alignment of RGB-D views. The
//! library runs without IPC; the `perception_proc` binary wraps it in the pipeline.
//!
//! - [`model::prepare_model`] / [`model::Dino`]: fetch + edit the ONNX graph once, run it
//!   (and the graph cut after the descriptor block, for the crop's pass).
//! - [`pipeline::Perception`]: model + [`view::AlignConfig`]; `load_bottleneck(dir)` (features
//!   cached next to the demo), `step(bottleneck, live, world_from_camera)` -> CLS + alignment.
//! - Coarse to fine (`AlignConfig::refine`, in `pipeline`): once the whole-frame estimate
//!   (stage 0) is small, the bottleneck's object crop is re-imaged at full input size in both
//!   views and matched again (stage 1), refined by [`dense`] feature-metric alignment
//!   (stage 2) and, for the same object only, by [`photometric`] alignment (stage 3).
//! - [`pacing`]: which frames a servo perceives (none the arm has not yet moved on from).
//!
//! # Layers of the alignment
//!
//! Each module imports only from the layers below it.
//!
//! 1. [`numeric`]: parabola peak, k-means, the Euclidean distance transform (medians are
//!    `node::stats`').
//!    Beside it, [`rigid`] (RANSAC rigid fits) and [`matching`] (best buddies, diversity).
//! 2. [`geometry`] (depth lookup, support plane), [`silhouette`] (object cells of a region),
//!    [`window`] (what depth shows above the table; the coarse pass's square).
//!    Beside them [`components`]: the separate objects among what stands above the table.
//! 3. [`view`]: prepared views ([`view::PreparedView`]), the alignment settings and errors;
//!    above it [`pick`], which of several objects is the demonstrated one.
//! 4. [`coarse`]: matching and the rigid fit of two prepared views.
//! 5. [`dense`], then [`photometric`]: the refinement stages; beside them [`yaw_check`],
//!    which re-images the live crop turned through the whole circle (crop passes of the
//!    model) and says whether a refined estimate's yaw is DINO's best.
//! 6. [`cues`]: the object-shape cues from depth outlines (handle openings, major axes,
//!    mirror axes), behind one interface ([`cues::outline_near`], [`cues::with_shape`]).
//! 7. [`align`]: the estimate ([`align::Alignment`], its confidence, its shared-memory form);
//!    then [`crop_follow`], [`feature_cache`] and [`pipeline`], which runs the stages; above
//!    it [`object_crop`] and [`worker`].
//!
//! The model side ([`fetch`], [`graph_edit`], [`preprocess`], [`model`]) stands apart: the
//! alignment reads only its [`model::Features`] and [`preprocess::CropMap`].

pub mod affinity;
pub mod align;
pub mod coarse;
pub mod components;
pub mod config;
pub mod crop_follow;
pub mod cues;
pub mod dense;
pub mod feature_cache;
pub mod fetch;
pub mod geometry;
pub mod graph_edit;
pub mod matching;
pub mod model;
pub mod numeric;
pub mod object_crop;
pub(crate) mod onnx;
pub mod pacing;
pub mod patch_sets;
pub mod photometric;
pub mod pick;
pub mod pipeline;
pub mod preprocess;
pub mod quantize;
pub mod rigid;
pub mod silhouette;
pub mod turns;
pub mod view;
pub mod window;
pub mod wire;
pub mod worker;
pub mod yaw_check;
