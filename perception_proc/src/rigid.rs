//! Rigid fits between paired 3D points: least squares (Kabsch/Umeyama with the reflection
//! correction) in 6 DOF, or translation + rotation about a fixed axis (4 DOF), inside RANSAC.
//!
//! Every fit returns `T` with `dst ≈ T * src`.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;

/// Degrees of freedom of the fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
pub enum Dof {
    /// Translation and rotation about one axis (the world vertical): tabletop tasks.
    #[default]
    #[serde(rename = "4")]
    Four,
    /// Full rigid motion.
    #[serde(rename = "6")]
    Six,
}

/// Why no transform could be fitted.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FitError {
    /// Not enough pairs.
    #[error("{got} point pairs, at least {need} needed")]
    TooFewPairs {
        /// Pairs given.
        got: usize,
        /// Pairs needed.
        need: usize,
    },
    /// The points do not span enough space to fix the transform.
    #[error("points are degenerate ({0}); they cannot fix a rigid transform")]
    Degenerate(&'static str),
    /// RANSAC found no consensus.
    #[error("no consensus: best transform explains {best} of {pairs} pairs, {need} needed")]
    NoConsensus {
        /// Inliers of the best hypothesis.
        best: usize,
        /// Pairs given.
        pairs: usize,
        /// Inliers needed.
        need: usize,
    },
}

/// Minimum spread (metres, RMS about the centroid along the second principal axis) below
/// which points count as collinear.
const MIN_SPREAD_M: f64 = 1e-3;

fn centroid(p: &[Point3<f64>]) -> Vector3<f64> {
    p.iter().fold(Vector3::zeros(), |a, q| a + q.coords) / p.len() as f64
}

/// Rejects point sets that cannot pin down a rotation: fewer than 3, or (nearly) collinear.
fn check_spread(src: &[Point3<f64>]) -> Result<(), FitError> {
    if src.len() < 3 {
        return Err(FitError::TooFewPairs {
            got: src.len(),
            need: 3,
        });
    }
    let c = centroid(src);
    let mut cov = Matrix3::zeros();
    for p in src {
        let d = p.coords - c;
        cov += d * d.transpose();
    }
    let mut ev: Vec<f64> = cov.symmetric_eigen().eigenvalues.iter().copied().collect();
    ev.sort_by(|a, b| b.total_cmp(a));
    let rms = |e: f64| (e.max(0.0) / src.len() as f64).sqrt();
    if rms(ev[0]) < MIN_SPREAD_M {
        return Err(FitError::Degenerate("all points coincide"));
    }
    if rms(ev[1]) < MIN_SPREAD_M {
        return Err(FitError::Degenerate("points are collinear"));
    }
    Ok(())
}

/// Least-squares rigid transform in 6 DOF; a reflection (det = -1) is corrected, not returned.
pub fn fit_6dof(src: &[Point3<f64>], dst: &[Point3<f64>]) -> Result<Isometry3<f64>, FitError> {
    check_spread(src)?;
    check_spread(dst)?;
    let (cs, cd) = (centroid(src), centroid(dst));
    let mut h = Matrix3::zeros();
    for (s, d) in src.iter().zip(dst) {
        h += (s.coords - cs) * (d.coords - cd).transpose();
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (
        svd.u.ok_or(FitError::Degenerate("SVD failed"))?,
        svd.v_t.ok_or(FitError::Degenerate("SVD failed"))?,
    );
    let v = v_t.transpose();
    let sign = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, sign)) * u.transpose();
    let rot = UnitQuaternion::from_matrix(&r);
    let t = cd - rot * cs;
    Ok(Isometry3::from_parts(Translation3::from(t), rot))
}

/// Least-squares rigid transform restricted to a rotation about `axis` plus a translation.
pub fn fit_4dof(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    axis: &Unit<Vector3<f64>>,
) -> Result<Isometry3<f64>, FitError> {
    check_spread(src)?;
    check_spread(dst)?;
    let (cs, cd) = (centroid(src), centroid(dst));
    let (mut sin, mut cos) = (0.0, 0.0);
    for (s, d) in src.iter().zip(dst) {
        // Components perpendicular to the axis; the optimal angle maximises sum d.(R s).
        let a = s.coords - cs;
        let b = d.coords - cd;
        let a = a - axis.as_ref() * axis.dot(&a);
        let b = b - axis.as_ref() * axis.dot(&b);
        cos += a.dot(&b);
        sin += axis.dot(&a.cross(&b));
    }
    if sin.hypot(cos) < 1e-12 {
        return Err(FitError::Degenerate(
            "no extent perpendicular to the rotation axis",
        ));
    }
    let rot = UnitQuaternion::from_axis_angle(axis, sin.atan2(cos));
    let t = cd - rot * cs;
    Ok(Isometry3::from_parts(Translation3::from(t), rot))
}

