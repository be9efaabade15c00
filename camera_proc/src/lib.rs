//! The camera side of DINOBot-rs: frame sources (the tabletop simulator and recorded folders)
//! behind [`source::FrameSource`], the simulator's scene and ray-casting renderer, and the
//! on-disk RGB-D format that recordings and the demo store share.
//!
//! In-process use (tests, benchmarks): load a [`scene::Scene`], move objects with
//! [`scene::Scene::set_object_pose`], and draw image pairs with [`render::render`].

pub mod cache;
pub mod config;
pub mod dir_source;
pub mod noise;
pub mod render;
pub mod rgbd_files;
pub mod scene;
pub mod sim_source;
pub mod source;
pub mod texture;

pub use render::{RenderOptions, render, render_with};
pub use rgbd_files::{DirWriter, RgbdImage, load_rgbd, load_rgbd_files, save_rgbd};
pub use scene::Scene;
pub use source::{FrameSource, RobotView, SourceError};
