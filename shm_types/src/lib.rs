//! Everything that crosses a process boundary in DINOBot-rs: the `#[repr(C)]` payloads, the
//! trace header each one carries, and the one place where service names and QoS are defined.
//!
//! Processes never name a service or set a QoS themselves: they call [`bus::Bus`] with a
//! [`topics::Topic`] type, so two openers of one service cannot disagree on its settings.

pub mod bus;
pub mod convert;
pub mod payloads;
pub mod text;
pub mod time;
pub mod topics;
pub mod trace;
pub mod wait;

pub use bus::{Bus, BusError};
pub use payloads::*;
pub use text::FixedStr;
pub use time::monotonic_ns;
pub use trace::{Stage, Trace};