/// RANSAC settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacParams {
    /// Inlier distance, metres.
    pub threshold_m: f64,
    /// Hypotheses tried.
    pub iterations: usize,
    /// Inliers required for a valid fit (at least 3).
    pub min_inliers: usize,
}

/// A robust fit.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustFit {
    /// `dst ≈ transform * src`.
    pub transform: Isometry3<f64>,
    /// Which pairs are inliers.
    pub inliers: Vec<bool>,
    /// Mean distance of inlier pairs after the fit, metres.
    pub residual_m: f64,
}

impl RobustFit {
    /// Number of inliers.
    pub fn inlier_count(&self) -> usize {
        self.inliers.iter().filter(|&&b| b).count()
    }
}

fn fit(
    dof: Dof,
    axis: &Unit<Vector3<f64>>,
    s: &[Point3<f64>],
    d: &[Point3<f64>],
) -> Result<Isometry3<f64>, FitError> {
    match dof {
        Dof::Six => fit_6dof(s, d),
        Dof::Four => fit_4dof(s, d, axis),
    }
}

fn inliers_of(t: &Isometry3<f64>, src: &[Point3<f64>], dst: &[Point3<f64>], thr: f64) -> Vec<bool> {
    src.iter()
        .zip(dst)
        .map(|(s, d)| (t * s - d).norm() < thr)
        .collect()
}

fn subset(p: &[Point3<f64>], mask: &[bool]) -> Vec<Point3<f64>> {
    p.iter()
        .zip(mask)
        .filter(|(_, m)| **m)
        .map(|(q, _)| *q)
        .collect()
}

