//! Fixtures shared by the integration tests: small scenes around the real clip-art apple.

#![allow(dead_code)]

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use sim::Scene;
use std::path::{Path, PathBuf};

/// The apple used everywhere (fetched into the cache on first use).
pub const APPLE: &str = "openclipart:food/fruit/an_apple_01.png";

/// A scene file text with one apple at (x, y, yaw_deg), 12 cm wide, top face 3 cm high.
pub fn apple_scene_text(x: f64, y: f64, yaw_deg: f64) -> String {
    format!(
        r#"
[table]
size = [1.2, 0.8]
seed = 3

[[object]]
class = "apple"
image = "{APPLE}"
width = 0.12
height = 0.03
pose = {{ x = {x}, y = {y}, yaw_deg = {yaw_deg} }}

[arm]
start_pose = {{ xyz = [0.0, 0.0, 0.4], rpy_deg = [180.0, 0.0, 0.0] }}
"#
    )
}

/// Parses scene text as a file in a temporary folder.
pub fn scene_from(text: &str) -> Scene {
    Scene::from_toml(text, &fake_path()).expect("fixture scene must load")
}

/// A path for scenes parsed from text (relative images would be looked up beside it).
pub fn fake_path() -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join("scene.toml")
}

/// A camera `height` metres above (x, y), looking straight down, image x along world x.
pub fn top_down(x: f64, y: f64, height: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, height),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
    )
}

/// Output buffers for `scene`'s camera.
pub fn buffers(scene: &Scene) -> (Vec<u8>, Vec<u16>) {
    let n = scene.camera.width as usize * scene.camera.height as usize;
    (vec![0; n * 3], vec![0; n])
}
