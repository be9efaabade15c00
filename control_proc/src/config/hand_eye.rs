//! Poses and the hand-eye calibration as the config writes them (`ee_from_camera`), checked
//! to be proper rotations.

use super::ConfigError;
use motion::geometry::pose_from_xyz_rpy_deg;
use nalgebra::{Isometry3, Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use std::path::Path;

/// A pose in a TOML file: position in metres, roll/pitch/yaw in degrees (`Rz Ry Rx`).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PoseSpec {
    /// Position, metres.
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw, degrees.
    pub rpy_deg: [f64; 3],
}

impl PoseSpec {
    /// As an isometry.
    pub fn isometry(&self) -> Isometry3<f64> {
        pose_from_xyz_rpy_deg(self.xyz, self.rpy_deg)
    }
}

/// The hand-eye calibration (`[control] ee_from_camera`): end-effector-from-camera, the
/// translation in metres and the rotation in exactly one of three forms, as calibration
/// tools print it:
///
/// ```toml
/// ee_from_camera = { xyz = [0.0, 0.06, -0.10], rpy_deg = [0.0, 0.0, 0.0] }
/// ee_from_camera = { xyz = [0.0, 0.06, -0.10], quat_xyzw = [0.0, 0.0, 0.0, 1.0] }
/// ee_from_camera = { xyz = [0.0, 0.06, -0.10], rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]] }
/// ```
///
/// A matrix must be a proper rotation (orthonormal rows, determinant +1) and a quaternion of
/// unit length, both to [`HAND_EYE_TOLERANCE`]: a reflection or a scaled matrix from a bad
/// calibration would silently mirror or shrink every alignment target.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HandEyeSpec {
    /// Translation, metres.
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw, degrees (`Rz Ry Rx`).
    pub rpy_deg: Option<[f64; 3]>,
    /// Unit quaternion `[x, y, z, w]`.
    pub quat_xyzw: Option<[f64; 4]>,
    /// Rotation matrix, row by row.
    pub rotation: Option<[[f64; 3]; 3]>,
}

/// How far a configured rotation may be from orthonormal / unit length.
pub const HAND_EYE_TOLERANCE: f64 = 1e-6;

impl HandEyeSpec {
    /// The extrinsic, or why it is not one; `path` and `field` name it in the error.
    pub fn isometry(&self, path: &Path, field: &str) -> Result<Isometry3<f64>, ConfigError> {
        let invalid = |message: String| ConfigError::invalid(path, field, message);
        if !self.xyz.iter().all(|v| v.is_finite()) {
            return Err(invalid(format!("xyz must be finite, got {:?}", self.xyz)));
        }
        let rotation = match (self.rpy_deg, self.quat_xyzw, self.rotation) {
            (Some(rpy), None, None) => {
                if !rpy.iter().all(|v| v.is_finite()) {
                    return Err(invalid(format!("rpy_deg must be finite, got {rpy:?}")));
                }
                pose_from_xyz_rpy_deg(self.xyz, rpy).rotation
            }
            (None, Some(q), None) => unit_quaternion(q).map_err(invalid)?,
            (None, None, Some(m)) => proper_rotation(m).map_err(invalid)?,
            _ => {
                return Err(invalid(
                    "needs exactly one of rpy_deg, quat_xyzw or rotation".into(),
                ));
            }
        };
        Ok(Isometry3::from_parts(
            Vector3::from(self.xyz).into(),
            rotation,
        ))
    }
}

/// A quaternion `[x, y, z, w]` of unit length.
fn unit_quaternion(q: [f64; 4]) -> Result<UnitQuaternion<f64>, String> {
    let [x, y, z, w] = q;
    let norm = (x * x + y * y + z * z + w * w).sqrt();
    if !(norm.is_finite() && (norm - 1.0).abs() <= HAND_EYE_TOLERANCE) {
        return Err(format!(
            "quat_xyzw {q:?} has length {norm}, not 1: not a rotation"
        ));
    }
    Ok(UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)))
}

/// A row-major matrix that is a proper rotation.
fn proper_rotation(rows: [[f64; 3]; 3]) -> Result<UnitQuaternion<f64>, String> {
    let m = Matrix3::from_fn(|r, c| rows[r][c]);
    if !m.iter().all(|v| v.is_finite()) {
        return Err(format!("rotation {rows:?} must be finite"));
    }
    let off = (m.transpose() * m - Matrix3::identity()).abs().max();
    if off > HAND_EYE_TOLERANCE {
        return Err(format!(
            "rotation {rows:?} is not orthonormal (R^T R differs from I by {off:.2e})"
        ));
    }
    let det = m.determinant();
    if det < 0.0 {
        return Err(format!(
            "rotation {rows:?} has determinant {det:.6}: a reflection, not a rotation              (a camera axis flipped in the calibration?)"
        ));
    }
    Ok(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(m),
    ))
}
