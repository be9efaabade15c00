//! The DINOBot application on top of the process pipeline: the demonstration memory, retrieval
//! of the demo for a task, the task runner (retrieve, align, replay), demo recording by the
//! simulator's scripted teacher or by an operator, and the main demo. The command line and the
//! evaluation harness both use it through [`retrieval::Embedder::new`] and the pipeline client.

pub mod client;
pub mod memory;
pub mod operator;
pub mod pipeline;
pub mod retrieval;
pub mod showcase;
pub mod task;
