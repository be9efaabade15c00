//! The `sim` robot backend: the simulator's kinematic arm behind the [`Robot`] trait.

use crate::config::ArmParams;
use crate::robot::{Robot, RobotError, RobotReading};
use motion::Limits;
use nalgebra::{Isometry3, Vector6};
use sim::{ArmSpec, SimArm};

impl ArmParams {
    /// The simulated arm these parameters describe.
    pub fn sim_spec(&self) -> ArmSpec {
        ArmSpec {
            start_pose: self.start_pose.isometry(),
            ee_from_camera: self.ee_from_camera.isometry(),
            limits: self.limits(),
            gripper_speed: self.gripper_speed,
        }
    }

    /// A simulated arm at the start pose, at rest, gripper open.
    pub fn sim_arm(&self) -> SimArm {
        SimArm::new(&self.sim_spec())
    }
}

impl Robot for SimArm {
    fn backend(&self) -> &'static str {
        "sim"
    }

    fn start(&mut self) -> Result<(), RobotError> {
        Ok(())
    }

    fn read(&mut self) -> Result<RobotReading, RobotError> {
        Ok(RobotReading {
            world_from_ee: self.pose(),
            ee_twist: self.twist(),
            gripper: self.gripper(),
            workspace_clamped: self.clamped(),
            measured_ns: None,
        })
    }

    fn command(&mut self, twist: &Vector6<f64>, gripper: f32, dt: f64) -> Result<(), RobotError> {
        self.step(twist, gripper, dt);
        Ok(())
    }

    fn ee_from_camera(&self) -> Isometry3<f64> {
        SimArm::ee_from_camera(self)
    }

    fn limits(&self) -> Limits {
        SimArm::limits(self)
    }

    fn teleport(&mut self, pose: &Isometry3<f64>) -> Result<(), RobotError> {
        SimArm::teleport(self, pose).map_err(RobotError::Rejected)
    }

    fn stop(&mut self) {}
}
