//! Perception for DINOBot: DINOv2 ViT-S/14 features through ONNX Runtime (model preparation
//! included), best-buddy correspondences, and robust rigid alignment of RGB-D views. The
//! library runs without IPC; the `perception_proc` binary wraps it in the pipeline.
//!
//! - [`model::prepare_model`] / [`model::Dino`]: fetch + edit the ONNX graph once, run it
//!   (and the graph cut after the descriptor block, for the crop's pass).
//! - [`pipeline::Perception`]: model + [`align::AlignConfig`]; `load_bottleneck(dir)` (features
//!   cached next to the demo), `step(bottleneck, live, world_from_camera)` -> CLS + alignment.
//! - [`align`]: foreground, matching and the fit; `camera_delta` convention in its docs.
//! - Coarse to fine (`AlignConfig::refine`, in `pipeline`): once the whole-frame estimate
//!   (stage 0) is small, the bottleneck's object crop is re-imaged at full input size in both
//!   views and matched again (stage 1), refined by [`dense`] feature-metric alignment
//!   (stage 2) and, for the same object only, by [`photometric`] alignment (stage 3).
//! - [`window`]: the coarse pass's square, slid onto the object the depth shows.
//! - [`pacing`]: which frames a servo perceives (none the arm has not yet moved on from).

pub mod affinity;
pub mod align;
pub mod config;
pub mod dense;
pub mod fetch;
pub mod geometry;
pub mod graph_edit;
pub mod matching;
pub mod mirror;
pub mod model;
pub mod object_crop;
pub mod opening;
pub mod pacing;
pub mod photometric;
pub mod pipeline;
pub mod preprocess;
pub mod rigid;
pub mod window;
pub mod wire;
pub mod worker;
