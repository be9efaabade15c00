//! Between the simulator's nalgebra types and the wire's messages.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3, Vector6};
use ros2_io::msg::geometry_msgs::{Pose, Twist};

pub fn pose_to_msg(p: &Isometry3<f64>) -> Pose {
    let t = p.translation.vector;
    let q = p.rotation.coords; // x, y, z, w
    Pose::new([t.x, t.y, t.z], [q[0], q[1], q[2], q[3]])
}

/// `None` for a pose that is not finite or whose quaternion is (near) zero.
pub fn pose_from_msg(p: &Pose) -> Option<Isometry3<f64>> {
    let (t, q) = (p.position, p.orientation);
    let q = Quaternion::new(q.w, q.x, q.y, q.z);
    let finite = [t.x, t.y, t.z]
        .iter()
        .chain(q.coords.iter())
        .all(|v| v.is_finite());
    if !finite || q.norm() < 1e-9 {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(t.x, t.y, t.z),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// The yaw (about world z) of a pose's orientation.
pub fn yaw(p: &Isometry3<f64>) -> f64 {
    p.rotation.euler_angles().2
}

/// In which frame a twist command is expressed (its `header.frame_id`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TwistFrame {
    /// The tool frame (also an empty frame id: the project's convention).
    Tool,
    /// The robot's base frame (MoveIt Servo's planning frame).
    Base,
}

impl TwistFrame {
    pub fn of(frame_id: &str) -> Option<Self> {
        match frame_id {
            "" | ros2_io::topics::TOOL_FRAME => Some(TwistFrame::Tool),
            ros2_io::topics::BASE_FRAME => Some(TwistFrame::Base),
            _ => None,
        }
    }
}

/// A commanded twist as the arm takes it: in the tool frame. A base-frame twist (of the tool
/// point) is turned into the tool frame by the arm's rotation; a twist that is not finite
/// is `None`.
pub fn tool_twist(
    twist: &Twist,
    frame: TwistFrame,
    world_from_tool: &Isometry3<f64>,
) -> Option<Vector6<f64>> {
    let v = twist.to_array();
    if !v.iter().all(|x| x.is_finite()) {
        return None;
    }
    let (lin, ang) = (
        Vector3::new(v[0], v[1], v[2]),
        Vector3::new(v[3], v[4], v[5]),
    );
    let (lin, ang) = match frame {
        TwistFrame::Tool => (lin, ang),
        TwistFrame::Base => {
            let r = world_from_tool.rotation;
            (
                r.inverse_transform_vector(&lin),
                r.inverse_transform_vector(&ang),
            )
        }
    };
    Some(Vector6::new(lin.x, lin.y, lin.z, ang.x, ang.y, ang.z))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_round_trip_through_the_message() {
        let p = Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.4, 0.1, -1.2));
        let back = pose_from_msg(&pose_to_msg(&p)).unwrap();
        assert!((back.translation.vector - p.translation.vector).norm() < 1e-15);
        assert!(back.rotation.angle_to(&p.rotation) < 1e-12);
        let mut bad = pose_to_msg(&p);
        bad.orientation.w = f64::NAN;
        assert!(pose_from_msg(&bad).is_none());
    }

    #[test]
    fn a_base_frame_twist_is_turned_into_the_tool_frame() {
        // The tool points down (180 deg about x): base +z is tool -z, base +y is tool -y.
        let tool = Isometry3::new(
            Vector3::new(0.0, 0.0, 0.4),
            Vector3::x() * std::f64::consts::PI,
        );
        let up = Twist::from_array([0.0, 0.1, 0.2, 0.0, 0.0, 0.3]);
        let t = tool_twist(&up, TwistFrame::Base, &tool).unwrap();
        let want = Vector6::new(0.0, -0.1, -0.2, 0.0, 0.0, -0.3);
        assert!((t - want).norm() < 1e-12, "{t}");
        assert_eq!(tool_twist(&up, TwistFrame::Tool, &tool).unwrap()[2], 0.2);
        assert_eq!(TwistFrame::of("camera_link"), None);
        assert!(tool_twist(&Twist::from_array([f64::NAN; 6]), TwistFrame::Tool, &tool).is_none());
    }
}
