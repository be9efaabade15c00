//! What depth shows above the table in one frame ([`Foreground`]), and where the
//! whole-frame (coarse) pass looks: the largest square of the frame, slid along the frame's
//! long side onto that foreground.
//!
//! The model sees a square; a 640 x 480 frame loses 80 pixels on each side to it. A start
//! offset of about 10 cm put the object partly outside the centred square, and those starts
//! never got an estimate (too few matches) while the object was in the frame. Sliding the
//! square onto the object keeps the pixel scale (so patch footprints and the bottleneck's
//! grid still agree) and costs one small plane fit on sampled depth. The same foreground
//! lets perception steer towards an object the frame's edge cuts off (`align::seek`).

use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::components::{self, CellMask};
use crate::geometry::{self, Plane, RgbdView};
use crate::preprocess::CropMap;

/// Depth samples along the frame's shorter side for the plane fit (and as many per pixel
/// along the longer).
const SAMPLES_SHORT_SIDE: usize = 40;
/// Frame pixels between the foreground test's samples: fine enough that a sliver of the
/// object at the frame's edge (a few per cent of it) still shows.
const FOREGROUND_STEP: usize = 4;
/// Plane-fit iterations: the table fills most of a tabletop frame, so few are needed.
const PLANE_ITERATIONS: usize = 100;
/// The table must hold this share of the depth samples to be called the support plane.
const PLANE_MIN_FRACTION: f64 = 0.3;
/// Frame area (square pixels) above the plane needed before it counts as an object
/// (less is depth noise).
const MIN_FOREGROUND_PX: f64 = 400.0;
/// Foreground this close to the frame's border (pixels) is cut off by it.
const EDGE_PX: f64 = 2.0 * FOREGROUND_STEP as f64;

/// What depth shows above the support plane of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Foreground {
    /// The support plane (the table).
    pub plane: Plane,
    /// Mean frame pixel of the foreground samples.
    pub centre_px: (f64, f64),
    /// Mean camera-frame point of the foreground samples, metres.
    pub centroid: Point3<f64>,
    /// Foreground samples.
    pub samples: usize,
    /// Whether the foreground reaches the frame's border: the object may be partly outside
    /// the view, and then `centroid` lies towards the image centre from the object's.
    pub at_edge: bool,
}

/// One object among what depth shows above the table: a connected component of the
/// foreground samples ([`crate::components`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Component {
    /// Its samples' plane, mean pixel, centroid, count and whether the border cuts it.
    pub foreground: Foreground,
    /// Which frame pixels are its own (its sample cells grown by the gap tolerance).
    pub cells: CellMask,
}

/// What depth shows of one frame: the support plane, and what stands on it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Sight {
    /// The support plane (the table); None when depth shows no dominant plane.
    pub plane: Option<Plane>,
    /// What stands above it; None with no plane or too little above it.
    pub foreground: Option<Foreground>,
    /// The separate objects in it, largest first (each large enough to be an object).
    pub components: Vec<Component>,
}

/// The [`Sight`] of `view`: its support plane and the depth samples higher than
/// `min_height` metres above it.
pub fn sight(view: &RgbdView<'_>, min_height: f64, seed: u64) -> Sight {
    let plane = support_plane(view, seed);
    let Some(plane) = plane else {
        return Sight {
            plane,
            foreground: None,
            components: Vec::new(),
        };
    };
    let grid = AboveGrid::sample(view, plane, min_height);
    let all: Vec<usize> = (0..grid.points.len())
        .filter(|&i| grid.points[i].is_some())
        .collect();
    let foreground = grid.foreground(&all, view);
    let components = match foreground {
        None => Vec::new(),
        Some(_) => components::label_on_table(&grid.points, &plane.normal, grid.cols, grid.rows)
            .into_iter()
            .filter_map(|(own, mask)| {
                Some(Component {
                    foreground: grid.foreground(&own, view)?,
                    cells: grid.mask(mask),
                })
            })
            .collect(),
    };
    Sight {
        plane: Some(plane),
        foreground,
        components,
    }
}

/// The foreground test's samples of one frame: every [`FOREGROUND_STEP`]th pixel, with its
/// point when it stands above the plane.
struct AboveGrid {
    plane: Plane,
    cols: usize,
    rows: usize,
    /// Row-major; None: no depth or not above the plane.
    points: Vec<Option<Point3<f64>>>,
}

