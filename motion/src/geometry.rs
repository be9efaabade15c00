//! SE(3) helpers the controller and the simulated arm share: the exponential map for exact
//! twist integration, pose errors in the end-effector frame, and the yaw part of a rotation.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3, Vector6};

/// The transform reached by holding the body twist `twist` (`[v; w]`, end-effector frame) for
/// `dt` seconds: `exp(dt * twist^)` on SE(3), exact for any rotation angle.
pub fn se3_exp(twist: &Vector6<f64>, dt: f64) -> Isometry3<f64> {
    let v = Vector3::new(twist[0], twist[1], twist[2]) * dt;
    let w = Vector3::new(twist[3], twist[4], twist[5]) * dt;
    let theta = w.norm();
    let rotation = UnitQuaternion::from_scaled_axis(w);
    let k = w.cross_matrix();
    // Below ~1e-4 rad the closed-form coefficients lose precision; their Taylor series is exact
    // to f64 there.
    let (a, b) = if theta < 1e-4 {
        let t2 = theta * theta;
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        let t2 = theta * theta;
        (
            (1.0 - theta.cos()) / t2,
            (theta - theta.sin()) / (t2 * theta),
        )
    };
    let left_jacobian = Matrix3::identity() + k * a + k * k * b;
    Isometry3::from_parts(Translation3::from(left_jacobian * v), rotation)
}

/// How far `target` is from `current`, expressed in the current end-effector frame:
/// (translation error, rotation error as a scaled axis).
///
/// The translation is the world offset rotated into the ee frame, so commanding a body
/// velocity along it moves the tool on the straight world line to the target.
pub fn pose_error(
    current: &Isometry3<f64>,
    target: &Isometry3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let world_offset = target.translation.vector - current.translation.vector;
    let linear = current.rotation.inverse_transform_vector(&world_offset);
    let angular = (current.rotation.inverse() * target.rotation).scaled_axis();
    (linear, angular)
}

/// The rotation angle of `q` about the world z axis (the twist of a swing-twist
/// decomposition), in radians within (-pi, pi].
pub fn yaw_about_z(q: &UnitQuaternion<f64>) -> f64 {
    let (w, z) = (q.w, q.k);
    if w.abs() < 1e-12 && z.abs() < 1e-12 {
        // A pure half-turn about a horizontal axis has no defined twist about z.
        return 0.0;
    }
    let yaw = 2.0 * z.atan2(w);
    wrap_angle(yaw)
}

/// `a` wrapped into (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut r = a % two_pi;
    if r <= -std::f64::consts::PI {
        r += two_pi;
    } else if r > std::f64::consts::PI {
        r -= two_pi;
    }
    r
}

/// A pose from a position in metres and roll/pitch/yaw in degrees (`R = Rz(yaw) Ry(pitch)
/// Rx(roll)`, the convention of the scene file and `--goal-pose`).
pub fn pose_from_xyz_rpy_deg(xyz: [f64; 3], rpy_deg: [f64; 3]) -> Isometry3<f64> {
    let [r, p, y] = rpy_deg.map(f64::to_radians);
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(r, p, y),
    )
}

/// Splits a twist into (linear, angular).
pub fn split(twist: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>) {
    (
        Vector3::new(twist[0], twist[1], twist[2]),
        Vector3::new(twist[3], twist[4], twist[5]),
    )
}

/// Joins (linear, angular) into a twist.
pub fn join(linear: &Vector3<f64>, angular: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(
        linear.x, linear.y, linear.z, angular.x, angular.y, angular.z,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_of_pure_translation_is_translation() {
        let t = Vector6::new(0.1, -0.2, 0.3, 0.0, 0.0, 0.0);
        let m = se3_exp(&t, 2.0);
        assert!((m.translation.vector - Vector3::new(0.2, -0.4, 0.6)).norm() < 1e-15);
        assert!(m.rotation.angle() < 1e-15);
    }

    #[test]
    fn exp_composes_additively_along_one_twist() {
        let t = Vector6::new(0.3, 0.1, -0.2, 0.4, -0.7, 1.1);
        let once = se3_exp(&t, 1.0);
        let mut stepped = Isometry3::identity();
        for _ in 0..1000 {
            stepped *= se3_exp(&t, 1e-3);
        }
        assert!((once.translation.vector - stepped.translation.vector).norm() < 1e-12);
        assert!(once.rotation.angle_to(&stepped.rotation) < 1e-12);
    }

    #[test]
    fn yaw_extraction_ignores_swing() {
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7)
            * UnitQuaternion::from_euler_angles(0.2, 0.0, 0.0);
        assert!((yaw_about_z(&q) - 0.7).abs() < 1e-12);
        assert!((wrap_angle(3.5) - (3.5 - std::f64::consts::TAU)).abs() < 1e-12);
    }

    #[test]
    fn pose_error_is_zero_at_target_and_in_ee_frame() {
        let cur = pose_from_xyz_rpy_deg([0.0, 0.0, 0.45], [180.0, 0.0, 0.0]);
        let (l, a) = pose_error(&cur, &cur);
        assert!(l.norm() < 1e-15 && a.norm() < 1e-15);
        let below = pose_from_xyz_rpy_deg([0.0, 0.0, 0.35], [180.0, 0.0, 0.0]);
        let (l, _) = pose_error(&cur, &below);
        // Ee z points down at the start pose: going down is +z in the ee frame.
        assert!((l - Vector3::new(0.0, 0.0, 0.1)).norm() < 1e-12);
    }
}
