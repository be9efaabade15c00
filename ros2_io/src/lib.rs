//! The project's ROS 2 wire: the standard message types it speaks (`msg`), the default topic
//! names both ends agree on (`topics`), QoS profiles (`qos`) and the DDS participant kept on
//! loopback or one configured interface, with typed publishers and subscriptions (`wire`).
//!
//! Pure Rust (`ros2-client` over RustDDS): nothing of ROS needs to be installed. On DDS a ROS 2
//! topic `/x` is named `rt/x`, a type `pkg/msg/T` is `pkg::msg::dds_::T_`, and samples are CDR,
//! little-endian; [`wire::Wire`] applies those conventions.

pub mod msg;
pub mod netns;
pub mod qos;
pub mod topics;
pub mod wire;

pub use qos::{Qos, Reliability};
pub use wire::{Network, Publisher, Subscription, Wire, WireConfig, WireError};
