//! An arm's motion limits, and velocity and acceleration limiting of twists: the one place
//! that decides how fast a twist may change, used by the controller (what it sends) and the
//! simulated arm (what it can do).

use crate::geometry::{join, split};
use nalgebra::{Vector3, Vector6};

/// Motion limits of an arm, as the controller needs them (SI units, radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Linear speed limit, m/s.
    pub linear_speed: f64,
    /// Angular speed limit, rad/s.
    pub angular_speed: f64,
    /// Linear acceleration limit, m/s^2.
    pub linear_accel: f64,
    /// Angular acceleration limit, rad/s^2.
    pub angular_accel: f64,
    /// Workspace box lower corner.
    pub workspace_min: Vector3<f64>,
    /// Workspace box upper corner.
    pub workspace_max: Vector3<f64>,
}

impl Limits {
    /// Whether `p` lies in the workspace box.
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.workspace_min[i] && p[i] <= self.workspace_max[i])
    }
}

/// Shapes a stream of desired twists into one that respects speed and acceleration limits.
#[derive(Debug, Clone)]
pub struct TwistLimiter {
    limits: Limits,
    current: Vector6<f64>,
}

/// Scales `v` down to norm `max` if it is longer.
pub fn cap_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > max && n > 0.0 { v * (max / n) } else { v }
}

impl TwistLimiter {
    /// A limiter at rest.
    pub fn new(limits: Limits) -> Self {
        Self {
            limits,
            current: Vector6::zeros(),
        }
    }

    /// The last twist it let through.
    pub fn current(&self) -> Vector6<f64> {
        self.current
    }

    /// The limits it applies.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Overrides the current twist (after a teleport or a workspace clamp).
    pub fn set_current(&mut self, twist: Vector6<f64>) {
        self.current = twist;
    }

    /// The twist closest to `desired` reachable from the current one within `dt` seconds.
    /// A non-finite `desired` is treated as zero: unsure means stop.
    pub fn apply(&mut self, desired: &Vector6<f64>, dt: f64) -> Vector6<f64> {
        let desired = if desired.iter().all(|v| v.is_finite()) {
            *desired
        } else {
            Vector6::zeros()
        };
        let (lin, ang) = split(&desired);
        let lin = cap_norm(lin, self.limits.linear_speed);
        let ang = cap_norm(ang, self.limits.angular_speed);
        let (cur_lin, cur_ang) = split(&self.current);
        let dt = dt.max(0.0);
        let lin = cur_lin + cap_norm(lin - cur_lin, self.limits.linear_accel * dt);
        let ang = cur_ang + cap_norm(ang - cur_ang, self.limits.angular_accel * dt);
        self.current = join(&lin, &ang);
        self.current
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn limits() -> Limits {
        Limits {
            linear_speed: 0.5,
            angular_speed: 2.0,
            linear_accel: 2.0,
            angular_accel: 8.0,
            workspace_min: Vector3::new(-1.0, -1.0, 0.0),
            workspace_max: Vector3::new(1.0, 1.0, 1.0),
        }
    }

    #[test]
    fn ramps_at_accel_limit_then_caps_speed() {
        let mut l = TwistLimiter::new(limits());
        let want = Vector6::new(10.0, 0.0, 0.0, 0.0, 0.0, 100.0);
        let t = l.apply(&want, 0.01);
        assert!((t[0] - 0.02).abs() < 1e-12 && (t[5] - 0.08).abs() < 1e-12);
        for _ in 0..1000 {
            l.apply(&want, 0.01);
        }
        let t = l.current();
        assert!((t[0] - 0.5).abs() < 1e-12 && (t[5] - 2.0).abs() < 1e-12);
    }

    #[test]
    fn nan_means_decelerate() {
        let mut l = TwistLimiter::new(limits());
        l.set_current(Vector6::new(0.5, 0.0, 0.0, 0.0, 0.0, 0.0));
        let t = l.apply(&Vector6::repeat(f64::NAN), 0.01);
        assert!((t[0] - 0.48).abs() < 1e-12);
    }
}