impl AboveGrid {
    fn sample(view: &RgbdView<'_>, plane: Plane, min_height: f64) -> Self {
        let first = FOREGROUND_STEP / 2;
        let cols = view.width.saturating_sub(first).div_ceil(FOREGROUND_STEP);
        let rows = view.height.saturating_sub(first).div_ceil(FOREGROUND_STEP);
        let mut points = Vec::with_capacity(cols * rows);
        for y in (first..view.height).step_by(FOREGROUND_STEP) {
            for x in (first..view.width).step_by(FOREGROUND_STEP) {
                let p = view.point_near(x as f64, y as f64, 0);
                points.push(p.filter(|p| plane.height(p) > min_height));
            }
        }
        Self {
            plane,
            cols,
            rows,
            points,
        }
    }

    fn pixel(&self, i: usize) -> (f64, f64) {
        let at = |k: usize| (FOREGROUND_STEP / 2 + k * FOREGROUND_STEP) as f64;
        (at(i % self.cols), at(i / self.cols))
    }

    fn mask(&self, cells: Vec<bool>) -> CellMask {
        CellMask {
            step: FOREGROUND_STEP,
            offset: FOREGROUND_STEP / 2,
            cols: self.cols,
            rows: self.rows,
            cells,
        }
    }

    /// The foreground of the above-plane samples `cells` (in raster order), if there is
    /// enough of it to be an object.
    fn foreground(&self, cells: &[usize], view: &RgbdView<'_>) -> Option<Foreground> {
        let (w, h) = (view.width as f64, view.height as f64);
        let (mut su, mut sv, mut sum) = (0.0, 0.0, Vector3::zeros());
        let mut at_edge = false;
        for &i in cells {
            let Some(p) = self.points[i] else { continue };
            let (u, v) = self.pixel(i);
            su += u;
            sv += v;
            sum += p.coords;
            at_edge |= u < EDGE_PX || v < EDGE_PX || u >= w - EDGE_PX || v >= h - EDGE_PX;
        }
        let n = cells.len();
        let area = (n * FOREGROUND_STEP * FOREGROUND_STEP) as f64;
        (area >= MIN_FOREGROUND_PX).then(|| {
            let k = n as f64;
            Foreground {
                plane: self.plane,
                centre_px: (su / k, sv / k),
                centroid: Point3::from(sum / k),
                samples: n,
                at_edge,
            }
        })
    }
}

/// The coarse pass's window onto `size x size`: the largest square of `view`, centred on
/// the foreground's mean pixel. The centred square without a foreground (nothing to follow).
pub fn coarse_window(view: &RgbdView<'_>, foreground: Option<&Foreground>, size: usize) -> CropMap {
    let Some(&Foreground {
        centre_px: (u, v), ..
    }) = foreground
    else {
        return CropMap::centred(view.width, view.height, size);
    };
    let side = view.width.min(view.height);
    let half = side as f64 / 2.0;
    CropMap::window(
        view.width,
        view.height,
        (u - half).round() as i64,
        (v - half).round() as i64,
        side,
        size,
    )
}

