//! Pixels to 3D: hole-robust depth lookup, the support plane, and the per-patch foreground.

use crate::opening::Silhouette;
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

/// The object's outline in 3D, from depth alone: the points standing above the support
/// plane inside a frame region. Object-level cues the patch matches lack: the centroid fixes
/// translation to well below a patch, the major axis fixes the yaw of elongated objects, a
/// handle's opening the yaw of round ones, and the body's mirror axis that of round ones
/// without a handle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    /// Mean of the object points, camera frame.
    pub centroid: Point3<f64>,
    /// Major axis of the points across `vertical` (unit, sign arbitrary), camera frame.
    pub axis: Unit<Vector3<f64>>,
    /// Ratio of the principal spreads across `vertical` (1: round, no axis to speak of).
    pub elongation: f64,
    /// Object pixels sampled.
    pub pixels: usize,
    /// Sampled object pixels on the region's border: the length of the cut, if any (the
    /// object may be cut off there).
    pub border_pixels: usize,
    /// The handle the outline encloses an opening of ([`crate::opening::handle`]), if any.
    pub handle: Option<Handle>,
    /// The body's mirror axis, pointed at its protrusions ([`crate::mirror::mirror_axis`]),
    /// if any.
    pub mirror: Option<Mirror>,
}

/// An outline's mirror axis across the vertical (see [`crate::mirror`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mirror {
    /// Unit direction along the axis, towards the protrusions, camera frame.
    pub direction: Unit<Vector3<f64>>,
    /// How clearly the body singles the axis out ([`crate::mirror::MirrorAxis::contrast`]).
    pub contrast: f64,
}

/// Where an outline's handle is: the direction from its centroid to the handle's opening.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Handle {
    /// Unit direction across the vertical, camera frame.
    pub direction: Unit<Vector3<f64>>,
    /// Sampled cells in the opening.
    pub cells: usize,
}

/// Longest cut an outline may have and still count as whole, as a share of its width
/// (sampled pixels across, from its area). A chord of a fifth of a round outline's width
/// cuts off about 0.2 % of it and moves the centroid by about 0.1 % of the width.
pub const SHAPE_MAX_CUT: f64 = 0.2;

impl Shape {
    /// Whether the region holds all of the object but, at most, a sliver (see
    /// [`SHAPE_MAX_CUT`]): its centroid and handle are then the whole object's.
    pub fn whole(&self) -> bool {
        let width = (self.pixels as f64).sqrt() * 2.0 / std::f64::consts::PI.sqrt();
        self.border_pixels as f64 <= SHAPE_MAX_CUT * width
    }
}

/// Pixel stride of the shape sampling (every 2nd pixel of every 2nd row).
const SHAPE_STRIDE: usize = 2;

