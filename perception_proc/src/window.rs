//! Where the whole-frame (coarse) pass looks: the largest square of the frame, slid along
//! the frame's long side onto the object that depth shows above the support plane.
//!
//! The model sees a square; a 640 x 480 frame loses 80 pixels on each side to it. A start
//! offset of about 10 cm put the object partly outside the centred square, and those starts
//! never got an estimate (too few matches) while the object was in the frame. Sliding the
//! square onto the object keeps the pixel scale (so patch footprints and the bottleneck's
//! grid still agree) and costs one small plane fit on sampled depth.

use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::geometry::{self, RgbdView};
use crate::preprocess::CropMap;

/// Depth samples along the frame's shorter side (and as many per pixel along the longer).
const SAMPLES_SHORT_SIDE: usize = 40;
/// Plane-fit iterations: the table fills most of a tabletop frame, so few are needed.
const PLANE_ITERATIONS: usize = 100;
/// The table must hold this share of the depth samples to be called the support plane.
const PLANE_MIN_FRACTION: f64 = 0.3;
/// Foreground samples needed before the window follows them (fewer is noise).
const MIN_FOREGROUND: usize = 12;

/// The coarse pass's window onto `size x size`: the largest square of `view`, centred on
/// the mean pixel of the samples higher than `min_height` metres above the dominant plane.
/// The centred square when depth shows no plane or no object (nothing to follow).
pub fn coarse_window(view: &RgbdView<'_>, size: usize, min_height: f64, seed: u64) -> CropMap {
    let centred = CropMap::centred(view.width, view.height, size);
    let Some((u, v)) = foreground_centre(view, min_height, seed) else {
        return centred;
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

/// Mean frame pixel of the depth samples above the support plane, if there are enough.
fn foreground_centre(view: &RgbdView<'_>, min_height: f64, seed: u64) -> Option<(f64, f64)> {
    let step = (view.width.min(view.height) / SAMPLES_SHORT_SIDE).max(1);
    let mut pixels = Vec::new();
    let mut points = Vec::new();
    for y in (step / 2..view.height).step_by(step) {
        for x in (step / 2..view.width).step_by(step) {
            if let Some(p) = view.point_near(x as f64, y as f64, 0) {
                pixels.push((x as f64, y as f64));
                points.push(p);
            }
        }
    }
    let median_z = crate::align::median(points.iter().map(|p| p.z).collect())?;
    // The same tolerance the alignment's own plane fit uses.
    let tolerance = (0.01 * median_z).max(0.004);
    let mut rng = StdRng::seed_from_u64(seed);
    let plane = geometry::dominant_plane(
        &points,
        tolerance,
        PLANE_ITERATIONS,
        PLANE_MIN_FRACTION,
        &mut rng,
    )?;
    let (mut su, mut sv, mut n) = (0.0, 0.0, 0usize);
    for (&(u, v), p) in pixels.iter().zip(&points) {
        if plane.height(p) > min_height {
            su += u;
            sv += v;
            n += 1;
        }
    }
    (n >= MIN_FOREGROUND).then(|| (su / n as f64, sv / n as f64))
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
        let map = coarse_window(&view(&rgb, &d), 224, 0.01, 7);
        // As far right as the frame allows: the object's centre (595) is past the square's.
        assert_eq!((map.x0, map.y0, map.side()), (160.0, 0.0, 480));
        let d = depth(20..100);
        let map = coarse_window(&view(&rgb, &d), 224, 0.01, 7);
        assert_eq!((map.x0, map.side()), (0.0, 480));
        let d = depth(300..360);
        let map = coarse_window(&view(&rgb, &d), 224, 0.01, 7);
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
        assert_eq!(coarse_window(&view(&rgb, &flat), 224, 0.01, 7), centred);
        let none = vec![0u16; W * H];
        assert_eq!(coarse_window(&view(&rgb, &none), 224, 0.01, 7), centred);
        // Clutter at every depth (no plane holds 30 % of the samples): nothing to follow.
        let clutter: Vec<u16> = (0..W * H)
            .map(|i| 300 + ((i as u64 * 2_654_435_761) % 600) as u16)
            .collect();
        assert_eq!(coarse_window(&view(&rgb, &clutter), 224, 0.01, 7), centred);
    }
}
