//! Pixels to 3D: hole-robust depth lookup and the support plane.

use nalgebra::{Point3, Unit, Vector3};
use rand::Rng;
use shm_types::Intrinsics;

/// A borrowed RGB-D image: what both a shared-memory frame and a file on disk can lend.
#[derive(Debug, Clone, Copy)]
pub struct RgbdView<'a> {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// RGB8, row-major.
    pub rgb: &'a [u8],
    /// Depth in `depth_scale` units, row-major, 0 = no reading.
    pub depth: &'a [u16],
    /// Metres per depth unit.
    pub depth_scale: f64,
    /// Pinhole intrinsics of both images (depth registered to colour).
    pub intrinsics: Intrinsics,
}

/// Why an RGB-D view is unusable.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ViewError {
    /// Buffers do not match the dimensions.
    #[error("RGB-D view {width}x{height}: rgb has {rgb} bytes, depth {depth} values")]
    Size {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// RGB length.
        rgb: usize,
        /// Depth length.
        depth: usize,
    },
    /// Intrinsics or depth scale are not positive and finite.
    #[error("bad camera model: fx {fx}, fy {fy}, depth_scale {scale}")]
    Camera {
        /// fx.
        fx: f64,
        /// fy.
        fy: f64,
        /// Depth scale.
        scale: f64,
    },
}

impl<'a> RgbdView<'a> {
    /// Checks sizes and camera model.
    pub fn validate(&self) -> Result<(), ViewError> {
        let n = self.width * self.height;
        if n == 0 || self.rgb.len() != n * 3 || self.depth.len() != n {
            return Err(ViewError::Size {
                width: self.width,
                height: self.height,
                rgb: self.rgb.len(),
                depth: self.depth.len(),
            });
        }
        let k = &self.intrinsics;
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !(ok(k.fx) && ok(k.fy) && ok(self.depth_scale) && k.cx.is_finite() && k.cy.is_finite()) {
            return Err(ViewError::Camera {
                fx: k.fx,
                fy: k.fy,
                scale: self.depth_scale,
            });
        }
        Ok(())
    }

    /// Median depth (metres) of the valid pixels in the `(2r+1)^2` window around `(u, v)`;
    /// None when fewer than a third of them are valid (a hole or an edge, not a surface).
    pub fn depth_near(&self, u: f64, v: f64, r: usize) -> Option<f64> {
        depth_near(
            self.depth,
            self.width,
            self.height,
            self.depth_scale,
            u,
            v,
            r,
        )
    }

    /// Camera-frame point at pixel `(u, v)` using [`Self::depth_near`].
    pub fn point_near(&self, u: f64, v: f64, r: usize) -> Option<Point3<f64>> {
        let z = self.depth_near(u, v, r)?;
        Some(self.intrinsics.unproject(u, v, z))
    }

    /// An owned copy of the depth channel, for lifting pixels later.
    pub fn depth_map(&self) -> DepthMap {
        DepthMap {
            width: self.width,
            height: self.height,
            depth: self.depth.to_vec(),
            depth_scale: self.depth_scale,
            intrinsics: self.intrinsics,
        }
    }
}

/// An owned depth image with its camera model.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Depth in `depth_scale` units, 0 = no reading.
    pub depth: Vec<u16>,
    /// Metres per unit.
    pub depth_scale: f64,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
}

impl DepthMap {
    /// Camera-frame point at pixel `(u, v)` (window median, see [`RgbdView::depth_near`]).
    pub fn point_near(&self, u: f64, v: f64, r: usize) -> Option<Point3<f64>> {
        let z = depth_near(
            &self.depth,
            self.width,
            self.height,
            self.depth_scale,
            u,
            v,
            r,
        )?;
        Some(self.intrinsics.unproject(u, v, z))
    }
}

fn depth_near(
    depth: &[u16],
    width: usize,
    height: usize,
    scale: f64,
    u: f64,
    v: f64,
    r: usize,
) -> Option<f64> {
    if !(u.is_finite() && v.is_finite()) || depth.len() < width * height {
        return None;
    }
    let (cu, cv) = (u.round() as i64, v.round() as i64);
    let mut vals: Vec<f64> = Vec::with_capacity((2 * r + 1).pow(2));
    let r = r as i64;
    for y in (cv - r)..=(cv + r) {
        for x in (cu - r)..=(cu + r) {
            if x >= 0 && y >= 0 && (x as usize) < width && (y as usize) < height {
                let d = depth[y as usize * width + x as usize];
                if d != 0 {
                    vals.push(f64::from(d) * scale);
                }
            }
        }
    }
    let window = ((2 * r + 1) * (2 * r + 1)) as usize;
    if vals.is_empty() || vals.len() * 3 < window {
        return None;
    }
    let mid = vals.len() / 2;
    vals.select_nth_unstable_by(mid, f64::total_cmp);
    Some(vals[mid])
}

/// A plane `n . p + d = 0` with `n` pointing towards the camera (heights above it positive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal, oriented so the camera origin is on its positive side.
    pub normal: Unit<Vector3<f64>>,
    /// Offset.
    pub d: f64,
}

