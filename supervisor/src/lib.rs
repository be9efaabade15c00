//! The DINOBot-rs supervisor: reads the process graph from `dinobot.toml`, starts the
//! processes in dependency order, watches their heartbeats and exits, restarts them per
//! policy, and stops the pipeline safely (arm to zero velocity first). `status`, `restart`
//! and `stop` reach a running supervisor through [`endpoint`].

pub mod bench;
pub mod client;
pub mod config;
pub mod endpoint;
pub mod graph;
pub mod launch;
pub mod memory;
pub mod operator;
pub mod policy;
pub mod profile;
pub mod retrieval;
pub mod showcase;
pub mod status;
pub mod supervise;
pub mod tabletop;
pub mod task;
pub mod teacher;

pub use config::{Config, ConfigError, ProcessSpec, RestartPolicy};
pub use supervise::Supervisor;
