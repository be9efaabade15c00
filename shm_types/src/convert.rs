//! The one place where shared-memory arrays become nalgebra types and back.

use crate::payloads::{Intrinsics, Pose};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3, Vector6};

impl From<&Isometry3<f64>> for Pose {
    fn from(iso: &Isometry3<f64>) -> Self {
        let q = iso.rotation.quaternion();
        Pose {
            translation: [iso.translation.x, iso.translation.y, iso.translation.z],
            rotation_xyzw: [q.i, q.j, q.k, q.w],
        }
    }
}

impl From<Isometry3<f64>> for Pose {
    fn from(iso: Isometry3<f64>) -> Self {
        Pose::from(&iso)
    }
}

impl Pose {
    /// As a nalgebra isometry; the quaternion is re-normalised (shared memory carries f64s
    /// written by another process, and a non-unit quaternion would skew every transform).
    pub fn to_isometry(&self) -> Isometry3<f64> {
        let [x, y, z, w] = self.rotation_xyzw;
        let q = Quaternion::new(w, x, y, z);
        let rotation = if q.norm() > 1e-9 && q.coords.iter().all(|v| v.is_finite()) {
            UnitQuaternion::from_quaternion(q)
        } else {
            UnitQuaternion::identity()
        };
        let [tx, ty, tz] = self.translation;
        Isometry3::from_parts(Translation3::new(tx, ty, tz), rotation)
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.translation
            .iter()
            .chain(self.rotation_xyzw.iter())
            .all(|v| v.is_finite())
    }
}

/// A twist array `[vx, vy, vz, wx, wy, wz]` as (linear, angular) vectors.
pub fn twist_parts(t: &[f64; 6]) -> (Vector3<f64>, Vector3<f64>) {
    (
        Vector3::new(t[0], t[1], t[2]),
        Vector3::new(t[3], t[4], t[5]),
    )
}

/// A twist vector as the shared-memory array.
pub fn twist_array(v: &Vector6<f64>) -> [f64; 6] {
    [v[0], v[1], v[2], v[3], v[4], v[5]]
}

impl Intrinsics {
    /// Projects a camera-frame point to pixel coordinates (None behind the camera).
    pub fn project(&self, p: &nalgebra::Point3<f64>) -> Option<(f64, f64)> {
        (p.z > 1e-9).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// Back-projects pixel `(u, v)` at depth `z` metres to a camera-frame point.
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> nalgebra::Point3<f64> {
        nalgebra::Point3::new((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_round_trip() {
        let iso = Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.2, 0.1, -0.4));
        let back = Pose::from(&iso).to_isometry();
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-12);
    }

    #[test]
    fn bad_quaternion_becomes_identity() {
        let p = Pose {
            translation: [0.0; 3],
            rotation_xyzw: [f64::NAN, 0.0, 0.0, 1.0],
        };
        assert_eq!(p.to_isometry().rotation, UnitQuaternion::identity());
        assert!(!p.is_finite());
    }

    #[test]
    fn project_unproject() {
        let k = Intrinsics {
            fx: 600.0,
            fy: 600.0,
            cx: 320.0,
            cy: 240.0,
        };
        let p = k.unproject(100.0, 50.0, 0.5);
        let (u, v) = k.project(&p).unwrap();
        assert!((u - 100.0).abs() < 1e-9 && (v - 50.0).abs() < 1e-9);
    }
}