impl Plane {
    /// Through three points; None if they are (nearly) collinear.
    pub fn through(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> Option<Self> {
        let n = (b - a).cross(&(c - a));
        let normal = Unit::try_new(n, 1e-9)?;
        let plane = Plane {
            normal,
            d: -normal.dot(&a.coords),
        };
        // The camera sits at the origin: make its height positive.
        Some(if plane.d < 0.0 {
            plane.flipped()
        } else {
            plane
        })
    }

    fn flipped(&self) -> Self {
        Plane {
            normal: -self.normal,
            d: -self.d,
        }
    }

    /// Signed height of `p` above the plane (towards the camera).
    pub fn height(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) + self.d
    }
}

/// The dominant plane of `points` by RANSAC (`threshold` metres), refined by least squares on
/// its inliers. None when no plane holds at least `min_fraction` of the points.
pub fn dominant_plane(
    points: &[Point3<f64>],
    threshold: f64,
    iterations: usize,
    min_fraction: f64,
    rng: &mut impl Rng,
) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let count = |pl: &Plane| {
        points
            .iter()
            .filter(|p| pl.height(p).abs() < threshold)
            .count()
    };
    let mut best: Option<(Plane, usize)> = None;
    for _ in 0..iterations {
        let mut pick = || &points[rng.random_range(0..points.len())];
        let (a, b, c) = (pick(), pick(), pick());
        let Some(pl) = Plane::through(a, b, c) else {
            continue;
        };
        let n = count(&pl);
        if best.is_none_or(|(_, m)| n > m) {
            best = Some((pl, n));
        }
    }
    let (plane, n) = best?;
    if (n as f64) < min_fraction * points.len() as f64 {
        return None;
    }
    let inliers: Vec<&Point3<f64>> = points
        .iter()
        .filter(|p| plane.height(p).abs() < threshold)
        .collect();
    Some(refine_plane(&inliers).unwrap_or(plane))
}

/// Least-squares plane: through the centroid, normal = smallest principal axis.
fn refine_plane(points: &[&Point3<f64>]) -> Option<Plane> {
    let n = points.len() as f64;
    let c = points
        .iter()
        .fold(Vector3::zeros(), |acc, p| acc + p.coords)
        / n;
    let mut cov = nalgebra::Matrix3::zeros();
    for p in points {
        let d = p.coords - c;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let (i, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let normal = Unit::try_new(eig.eigenvectors.column(i).into_owned(), 1e-12)?;
    let plane = Plane {
        normal,
        d: -normal.dot(&c),
    };
    Some(if plane.d < 0.0 {
        plane.flipped()
    } else {
        plane
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn k() -> Intrinsics {
        Intrinsics {
            fx: 500.0,
            fy: 500.0,
            cx: 8.0,
            cy: 6.0,
        }
    }

    #[test]
    fn holes_never_make_points() {
        let rgb = vec![0u8; 16 * 12 * 3];
        let view = |depth: &[u16]| -> Option<Point3<f64>> {
            let v = RgbdView {
                width: 16,
                height: 12,
                rgb: &rgb,
                depth,
                depth_scale: 0.001,
                intrinsics: k(),
            };
            assert_eq!(v.point_near(f64::NAN, 5.0, 2), None);
            assert_eq!(v.point_near(-50.0, 5.0, 2), None);
            v.point_near(5.0, 5.0, 2)
        };
        let mut depth = vec![0u16; 16 * 12];
        assert_eq!(view(&depth), None);
        // A window that is mostly holes, with one wild reading, is still no point.
        depth[5 * 16 + 5] = 400;
        assert_eq!(view(&depth), None);
        // A mostly valid window gives the median, ignoring the holes.
        for y in 3..8 {
            for x in 3..7 {
                depth[y * 16 + x] = 500;
            }
        }
        depth[5 * 16 + 5] = 9000;
        let p = view(&depth).unwrap();
        assert!((p.z - 0.5).abs() < 1e-12);
        assert!((p.x - (5.0 - 8.0) * 0.5 / 500.0).abs() < 1e-12);
    }

    #[test]
    fn finds_the_table_under_an_object() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut pts = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                let (x, y) = (i as f64 * 0.02 - 0.2, j as f64 * 0.02 - 0.2);
                // Table 0.5 m away, object box 3 cm tall in one corner.
                let z = if i < 6 && j < 6 { 0.47 } else { 0.5 };
                pts.push(Point3::new(x, y, z));
            }
        }
        let plane = dominant_plane(&pts, 0.005, 100, 0.3, &mut rng).unwrap();
        assert!((plane.height(&Point3::new(0.0, 0.0, 0.47)) - 0.03).abs() < 1e-9);
        assert!(plane.height(&Point3::new(0.1, 0.1, 0.5)).abs() < 1e-9);
        assert!(dominant_plane(&pts[..2], 0.005, 10, 0.3, &mut rng).is_none());
    }

    #[test]
    fn validate_rejects_bad_views() {
        let view = RgbdView {
            width: 2,
            height: 2,
            rgb: &[0; 12],
            depth: &[0; 3],
            depth_scale: 0.001,
            intrinsics: k(),
        };
        assert!(matches!(view.validate(), Err(ViewError::Size { .. })));
        let view = RgbdView {
            depth: &[0; 4],
            intrinsics: Intrinsics::default(),
            ..view
        };
        assert!(matches!(view.validate(), Err(ViewError::Camera { .. })));
    }
}
