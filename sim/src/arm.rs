//! The simulated arm: integrates end-effector twists exactly on SE(3) within speed,
//! acceleration and workspace limits, with a gripper that moves at a finite speed.

use motion::Limits;
use motion::geometry::{join, se3_exp, split};
use motion::limits::TwistLimiter;
use nalgebra::{Isometry3, Vector6};

/// What the simulated arm is: where it starts, where its camera sits, how fast it may move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSpec {
    /// World-from-ee pose it starts at.
    pub start_pose: Isometry3<f64>,
    /// End-effector-from-camera extrinsic.
    pub ee_from_camera: Isometry3<f64>,
    /// Speed, acceleration and workspace limits.
    pub limits: Limits,
    /// Gripper speed in strokes per second.
    pub gripper_speed: f64,
}

/// A kinematic arm that does what it is told as far as its limits allow.
#[derive(Debug, Clone)]
pub struct SimArm {
    pose: Isometry3<f64>,
    ee_from_camera: Isometry3<f64>,
    drive: TwistLimiter,
    gripper: f32,
    gripper_target: f32,
    gripper_speed: f64,
    clamped: bool,
    clamp_count: u64,
}

impl SimArm {
    /// An arm at its start pose, at rest, gripper open.
    pub fn new(spec: &ArmSpec) -> Self {
        Self {
            pose: spec.start_pose,
            ee_from_camera: spec.ee_from_camera,
            drive: TwistLimiter::new(spec.limits),
            gripper: 0.0,
            gripper_target: 0.0,
            gripper_speed: spec.gripper_speed,
            clamped: false,
            clamp_count: 0,
        }
    }

    /// World-from-ee pose.
    pub fn pose(&self) -> Isometry3<f64> {
        self.pose
    }

    /// Current twist.
    pub fn twist(&self) -> Vector6<f64> {
        self.drive.current()
    }

    /// Gripper opening.
    pub fn gripper(&self) -> f32 {
        self.gripper
    }

    /// Cycles in which the workspace boundary stopped the arm.
    pub fn clamp_count(&self) -> u64 {
        self.clamp_count
    }

    /// Advances the simulation by `dt` seconds under the commanded twist.
    pub fn step(&mut self, command: &Vector6<f64>, gripper: f32, dt: f64) {
        let dt = dt.max(0.0);
        let twist = self.drive.apply(command, dt);
        // The twist is constant over the step, so the exponential map is the exact motion.
        self.pose *= se3_exp(&twist, dt);
        self.pose.rotation.renormalize();
        self.clamped = self.clamp_to_workspace();
        if self.clamped {
            self.clamp_count += 1;
        }
        self.gripper_target = if gripper.is_finite() {
            gripper.clamp(0.0, 1.0)
        } else {
            self.gripper_target
        };
        let max_move = (self.gripper_speed * dt) as f32;
        let gap = self.gripper_target - self.gripper;
        self.gripper += gap.clamp(-max_move, max_move);
    }

    /// Keeps the ee origin inside the box; velocity into a wall is removed, like a stop.
    fn clamp_to_workspace(&mut self) -> bool {
        let limits = *self.drive.limits();
        let p = &mut self.pose.translation.vector;
        let (lin, ang) = split(&self.drive.current());
        let mut world_lin = self.pose.rotation * lin;
        let mut clamped = false;
        for i in 0..3 {
            if p[i] < limits.workspace_min[i] {
                p[i] = limits.workspace_min[i];
                world_lin[i] = world_lin[i].max(0.0);
                clamped = true;
            } else if p[i] > limits.workspace_max[i] {
                p[i] = limits.workspace_max[i];
                world_lin[i] = world_lin[i].min(0.0);
                clamped = true;
            }
        }
        if clamped {
            let lin = self.pose.rotation.inverse_transform_vector(&world_lin);
            self.drive.set_current(join(&lin, &ang));
        }
        clamped
    }
}

impl SimArm {
    /// Whether the workspace boundary stopped the arm in the last step.
    pub fn clamped(&self) -> bool {
        self.clamped
    }

    /// The end-effector-from-camera extrinsic.
    pub fn ee_from_camera(&self) -> Isometry3<f64> {
        self.ee_from_camera
    }

    /// Its limits.
    pub fn limits(&self) -> Limits {
        *self.drive.limits()
    }