/// RANSAC over minimal 3-pair samples, then least squares on the consensus set (twice, so the
/// inlier set can settle). Deterministic for a given `rng` seed.
pub fn ransac(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    dof: Dof,
    axis: &Unit<Vector3<f64>>,
    params: &RansacParams,
    rng: &mut impl Rng,
) -> Result<RobustFit, FitError> {
    let need = params.min_inliers.max(3);
    if src.len() < need || src.len() != dst.len() {
        return Err(FitError::TooFewPairs {
            got: src.len().min(dst.len()),
            need,
        });
    }
    check_spread(src)?;
    check_spread(dst)?;
    let n = src.len();
    let mut best: Option<(Vec<bool>, usize)> = None;
    for _ in 0..params.iterations.max(1) {
        let i = rng.random_range(0..n);
        let j = rng.random_range(0..n);
        let k = rng.random_range(0..n);
        if i == j || j == k || i == k {
            continue;
        }
        let (s, d) = ([src[i], src[j], src[k]], [dst[i], dst[j], dst[k]]);
        // Rigid motion preserves distances: skip samples that cannot be one consistent pair.
        if (0..3).any(|a| {
            ((s[a] - s[(a + 1) % 3]).norm() - (d[a] - d[(a + 1) % 3]).norm()).abs()
                > 2.0 * params.threshold_m
        }) {
            continue;
        }
        let Ok(t) = fit(dof, axis, &s, &d) else {
            continue;
        };
        let mask = inliers_of(&t, src, dst, params.threshold_m);
        let count = mask.iter().filter(|&&b| b).count();
        if best.as_ref().is_none_or(|(_, c)| count > *c) {
            best = Some((mask, count));
        }
    }
    let (mut mask, mut count) = best.unwrap_or((vec![false; n], 0));
    let mut transform = Isometry3::identity();
    for _ in 0..2 {
        if count < need {
            break;
        }
        transform = fit(dof, axis, &subset(src, &mask), &subset(dst, &mask))?;
        mask = inliers_of(&transform, src, dst, params.threshold_m);
        count = mask.iter().filter(|&&b| b).count();
    }
    if count < need {
        return Err(FitError::NoConsensus {
            best: count,
            pairs: n,
            need,
        });
    }
    let residual_m = src
        .iter()
        .zip(dst)
        .zip(&mask)
        .filter(|(_, m)| **m)
        .map(|((s, d), _)| (transform * s - d).norm())
        .sum::<f64>()
        / count as f64;
    Ok(RobustFit {
        transform,
        inliers: mask,
        residual_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn cloud(n: usize, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-0.1..0.1),
                    rng.random_range(-0.1..0.1),
                    0.4 + rng.random_range(-0.03..0.03),
                )
            })
            .collect()
    }

    fn z() -> Unit<Vector3<f64>> {
        Vector3::z_axis()
    }

    #[test]
    fn six_dof_recovers_a_known_motion_without_reflection() {
        let t = Isometry3::new(
            Vector3::new(0.05, -0.02, 0.01),
            Vector3::new(0.1, -0.2, 0.3),
        );
        let src = cloud(20, 1);
        let dst: Vec<_> = src.iter().map(|p| t * p).collect();
        let got = fit_6dof(&src, &dst).unwrap();
        assert!((got.translation.vector - t.translation.vector).norm() < 1e-9);
        assert!(got.rotation.angle_to(&t.rotation) < 1e-9);
        // A mirrored target: the best proper rotation, never det = -1.
        let mirrored: Vec<_> = src.iter().map(|p| Point3::new(-p.x, p.y, p.z)).collect();
        let r = fit_6dof(&src, &mirrored).unwrap();
        assert!((r.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn four_dof_recovers_yaw_and_translation() {
        let t = Isometry3::from_parts(
            Translation3::new(0.03, 0.07, -0.01),
            UnitQuaternion::from_axis_angle(&z(), 40f64.to_radians()),
        );
        let src = cloud(10, 2);
        let dst: Vec<_> = src.iter().map(|p| t * p).collect();
        let got = fit_4dof(&src, &dst, &z()).unwrap();
        assert!((got.translation.vector - t.translation.vector).norm() < 1e-9);
        assert!(got.rotation.angle_to(&t.rotation) < 1e-9);
    }

    #[test]
    fn ransac_ignores_outliers() {
        let t = Isometry3::new(Vector3::new(0.02, 0.04, 0.0), Vector3::new(0.0, 0.0, 0.5));
        let src = cloud(30, 3);
        let mut dst: Vec<_> = src.iter().map(|p| t * p).collect();
        for p in dst.iter_mut().take(10) {
            *p += Vector3::new(0.05, -0.08, 0.02); // a third are gross outliers
        }
        let params = RansacParams {
            threshold_m: 0.005,
            iterations: 200,
            min_inliers: 5,
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        for dof in [Dof::Four, Dof::Six] {
            let fit = ransac(&src, &dst, dof, &z(), &params, &mut rng).unwrap();
            assert_eq!(fit.inlier_count(), 20);
            assert!(fit.inliers[10..].iter().all(|&b| b));
            assert!((fit.transform.translation.vector - t.translation.vector).norm() < 1e-9);
            assert!(fit.residual_m < 1e-9);
        }
    }

    #[test]
    fn degenerate_input_is_a_typed_error() {
        let p = |x: f64| Point3::new(x, 0.0, 0.5);
        let line = [p(0.0), p(0.05), p(0.1), p(0.15)];
        assert_eq!(
            fit_6dof(&line, &line),
            Err(FitError::Degenerate("points are collinear"))
        );
        assert_eq!(
            fit_4dof(&line, &line, &z()),
            Err(FitError::Degenerate("points are collinear"))
        );
        assert!(matches!(
            fit_6dof(&line[..2], &line[..2]),
            Err(FitError::TooFewPairs { got: 2, .. })
        ));
        let same = [p(0.0); 5];
        assert_eq!(
            fit_6dof(&same, &same),
            Err(FitError::Degenerate("all points coincide"))
        );
        let params = RansacParams {
            threshold_m: 0.01,
            iterations: 50,
            min_inliers: 3,
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        assert!(ransac(&line, &line, Dof::Six, &z(), &params, &mut rng).is_err());
        // Random pairs with no common motion: no consensus, no transform.
        let (a, b) = (cloud(12, 5), cloud(12, 6));
        let params = RansacParams {
            threshold_m: 0.002,
            iterations: 100,
            min_inliers: 6,
        };
        assert!(matches!(
            ransac(&a, &b, Dof::Six, &z(), &params, &mut rng),
            Err(FitError::NoConsensus { .. })
        ));
    }
}