/// The support plane (the table): the dominant plane of a coarse grid of depth samples.
fn support_plane(view: &RgbdView<'_>, seed: u64) -> Option<Plane> {
    let step = (view.width.min(view.height) / SAMPLES_SHORT_SIDE).max(1);
    let mut points = Vec::new();
    for y in (step / 2..view.height).step_by(step) {
        for x in (step / 2..view.width).step_by(step) {
            points.extend(view.point_near(x as f64, y as f64, 0));
        }
    }
    let median_z = node::stats::upper_median(&mut points.iter().map(|p| p.z).collect::<Vec<_>>())?;
    // The same tolerance the alignment's own plane fit uses.
    let tolerance = (0.01 * median_z).max(0.004);
    let mut rng = StdRng::seed_from_u64(seed);
    geometry::dominant_plane(
        &points,
        tolerance,
        PLANE_ITERATIONS,
        PLANE_MIN_FRACTION,
        &mut rng,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::Intrinsics;

    const W: usize = 640;
    const H: usize = 480;

    /// A table at 0.43 m with a 3 cm high box over columns `box_cols` (all rows 200..280).
    fn depth(box_cols: std::ops::Range<usize>) -> Vec<u16> {
        let mut d = vec![430u16; W * H];
        for y in 200..280 {
            for x in box_cols.clone() {
                d[y * W + x] = 400;
            }
        }
        d
    }

    fn window(v: &RgbdView<'_>) -> CropMap {
        coarse_window(v, sight(v, 0.01, 7).foreground.as_ref(), 224)
    }

    fn view<'a>(rgb: &'a [u8], depth: &'a [u16]) -> RgbdView<'a> {
        RgbdView {
            width: W,
            height: H,
            rgb,
            depth,
            depth_scale: 0.001,
            intrinsics: Intrinsics {
                fx: 615.0,
                fy: 615.0,
                cx: 319.5,
                cy: 239.5,
            },
        }
    }

    #[test]
    fn the_window_slides_onto_an_object_near_the_frame_edge() {
        let rgb = vec![0u8; W * H * 3];
        let d = depth(560..630);
        let map = window(&view(&rgb, &d));
        // As far right as the frame allows: the object's centre (595) is past the square's.
        assert_eq!((map.x0, map.y0, map.side()), (160.0, 0.0, 480));
        let d = depth(20..100);
        let map = window(&view(&rgb, &d));
        assert_eq!((map.x0, map.side()), (0.0, 480));
        let d = depth(300..360);
        let map = window(&view(&rgb, &d));
        assert!(
            (map.x0 - 90.0).abs() <= 4.0,
            "centred on the box: x0 {}",
            map.x0
        );
    }

    #[test]
    fn without_an_object_or_depth_the_window_is_the_centred_square() {
        let rgb = vec![0u8; W * H * 3];
        let centred = CropMap::centred(W, H, 224);
        let flat = depth(0..0);
        assert_eq!(window(&view(&rgb, &flat)), centred);
        let none = vec![0u16; W * H];
        assert_eq!(window(&view(&rgb, &none)), centred);
        // Clutter at every depth (no plane holds 30 % of the samples): nothing to follow.
        let clutter: Vec<u16> = (0..W * H)
            .map(|i| 300 + ((i as u64 * 2_654_435_761) % 600) as u16)
            .collect();
        assert_eq!(window(&view(&rgb, &clutter)), centred);
    }

    #[test]
    fn two_objects_apart_are_two_components_and_the_foreground_holds_both() {
        let rgb = vec![0u8; W * H * 3];
        let mut d = depth(100..160);
        for y in 200..280 {
            for x in 400..440 {
                d[y * W + x] = 410;
            }
        }
        let s = sight(&view(&rgb, &d), 0.01, 7);
        assert_eq!(s.components.len(), 2);
        let (big, small) = (&s.components[0], &s.components[1]);
        assert!((big.foreground.centre_px.0 - 130.0).abs() < 3.0, "{big:?}");
        assert!(
            (small.foreground.centre_px.0 - 420.0).abs() < 3.0,
            "{small:?}"
        );
        assert!(big.cells.contains(130.0, 240.0) && !big.cells.contains(420.0, 240.0));
        assert!(small.cells.contains(420.0, 240.0));
        let all = s.foreground.unwrap();
        assert_eq!(
            all.samples,
            big.foreground.samples + small.foreground.samples
        );
        // One object: one component, the same samples as the foreground.
        let d = depth(300..360);
        let s = sight(&view(&rgb, &d), 0.01, 7);
        assert_eq!(s.components.len(), 1);
        assert_eq!(s.components[0].foreground, s.foreground.unwrap());
    }

    #[test]
    fn the_foreground_says_where_the_object_is_and_whether_the_edge_cuts_it() {
        let rgb = vec![0u8; W * H * 3];
        let d = depth(300..360);
        let f = sight(&view(&rgb, &d), 0.01, 7)
            .foreground
            .expect("a box on a table");
        assert!(!f.at_edge);
        assert!((f.centre_px.0 - 330.0).abs() < 3.0 && (f.centre_px.1 - 240.0).abs() < 3.0);
        // The box top is 0.40 m away, right of the optical axis (its pixels are right of cx).
        assert!((f.centroid.z - 0.40).abs() < 1e-3, "{}", f.centroid);
        assert!(f.centroid.x > 0.0);
        // A 10-pixel sliver against the right border: found, and flagged as cut off.
        let d = depth(630..640);
        let f = sight(&view(&rgb, &d), 0.01, 7)
            .foreground
            .expect("the sliver is foreground");
        assert!(f.at_edge && f.centre_px.0 > 630.0, "{f:?}");
        // 4 x 80 pixels are too small to be an object: depth noise.
        let d = depth(636..640);
        assert_eq!(sight(&view(&rgb, &d), 0.01, 7).foreground, None);
    }
}