    /// Puts the arm at `pose`, at rest (the simulator's reset); refuses a pose that is not
    /// finite or lies outside the workspace.
    pub fn teleport(&mut self, pose: &Isometry3<f64>) -> Result<(), &'static str> {
        let finite = pose.translation.vector.iter().all(|v| v.is_finite())
            && pose.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Err("teleport pose is not finite");
        }
        if !self.drive.limits().contains(&pose.translation.vector) {
            return Err("teleport pose is outside the workspace");
        }
        self.pose = *pose;
        self.drive.set_current(Vector6::zeros());
        self.clamped = false;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn params() -> ArmSpec {
        ArmSpec {
            start_pose: Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 0.45),
                UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
            ),
            ee_from_camera: Isometry3::identity(),
            limits: Limits {
                linear_speed: 0.5,
                angular_speed: 2.0,
                linear_accel: 2.0,
                angular_accel: 8.0,
                workspace_min: Vector3::new(-0.5, -0.5, 0.05),
                workspace_max: Vector3::new(0.5, 0.5, 0.8),
            },
            gripper_speed: 2.0,
        }
    }

    /// Brings the arm to a constant twist, then resets the pose to `start` without touching
    /// the velocity, so the remaining motion is analytic.
    fn at_speed(twist: Vector6<f64>, start: Isometry3<f64>) -> SimArm {
        let mut arm = SimArm::new(&params());
        arm.drive.set_current(twist);
        arm.pose = start;
        arm
    }

    #[test]
    fn constant_twist_traces_the_analytic_helix() {
        // Body twist: forward along ee x at v while turning about ee z at w. In the plane
        // this is a circle of radius v/w; along ee z it climbs at vz: a helix.
        let (v, vz, w) = (0.2, 0.05, 0.5);
        let start = Isometry3::from_parts(
            Translation3::new(0.1, -0.1, 0.3),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 0.4),
        );
        let twist = Vector6::new(v, 0.0, vz, 0.0, 0.0, w);
        let mut arm = at_speed(twist, start);
        let (dt, steps) = (0.002, 2000);
        for _ in 0..steps {
            arm.step(&twist, 0.0, dt);
        }
        let t = dt * steps as f64;
        let r = v / w;
        let local = Vector3::new(r * (w * t).sin(), r * (1.0 - (w * t).cos()), vz * t);
        let want_p = start.translation.vector + start.rotation * local;
        let want_r = start.rotation * UnitQuaternion::from_euler_angles(0.0, 0.0, w * t);
        let got = arm.pose();
        assert!(
            (got.translation.vector - want_p).norm() < 1e-9,
            "{got} vs {want_p}"
        );
        assert!(got.rotation.angle_to(&want_r) < 1e-9);
        assert!((got.rotation.norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn respects_speed_and_accel_limits() {
        let mut arm = SimArm::new(&params());
        let huge = Vector6::new(5.0, 0.0, 0.0, 0.0, 0.0, 50.0);
        let dt = 0.002;
        let mut prev = arm.twist();
        for _ in 0..500 {
            arm.step(&huge, 0.0, dt);
            let t = arm.twist();
            let (l, a) = split(&t);
            let (dl, da) = split(&(t - prev));
            assert!(l.norm() <= 0.5 + 1e-12 && a.norm() <= 2.0 + 1e-12);
            assert!(dl.norm() <= 2.0 * dt + 1e-12 && da.norm() <= 8.0 * dt + 1e-12);
            prev = t;
        }
        assert!((split(&arm.twist()).0.norm() - 0.5).abs() < 1e-9);
    }

    #[test]
    fn stops_at_the_workspace_wall_and_reports_it() {
        let mut arm = SimArm::new(&params());
        // ee z points down at the start pose: +z in ee is toward the table (floor z = 0.05).
        let down = Vector6::new(0.0, 0.0, 0.3, 0.0, 0.0, 0.0);
        let mut seen = false;
        for _ in 0..2000 {
            arm.step(&down, 0.0, 0.002);
            seen |= arm.clamped();
        }
        assert!(seen && arm.clamp_count() > 0);
        assert!((arm.pose().translation.z - 0.05).abs() < 1e-12);
        // Velocity into the wall is gone even though the command still asks for it.
        let world_v = arm.pose().rotation * split(&arm.twist()).0;
        assert!(world_v.z.abs() < 1e-12);
        // Moving away is still possible.
        for _ in 0..100 {
            arm.step(&-down, 0.0, 0.002);
        }
        assert!(arm.pose().translation.z > 0.05);
    }

    #[test]
    fn gripper_moves_at_finite_speed() {
        let mut arm = SimArm::new(&params());
        arm.step(&Vector6::zeros(), 1.0, 0.1);
        assert!((arm.gripper() - 0.2).abs() < 1e-6);
        for _ in 0..10 {
            arm.step(&Vector6::zeros(), 1.0, 0.1);
        }
        assert_eq!(arm.gripper(), 1.0);
        arm.step(&Vector6::zeros(), 0.0, 0.25);
        assert!((arm.gripper() - 0.5).abs() < 1e-6);
    }

    #[test]
    fn teleport_checks_the_pose() {
        let mut arm = SimArm::new(&params());
        let out = Isometry3::translation(0.0, 0.0, 2.0);
        assert!(arm.teleport(&out).is_err());
        let inside = Isometry3::translation(0.1, 0.1, 0.2);
        arm.teleport(&inside).unwrap();
        assert_eq!(arm.pose(), inside);
    }
}
