//! The processes' default names: iceoryx2 node name, heartbeat name and command address.
//! `dinobot.toml`'s `[[process]] name` may choose others; these are what `--name` defaults to.

/// The camera process.
pub const CAMERA: &str = "camera";
/// The perception process.
pub const PERCEPTION: &str = "perception";
/// The control process.
pub const CONTROL: &str = "control";
