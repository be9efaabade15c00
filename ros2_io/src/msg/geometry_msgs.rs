//! `geometry_msgs`: velocities, poses and transforms.

use super::std_msgs::Header;
use serde::{Deserialize, Serialize};

/// `geometry_msgs/msg/Vector3`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Point`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`: note the order, x y z then w.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/msg/Twist`: linear (m/s) and angular (rad/s) velocity.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistStamped`: a twist expressed in `header.frame_id`
/// (MoveIt Servo's command input).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistStamped {
    pub header: Header,
    pub twist: Twist,
}

/// `geometry_msgs/msg/Pose`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`: a pose in `header.frame_id`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: `child_frame_id`'s pose in `header.frame_id`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

super::ros_message!(
    "geometry_msgs": Vector3, Point, Quaternion, Twist, TwistStamped, Pose, PoseStamped,
    Transform, TransformStamped,
);

impl Twist {
    /// From the project's `[vx, vy, vz, wx, wy, wz]`.
    pub fn from_array(v: [f64; 6]) -> Self {
        Twist {
            linear: Vector3 {
                x: v[0],
                y: v[1],
                z: v[2],
            },
            angular: Vector3 {
                x: v[3],
                y: v[4],
                z: v[5],
            },
        }
    }

    /// As the project's `[vx, vy, vz, wx, wy, wz]`.
    pub fn to_array(self) -> [f64; 6] {
        let (l, a) = (self.linear, self.angular);
        [l.x, l.y, l.z, a.x, a.y, a.z]
    }
}

impl Pose {
    /// From a translation and a unit quaternion `[x, y, z, w]`.
    pub fn new(t: [f64; 3], q_xyzw: [f64; 4]) -> Self {
        Pose {
            position: Point {
                x: t[0],
                y: t[1],
                z: t[2],
            },
            orientation: Quaternion {
                x: q_xyzw[0],
                y: q_xyzw[1],
                z: q_xyzw[2],
                w: q_xyzw[3],
            },
        }
    }
}

impl From<Pose> for Transform {
    fn from(p: Pose) -> Self {
        let t = p.position;
        Transform {
            translation: Vector3 {
                x: t.x,
                y: t.y,
                z: t.z,
            },
            rotation: p.orientation,
        }
    }
}

impl From<Transform> for Pose {
    fn from(t: Transform) -> Self {
        let v = t.translation;
        Pose {
            position: Point {
                x: v.x,
                y: v.y,
                z: v.z,
            },
            orientation: t.rotation,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{builtin_interfaces::Time, cdr};

    fn header(frame: &str) -> Header {
        Header::new(Time { sec: 1, nanosec: 2 }, frame)
    }

    fn doubles(bytes: &[u8]) -> Vec<f64> {
        bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect()
    }

    #[test]
    fn a_twist_is_six_doubles_linear_first() {
        let twist = Twist::from_array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let bytes = cdr::round_trip(&twist);
        assert_eq!(doubles(&bytes[4..]), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(twist.to_array(), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn a_stamped_twist_pads_its_doubles_to_eight_after_the_frame_name() {
        let m = TwistStamped {
            header: header("tool0"),
            twist: Twist::from_array([0.5; 6]),
        };
        let bytes = cdr::round_trip(&m);
        // 4+4 stamp, 4+6 "tool0\0" = 18 bytes of body, padded to 24, then 48 of twist.
        assert_eq!(bytes.len(), 4 + 24 + 48);
        assert_eq!(doubles(&bytes[4 + 24..]), [0.5; 6]);
    }

    #[test]
    fn pose_and_pose_stamped_round_trip_with_w_last() {
        let pose = Pose::new([0.1, 0.2, 0.3], [0.0, 0.0, 0.6, 0.8]);
        let bytes = cdr::round_trip(&pose);
        assert_eq!(doubles(&bytes[4..]), [0.1, 0.2, 0.3, 0.0, 0.0, 0.6, 0.8]);
        cdr::round_trip(&PoseStamped {
            header: header("base"),
            pose,
        });
    }

    #[test]
    fn transforms_round_trip_and_convert_to_poses() {
        let pose = Pose::new([0.4, -0.1, 0.5], [1.0, 0.0, 0.0, 0.0]);
        let transform = Transform::from(pose);
        cdr::round_trip(&transform);
        assert_eq!(Pose::from(transform), pose);
        let stamped = TransformStamped {
            header: header("base"),
            child_frame_id: "tool0".into(),
            transform,
        };
        cdr::round_trip(&stamped);
        cdr::round_trip(&Vector3 {
            x: 1.0,
            y: 2.0,
            z: 3.0,
        });
        cdr::round_trip(&Point {
            x: 1.0,
            y: 2.0,
            z: 3.0,
        });
        cdr::round_trip(&Quaternion::default());
    }
}
