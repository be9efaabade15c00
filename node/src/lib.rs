//! What every DINOBot-rs process shares, written once: its config table, logging, heartbeats,
//! the fetch cache, small statistics, the process names, and the node scaffold.

pub mod cache;
pub mod config;
pub mod cpu_time;
pub mod heartbeat;
pub mod logging;
pub mod names;
pub mod stats;
pub mod task;

pub use config::ConfigError;
pub use heartbeat::HeartbeatBuilder;
pub use task::{Context, Next, Node, Runner};
