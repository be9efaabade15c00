//! Perception for DINOBot: DINOv2 ViT-S/14 features through ONNX Runtime (model preparation
//! included), best-buddy correspondences, and robust rigid alignment of RGB-D views. The
//! library runs without IPC; the `perception_proc` binary wraps it in the pipeline.

pub mod align;
pub mod bench;
pub mod config;
pub mod fetch;
pub mod geometry;
pub mod graph_edit;
pub mod matching;
pub mod model;
pub mod pipeline;
pub mod preprocess;
pub mod rigid;
pub mod scenario;
pub mod visualize;
pub mod wire;
pub mod worker;
