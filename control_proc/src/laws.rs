//! Control laws: the capped proportional pose law shared by go-to-pose and servoing, and the
//! servo target implied by an alignment estimate.

use motion::Limits;
use motion::geometry::{join, pose_error, yaw_about_z};
use nalgebra::{Isometry3, UnitQuaternion, Vector3, Vector6};

/// Proportional law toward a pose, capped in speed and shaped so the arm can always stop
/// within its acceleration limit (no overshoot from the cap).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseLaw {
    /// Gain on position error, 1/s.
    pub gain_linear: f64,
    /// Gain on rotation error, 1/s.
    pub gain_angular: f64,
    /// Speed cap, m/s.
    pub max_linear_speed: f64,
    /// Angular speed cap, rad/s.
    pub max_angular_speed: f64,
    /// Deceleration the law may plan with, m/s^2.
    pub linear_accel: f64,
    /// Angular deceleration the law may plan with, rad/s^2.
    pub angular_accel: f64,
}

/// Room left below the accel limit, so the limiter never has to cut the planned braking.
const BRAKING_MARGIN: f64 = 0.8;

fn speed_for(error: f64, gain: f64, cap: f64, accel: f64) -> f64 {
    // sqrt(2 a e) is the fastest speed from which the arm can still stop within `error`.
    let braking = (2.0 * accel * BRAKING_MARGIN * error).sqrt();
    (gain * error).min(cap).min(braking)
}

fn toward(error: Vector3<f64>, gain: f64, cap: f64, accel: f64) -> Vector3<f64> {
    let e = error.norm();
    if e < 1e-12 {
        return Vector3::zeros();
    }
    error * (speed_for(e, gain, cap, accel) / e)
}

impl PoseLaw {
    /// A law with the given gains and caps, planning with `limits`' accelerations and never
    /// exceeding `limits`' speeds.
    pub fn new(gains: (f64, f64), caps: (f64, f64), limits: &Limits) -> Self {
        Self {
            gain_linear: gains.0,
            gain_angular: gains.1,
            max_linear_speed: caps.0.min(limits.linear_speed),
            max_angular_speed: caps.1.min(limits.angular_speed),
            linear_accel: limits.linear_accel,
            angular_accel: limits.angular_accel,
        }
    }

    /// The ee-frame twist to command at `current` to approach `target`.
    pub fn twist(&self, current: &Isometry3<f64>, target: &Isometry3<f64>) -> Vector6<f64> {
        let (lin, ang) = pose_error(current, target);
        join(
            &toward(
                lin,
                self.gain_linear,
                self.max_linear_speed,
                self.linear_accel,
            ),
            &toward(
                ang,
                self.gain_angular,
                self.max_angular_speed,
                self.angular_accel,
            ),
        )
    }
}

/// Degrees of freedom a servo corrects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dof {
    /// x, y, z and yaw about world z; roll and pitch stay as they are.
    Four,
    /// The full pose.
    Six,
}

impl Dof {
    /// From a command's `mode` field (4 or 6).
    pub fn from_mode(mode: u32) -> Option<Self> {
        match mode {
            4 => Some(Dof::Four),
            6 => Some(Dof::Six),
            _ => None,
        }
    }
}

/// The world-from-ee pose that makes the camera see what the bottleneck image saw.
///
/// `world_from_camera` is the live camera's pose when the frame was captured and
/// `camera_delta` the bottleneck camera's pose in that live camera frame, so the target camera
/// is `world_from_camera * camera_delta` whatever the arm did since. In 4-DOF mode only the
/// translation and the yaw (about world z) of that correction are kept: the target camera sits
/// where the full target would put it, with the capture-time rotation turned about world z.
pub fn servo_target(
    world_from_camera: &Isometry3<f64>,
    camera_delta: &Isometry3<f64>,
    ee_from_camera: &Isometry3<f64>,
    dof: Dof,
) -> Isometry3<f64> {
    let full_camera = world_from_camera * camera_delta;
    let target_camera = match dof {
        Dof::Six => full_camera,
        Dof::Four => {
            let correction = full_camera.rotation * world_from_camera.rotation.inverse();
            let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_about_z(&correction));
            Isometry3::from_parts(full_camera.translation, yaw * world_from_camera.rotation)
        }
    };
    target_camera * ee_from_camera.inverse()
}

