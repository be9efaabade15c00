//! The major axis of an outline across the vertical: what fixes the yaw of an elongated
//! object (a round one has none to speak of, and its handle or mirror axis takes over).

use nalgebra::{Point3, Unit, Vector3};

/// The principal direction of an outline's points across the vertical.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MajorAxis {
    /// Unit direction (sign arbitrary: an axis has no direction), camera frame.
    pub axis: Unit<Vector3<f64>>,
    /// Ratio of the principal spreads (1: round).
    pub elongation: f64,
}

/// The major axis of `points` about `centroid`, across `vertical`, from their second
/// moments. None when `vertical` is the camera's x (no horizontal basis from it).
pub fn major_axis(
    points: &[Point3<f64>],
    centroid: &Point3<f64>,
    vertical: &Unit<Vector3<f64>>,
) -> Option<MajorAxis> {
    let n = points.len() as f64;
    // A basis across the vertical: the camera's x made horizontal, and its perpendicular.
    let e1 = Unit::try_new(Vector3::x() - vertical.into_inner() * vertical.x, 1e-6)?;
    let e2 = vertical.cross(&e1);
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for p in points {
        let q = p - centroid;
        let (a, b) = (q.dot(&e1), q.dot(&e2));
        sxx += a * a;
        syy += b * b;
        sxy += a * b;
    }
    let (sxx, syy, sxy) = (sxx / n, syy / n, sxy / n);
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let half = (sxx + syy) / 2.0;
    let spread = (half * half - (sxx * syy - sxy * sxy)).max(0.0).sqrt();
    Some(MajorAxis {
        axis: Unit::new_normalize(e1.into_inner() * angle.cos() + e2 * angle.sin()),
        elongation: ((half + spread) / (half - spread).max(1e-12)).sqrt(),
    })
}
