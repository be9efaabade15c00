//! The camera side of DINOBot-rs: frame sources behind [`source::FrameSource`]: the simulator's
//! rendered wrist view ([`sim_source`], over the `sim` crate) and recorded folders
//! ([`dir_source`], in `shm_types::rgbd`'s on-disk format).

pub mod config;
pub mod dir_source;
pub mod sim_source;
pub mod source;

pub use source::{FrameSource, RobotView, SourceError};