/// The [`Shape`] of the points more than `min_height` above `plane` in the frame rectangle
/// `[x0, x1) x [y0, y1)` (clipped to the image), the axis taken across `vertical`. None with
/// fewer than `min_pixels` such pixels.
pub fn shape_in(
    view: &RgbdView<'_>,
    plane: &Plane,
    vertical: &Unit<Vector3<f64>>,
    region: (f64, f64, f64, f64),
    min_height: f64,
    min_pixels: usize,
) -> Option<Shape> {
    let clip = |v: f64, hi: usize| (v.max(0.0) as usize).min(hi);
    let (x0, x1) = (
        clip(region.0, view.width),
        clip(region.1.ceil(), view.width),
    );
    let (y0, y1) = (
        clip(region.2, view.height),
        clip(region.3.ceil(), view.height),
    );
    if x1 <= x0 + 2 * SHAPE_STRIDE || y1 <= y0 + 2 * SHAPE_STRIDE {
        return None;
    }
    let mut points = Vec::new();
    let mut border_pixels = 0;
    let mut silhouette = Silhouette {
        width: (x1 - x0).div_ceil(SHAPE_STRIDE),
        height: (y1 - y0).div_ceil(SHAPE_STRIDE),
        object: Vec::new(),
    };
    for y in (y0..y1).step_by(SHAPE_STRIDE) {
        for x in (x0..x1).step_by(SHAPE_STRIDE) {
            let d = view.depth[y * view.width + x];
            let p = view
                .intrinsics
                .unproject(x as f64, y as f64, f64::from(d) * view.depth_scale);
            let object = d != 0 && plane.height(&p) > min_height;
            silhouette.object.push(object);
            if object {
                points.push(p);
                let edge = |v: usize, lo: usize, hi: usize| {
                    v < lo + SHAPE_STRIDE || v + SHAPE_STRIDE >= hi
                };
                border_pixels += usize::from(edge(x, x0, x1) || edge(y, y0, y1));
            }
        }
    }
    if points.len() < min_pixels.max(3) {
        return None;
    }
    let n = points.len() as f64;
    let centroid = Point3::from(points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n);
    // A basis across the vertical: the camera's x made horizontal, and its perpendicular.
    let e1 = Unit::try_new(Vector3::x() - vertical.into_inner() * vertical.x, 1e-6)?;
    let e2 = vertical.cross(&e1);
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for p in &points {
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
    let elongation = ((half + spread) / (half - spread).max(1e-12)).sqrt();
    let axis = Unit::new_normalize(e1.into_inner() * angle.cos() + e2 * angle.sin());
    let top = points.iter().map(|p| plane.height(p)).sum::<f64>() / n;
    let at_cell = |(col, row): (f64, f64)| {
        let pixel = (
            x0 as f64 + col * SHAPE_STRIDE as f64,
            y0 as f64 + row * SHAPE_STRIDE as f64,
        );
        point_at(view, plane, pixel, top)
    };
    let across =
        |v: Vector3<f64>| Unit::try_new(v - vertical.into_inner() * vertical.dot(&v), 1e-6);
    let handle = crate::opening::handle(&silhouette).and_then(|opening| {
        Some(Handle {
            direction: across(at_cell(opening.centre)? - centroid.coords)?,
            cells: opening.cells,
        })
    });
    // A handle outranks the mirror axis (`align::with_shape`), so it is not looked for.
    let mirror = handle
        .is_none()
        .then(|| crate::mirror::mirror_axis(&silhouette));
    let mirror = mirror.flatten().and_then(|m| {
        let (c, d) = (m.centre, m.direction);
        let ahead = (c.0 + d.0, c.1 + d.1);
        Some(Mirror {
            direction: across(at_cell(ahead)? - at_cell(c)?)?,
            contrast: m.contrast,
        })
    });
    Some(Shape {
        centroid,
        axis,
        elongation,
        pixels: points.len(),
        border_pixels,
        handle,
        mirror,
    })
}

/// What pixel `(u, v)` sees at `height` above `plane`. An opening's pixels see the table
/// through the handle, and an outline's cells the table beside the object's top: their rays
/// are taken up to the object's height, where the handle and the top are, not down to the
/// table, where perspective would shift them by the height times the ray's slope. None for a
/// ray along the plane.
fn point_at(
    view: &RgbdView<'_>,
    plane: &Plane,
    (u, v): (f64, f64),
    height: f64,
) -> Option<Vector3<f64>> {
    let ray = view.intrinsics.unproject(u, v, 1.0).coords;
    let along = plane.normal.dot(&ray);
    if along.abs() < 1e-9 {
        return None;
    }
    Some(ray * ((height - plane.d) / along))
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

    /// A top-down 200x160 view of a table at 0.5 m with a 60x20-pixel bar 3 cm above it,
    /// centred at `(cu, cv)` and turned by `angle` (radians, image x towards image y).
    fn bar_view(cu: f64, cv: f64, angle: f64) -> (Vec<u8>, Vec<u16>) {
        let (w, h) = (200usize, 160usize);
        let mut depth = vec![500u16; w * h];
        let (s, c) = angle.sin_cos();
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 - cu, y as f64 - cv);
                let (a, b) = (c * dx + s * dy, -s * dx + c * dy);
                if a.abs() < 30.0 && b.abs() < 10.0 {
                    depth[y * w + x] = 470;
                }
            }
        }
        (vec![0; w * h * 3], depth)
    }

    fn shape_of(depth: &[u16], rgb: &[u8], region: (f64, f64, f64, f64)) -> Option<Shape> {
        let view = RgbdView {
            width: 200,
            height: 160,
            rgb,
            depth,
            depth_scale: 0.001,
            intrinsics: Intrinsics {
                fx: 500.0,
                fy: 500.0,
                cx: 100.0,
                cy: 80.0,
            },
        };
        let plane = Plane {
            normal: -Vector3::z_axis(),
            d: 0.5,
        };
        shape_in(&view, &plane, &-Vector3::z_axis(), region, 0.01, 50)
    }

    #[test]
    fn shape_gives_the_outline_centroid_and_axis() {
        let (rgb, depth) = bar_view(90.0, 70.0, 0.5);
        let s = shape_of(&depth, &rgb, (0.0, 200.0, 0.0, 160.0)).unwrap();
        // Centre pixel (90, 70) at 0.47 m.
        let want = Point3::new(-10.0 * 0.47 / 500.0, -10.0 * 0.47 / 500.0, 0.47);
        assert!((s.centroid - want).norm() < 2e-4, "{:?}", s.centroid);
        assert!(s.elongation > 2.5, "{}", s.elongation);
        let turned = s.axis.y.atan2(s.axis.x);
        let off = (turned - 0.5 + std::f64::consts::FRAC_PI_2).rem_euclid(std::f64::consts::PI)
            - std::f64::consts::FRAC_PI_2;
        assert!(off.abs() < 0.03, "axis at {turned} rad");
        assert_eq!(s.border_pixels, 0);
        // A region that cuts the bar says so; one without it finds nothing.
        assert!(
            shape_of(&depth, &rgb, (0.0, 95.0, 0.0, 160.0))
                .unwrap()
                .border_pixels
                > 0
        );
        assert_eq!(shape_of(&depth, &rgb, (150.0, 200.0, 0.0, 40.0)), None);
    }

    /// A round body of radius 30 px centred at (90, 70), 3 cm above the table, with a ring
    /// handle towards `angle` (radians, image axes) when given.
    fn mug_view(angle: Option<f64>) -> (Vec<u8>, Vec<u16>) {
        let (w, h) = (200usize, 160usize);
        let mut depth = vec![500u16; w * h];
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 - 90.0, y as f64 - 70.0);
                let mut inside = dx.hypot(dy) <= 30.0;
                if let Some(a) = angle {
                    let (hx, hy) = (33.0 * a.cos(), 33.0 * a.sin());
                    let d = (dx - hx).hypot(dy - hy);
                    inside |= (7.5..=13.5).contains(&d) && dx.hypot(dy) > 24.0;
                }
                if inside {
                    depth[y * w + x] = 470;
                }
            }
        }
        (vec![0; w * h * 3], depth)
    }

    #[test]
    fn shape_finds_the_direction_of_a_handle() {
        for deg in [0.0f64, 40.0, -100.0, 170.0] {
            let (rgb, depth) = mug_view(Some(deg.to_radians()));
            let s = shape_of(&depth, &rgb, (0.0, 200.0, 0.0, 160.0)).unwrap();
            let handle = s.handle.expect("the ring encloses an opening");
            let d = handle.direction;
            assert!(d.z.abs() < 1e-9, "across the vertical: {d:?}");
            let off = (d.y.atan2(d.x).to_degrees() - deg + 180.0).rem_euclid(360.0) - 180.0;
            assert!(off.abs() < 3.0, "handle at {deg}°: {off:.1}° off");
        }
        let (rgb, depth) = mug_view(None);
        let s = shape_of(&depth, &rgb, (0.0, 200.0, 0.0, 160.0)).unwrap();
        assert_eq!(s.handle, None);
    }

    /// A sliver cut off by the region's edge leaves the outline whole; a real cut does not.
    #[test]
    fn an_outline_cut_by_a_sliver_is_still_whole() {
        let (rgb, depth) = mug_view(None);
        // The body spans rows 40..=100: the region's top edge cuts it at `top`.
        let cut = |top: f64| shape_of(&depth, &rgb, (0.0, 200.0, top, 160.0)).unwrap();
        assert!(cut(0.0).whole() && cut(0.0).border_pixels == 0);
        let sliver = cut(40.0);
        assert!(sliver.border_pixels > 0 && sliver.whole(), "{sliver:?}");
        let half = cut(70.0);
        assert!(!half.whole(), "{half:?}");
    }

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
