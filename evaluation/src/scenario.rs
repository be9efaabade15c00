//! Rendered alignment trials with known ground truth (the `sim` crate's renderer): one object on
//! the textured table, seen top-down from the arm's start pose, then moved by a known planar
//! motion (or swapped for another object of its class).
//!
//! Ground truth: the camera stays at `C` (world-from-camera) and the object moves by the world
//! motion `M`, so object points obey `P_live = C⁻¹ M C P_bottleneck`: the true `camera_delta`
//! is `C⁻¹ M C`.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use shm_types::RgbdImage;
use sim::Scene;
use std::path::Path;

/// Objects used in tests and benches: (class, first image, another image of the class, width m).
pub const OBJECTS: &[(&str, &str, &str, f64)] = &[
    (
        "apple",
        "food/fruit/an_apple_01.png",
        "food/fruit/another_apple_01.png",
        0.12,
    ),
    (
        "mug",
        "food/beverages/mug.png",
        "food/beverages/kubek_herbaty_-_mug_of__01.png",
        0.12,
    ),
    (
        "pear",
        "food/fruit/pear.png",
        "food/fruit/green_pear_01.png",
        0.10,
    ),
];

/// Why a scenario could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The scene failed to load (e.g. clip-art could not be fetched).
    #[error("scene: {0}")]
    Scene(#[from] sim::scene::SceneError),
    /// The renderer failed.
    #[error("render: {0}")]
    Render(#[from] sim::render::RenderError),
}

/// A one-object tabletop scene with `image` (an `openclipart:` path below `png/`) at (x, y, yaw).
pub fn tabletop(
    image: &str,
    width: f64,
    x: f64,
    y: f64,
    yaw_deg: f64,
    table_seed: u64,
) -> Result<Scene, ScenarioError> {
    let text = format!(
        r#"
[table]
size = [1.2, 0.8]
pattern = "wood"
seed = {table_seed}

[[object]]
class = "object"
image = "openclipart:{image}"
width = {width}
height = 0.03
pose = {{ x = {x}, y = {y}, yaw_deg = {yaw_deg} }}

[camera]
fx = 615.0
fy = 615.0
cx = 319.5
cy = 239.5

[arm]
start_pose = {{ xyz = [0.0, 0.0, 0.43], rpy_deg = [180.0, 0.0, 0.0] }}
ee_from_camera = {{ xyz = [0.0, 0.0, 0.0], rpy_deg = [0.0, 0.0, 0.0] }}
"#
    );
    Ok(Scene::from_toml(&text, Path::new("scenario.toml"))?)
}

/// Renders `scene` from `world_from_camera`.
pub fn render(
    scene: &Scene,
    world_from_camera: &Isometry3<f64>,
) -> Result<RgbdImage, ScenarioError> {
    let cam = &scene.camera;
    let n = cam.width as usize * cam.height as usize;
    let (mut rgb, mut depth) = (vec![0u8; n * 3], vec![0u16; n]);
    sim::render(scene, world_from_camera, &mut rgb, &mut depth)?;
    Ok(RgbdImage {
        width: cam.width,
        height: cam.height,
        intrinsics: cam.intrinsics,
        depth_scale: 0.001,
        rgb,
        depth,
        world_from_camera: Some(*world_from_camera),
        world_from_ee: None,
        seq: 0,
    })
}

/// A planar object motion in the world: translation (x, y) metres, yaw degrees about the
/// object's own centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    /// x, metres.
    pub dx: f64,
    /// y, metres.
    pub dy: f64,
    /// Yaw, degrees.
    pub yaw_deg: f64,
}

/// One trial: bottleneck and live images and the true camera delta.
#[derive(Debug, Clone)]
pub struct Trial {
    /// Bottleneck observation.
    pub bottleneck: RgbdImage,
    /// Live observation.
    pub live: RgbdImage,
    /// True `camera_delta` (pose of the bottleneck camera in the live camera frame).
    pub truth: Isometry3<f64>,
    /// Object centre in the bottleneck camera frame (where errors are measured).
    pub object_in_bottleneck: Point3<f64>,
}

/// Object at `(x0, y0, yaw0)` in the bottleneck, moved by `motion` in the live view; the live
/// view shows `live_image` (the same image, or another of the class).
pub fn trial(
    image: &str,
    live_image: &str,
    width: f64,
    start: (f64, f64, f64),
    motion: Motion,
) -> Result<Trial, ScenarioError> {
    let (x0, y0, yaw0) = start;
    let scene_b = tabletop(image, width, x0, y0, yaw0, 1)?;
    let camera = scene_b.start_camera_pose();
    let scene_l = tabletop(
        live_image,
        width,
        x0 + motion.dx,
        y0 + motion.dy,
        yaw0 + motion.yaw_deg,
        1,
    )?;
    let before = scene_b.object_world_poses()[0];
    let after = scene_l.object_world_poses()[0];
    let world_motion = after * before.inverse();
    let truth = camera.inverse() * world_motion * camera;
    Ok(Trial {
        bottleneck: render(&scene_b, &camera)?,
        live: render(&scene_l, &camera)?,
        truth,
        object_in_bottleneck: camera.inverse() * Point3::from(before.translation.vector),
    })
}

/// Errors of an estimate: (object-centre displacement error in metres, rotation error in
/// degrees). The translation is compared where the object is, not at the camera origin, so a
/// small rotation error does not masquerade as a large translation error.
pub fn errors(
    estimate: &Isometry3<f64>,
    truth: &Isometry3<f64>,
    object: &Point3<f64>,
) -> (f64, f64) {
    let t = (estimate * object - truth * object).norm();
    let r = estimate.rotation.angle_to(&truth.rotation).to_degrees();
    (t, r)
}

/// A camera motion as an isometry (for tests that move the camera instead of the object).
pub fn camera_motion(
    dx: f64,
    dy: f64,
    dz: f64,
    roll_deg: f64,
    pitch_deg: f64,
    yaw_deg: f64,
) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(Vector3::new(dx, dy, dz)),
        UnitQuaternion::from_euler_angles(
            roll_deg.to_radians(),
            pitch_deg.to_radians(),
            yaw_deg.to_radians(),
        ),
    )
}
