//! Perception for DINOBot: DINOv2 ViT-S/14 features through ONNX Runtime (model preparation
//! included), best-buddy correspondences, and robust rigid alignment of RGB-D views. The
//! library runs without IPC; the `perception_proc` binary wraps it in the pipeline.
//!
//! - [`model::prepare_model`] / [`model::Dino`]: fetch + edit the ONNX graph once, run it.
//! - [`pipeline::Perception`]: model + [`align::AlignConfig`]; `load_bottleneck(dir)` (features
//!   cached next to the demo), `step(bottleneck, live, world_from_camera)` -> CLS + alignment.
//! - [`align`]: foreground, matching and the fit; `camera_delta` convention in its docs.
//! - [`mod@bench`]: `bench_perception`, `bench_alignment` (printed tables and JSON).
//! - [`scenario`]: rendered trials with ground truth, for tests and benches.

pub mod align;
pub mod bench;
pub mod config;
pub mod dense;
pub mod fetch;
pub mod geometry;
pub mod graph_edit;
pub mod matching;
pub mod model;
pub mod photometric;
pub mod pipeline;
pub mod preprocess;
pub mod rigid;
pub mod scenario;
pub mod visualize;
pub mod wire;
pub mod worker;
