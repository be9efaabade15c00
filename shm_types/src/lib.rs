//! Everything that crosses a process boundary in DINOBot-rs: the `#[repr(C)]` payloads, the
//! trace header each one carries, the one place where service names and QoS are defined, and
//! the RGB-D files processes hand each other ([`rgbd`]: recordings, demo bottlenecks).
//!
//! Processes never name a service or set a QoS themselves: they call [`bus::Bus`] with a
//! [`topics::Topic`] type, so two openers of one service cannot disagree on its settings.

pub mod bus;
pub mod convert;
pub mod payloads;
pub mod rgbd;
pub mod text;
pub mod time;
pub mod topics;
pub mod trace;
pub mod wait;

pub use bus::{Bus, BusError};
pub use payloads::*;
pub use rgbd::{DirWriter, RgbdImage, load_rgbd, load_rgbd_files, save_rgbd};
pub use text::FixedStr;
pub use time::monotonic_ns;
pub use trace::{Stage, Trace};