/// Size of a correction: (translation metres, rotation radians).
pub fn correction_size(delta: &Isometry3<f64>) -> (f64, f64) {
    (delta.translation.vector.norm(), delta.rotation.angle())
}

#[cfg(test)]
mod tests {
    use super::*;
    use motion::geometry::pose_from_xyz_rpy_deg;

    fn limits() -> Limits {
        Limits {
            linear_speed: 0.5,
            angular_speed: 2.0,
            linear_accel: 2.0,
            angular_accel: 8.0,
            workspace_min: Vector3::repeat(-1.0),
            workspace_max: Vector3::repeat(1.0),
        }
    }

    /// Camera looking down from 0.45 m: camera x = world x, y = -world y, z = -world z.
    fn looking_down() -> Isometry3<f64> {
        pose_from_xyz_rpy_deg([0.0, 0.0, 0.45], [180.0, 0.0, 0.0])
    }

    fn delta() -> Isometry3<f64> {
        // Turn 10 deg about the optical axis, then tilt 5 deg about camera x; move along the
        // camera axes.
        let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 10f64.to_radians())
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 5f64.to_radians());
        Isometry3::from_parts(nalgebra::Translation3::new(0.02, -0.01, 0.05), r)
    }

    #[test]
    fn six_dof_target_is_the_full_camera_correction() {
        let t = servo_target(&looking_down(), &delta(), &Isometry3::identity(), Dof::Six);
        assert!((t.translation.vector - Vector3::new(0.02, 0.01, 0.40)).norm() < 1e-12);
        let want = looking_down().rotation * delta().rotation;
        assert!(t.rotation.angle_to(&want) < 1e-12);
    }

    #[test]
    fn four_dof_target_keeps_roll_pitch_and_takes_world_yaw() {
        let t = servo_target(&looking_down(), &delta(), &Isometry3::identity(), Dof::Four);
        assert!((t.translation.vector - Vector3::new(0.02, 0.01, 0.40)).norm() < 1e-12);
        // +10 deg about the downward optical axis is -10 deg about world z; the tilt is dropped.
        let want = pose_from_xyz_rpy_deg([0.0; 3], [180.0, 0.0, -10.0]).rotation;
        assert!(
            t.rotation.angle_to(&want) < 1e-12,
            "{}",
            t.rotation.angle_to(&want)
        );
        // The tool still points straight down.
        let z = t.rotation * Vector3::z();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    }

    #[test]
    fn extrinsic_is_undone_to_get_the_ee_target() {
        let ee_from_camera = pose_from_xyz_rpy_deg([0.0, 0.05, 0.1], [0.0, 0.0, 90.0]);
        let world_from_ee = looking_down() * ee_from_camera.inverse();
        let world_from_camera = world_from_ee * ee_from_camera;
        for dof in [Dof::Four, Dof::Six] {
            let t = servo_target(&world_from_camera, &delta(), &ee_from_camera, dof);
            let camera = t * ee_from_camera;
            assert!((camera.translation.vector - Vector3::new(0.02, 0.01, 0.40)).norm() < 1e-12);
        }
        // No correction: the target is where the ee already is.
        let t = servo_target(
            &world_from_camera,
            &Isometry3::identity(),
            &ee_from_camera,
            Dof::Four,
        );
        assert!((t.translation.vector - world_from_ee.translation.vector).norm() < 1e-12);
        assert!(t.rotation.angle_to(&world_from_ee.rotation) < 1e-12);
    }

    #[test]
    fn law_is_capped_and_brakes_near_the_goal() {
        let law = PoseLaw::new((3.0, 3.0), (0.25, 1.0), &limits());
        let cur = looking_down();
        let far = pose_from_xyz_rpy_deg([0.3, 0.0, 0.45], [180.0, 0.0, 0.0]);
        let v = law.twist(&cur, &far);
        assert!((v.fixed_rows::<3>(0).norm() - 0.25).abs() < 1e-12);
        let near = pose_from_xyz_rpy_deg([0.001, 0.0, 0.45], [180.0, 0.0, 0.0]);
        let v = law.twist(&cur, &near);
        assert!((v[0] - 0.003).abs() < 1e-12);
        assert_eq!(law.twist(&cur, &cur), Vector6::zeros());
    }
}
