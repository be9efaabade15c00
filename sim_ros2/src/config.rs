//! `sim_ros2`'s part of `dinobot.toml`: the `[sim_ros2]` table, `[sim] scene` (the scene
//! and its `[arm]`) and `[ros2]` (the DDS participant).
//!
//! ```toml
//! [sim_ros2]
//! arm_rate_hz = 500.0        # the arm integrates twists and publishes its pose this often
//! camera_rate_hz = 30.0      # rendered frames per second
//! command_timeout_ms = 100   # no twist this long: the arm is commanded to rest (as MoveIt
//!                            # Servo's incoming_command_timeout)
//! tf_every = 5               # publish /tf every this many arm cycles (the pose topic every cycle)
//! supersample = 1            # colour rays per pixel along each axis (1..=4)
//! ```
//!
//! Topics are `ros2_io::topics`' defaults: the pipeline's `[camera.ros2]` and `[control.ros2]`
//! must name the same ones (their defaults do).

use anyhow::{Context as _, Result, bail};
use control_proc::ArmParams;
use node::config::ConfigError;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The `[sim_ros2]` table.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimRos2Config {
    #[serde(default = "arm_rate_hz")]
    pub arm_rate_hz: f64,
    #[serde(default = "camera_rate_hz")]
    pub camera_rate_hz: f64,
    #[serde(default = "command_timeout_ms")]
    pub command_timeout_ms: u64,
    #[serde(default = "tf_every")]
    pub tf_every: u32,
    #[serde(default = "one")]
    pub supersample: u32,
}

fn arm_rate_hz() -> f64 {
    500.0
}
fn camera_rate_hz() -> f64 {
    30.0
}
fn command_timeout_ms() -> u64 {
    100
}
fn tf_every() -> u32 {
    5
}
fn one() -> u32 {
    1
}

impl Default for SimRos2Config {
    fn default() -> Self {
        SimRos2Config {
            arm_rate_hz: arm_rate_hz(),
            camera_rate_hz: camera_rate_hz(),
            command_timeout_ms: command_timeout_ms(),
            tf_every: tf_every(),
            supersample: one(),
        }
    }
}

/// Everything the simulator needs, read from the config file.
#[derive(Debug, Clone)]
pub struct Config {
    pub sim: SimRos2Config,
    pub wire: ros2_io::WireConfig,
    pub scene: PathBuf,
    pub arm: ArmParams,
}

impl Config {
    pub fn load(path: &Path) -> Result<Self> {
        let text = node::config::read(path)?;
        Self::from_toml(&text, path)
    }

    pub fn from_toml(text: &str, path: &Path) -> Result<Self> {
        let invalid = |key: &str, problem: String| ConfigError::invalid(path, key, problem);
        let sim: SimRos2Config = node::config::table(path, text, "sim_ros2")?.unwrap_or_default();
        for (key, hz, max) in [
            ("sim_ros2.arm_rate_hz", sim.arm_rate_hz, 2000.0),
            ("sim_ros2.camera_rate_hz", sim.camera_rate_hz, 120.0),
        ] {
            if !(hz.is_finite() && hz > 0.0 && hz <= max) {
                return Err(invalid(key, format!("must be in (0, {max}] Hz, got {hz}")).into());
            }
        }
        if sim.command_timeout_ms == 0 {
            return Err(invalid("sim_ros2.command_timeout_ms", "must be at least 1".into()).into());
        }
        if sim.tf_every == 0 {
            return Err(invalid("sim_ros2.tf_every", "must be at least 1".into()).into());
        }
        if !(1..=4).contains(&sim.supersample) {
            return Err(invalid(
                "sim_ros2.supersample",
                format!("must be 1..=4, got {}", sim.supersample),
            )
            .into());
        }
        let wire: ros2_io::WireConfig =
            node::config::table(path, text, "ros2")?.unwrap_or_default();
        if let Err(problem) = wire.check() {
            return Err(invalid("ros2.domain_id", problem).into());
        }
        // `[sim]` holds other processes' keys too: only `scene` is read.
        let table: Option<toml::Value> = node::config::table(path, text, "sim")?;
        let Some(toml::Value::String(scene)) = table.as_ref().and_then(|s| s.get("scene")) else {
            bail!(invalid("sim.scene", "is required: the scene the simulator plays (e.g. scene = \"scenes/tabletop.toml\")".into()));
        };
        let scene = path.parent().unwrap_or(Path::new(".")).join(scene);
        let scene_text = node::config::read(&scene)?;
        let arm = control_proc::config::parse_arm(&scene, &scene_text)
            .with_context(|| format!("the arm of scene {}", scene.display()))?;
        Ok(Config {
            sim,
            wire,
            scene,
            arm,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_keys_and_rates_are_refused_naming_the_key() {
        let path = Path::new("/nonexistent/dinobot.toml");
        let e = Config::from_toml("[sim_ros2]\narm_rate_hz = 0.0\n", path).unwrap_err();
        assert!(e.to_string().contains("sim_ros2.arm_rate_hz"), "{e}");
        let e = Config::from_toml("[sim_ros2]\ncamera_hz = 30.0\n", path).unwrap_err();
        assert!(format!("{e:#}").contains("camera_hz"), "{e:#}");
        let e = Config::from_toml("[sim_ros2]\n", path).unwrap_err();
        assert!(e.to_string().contains("sim.scene"), "{e}");
    }
}
