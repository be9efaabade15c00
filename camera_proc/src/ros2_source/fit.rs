//! Fitting a camera image larger than a shared-memory frame (a D435's 848x480 or 1280x720
//! against the frame's 640x480) into it: scaled down by one factor, intrinsics scaled with it.

use shm_types::Intrinsics;

/// An image at the size it will be published.
#[derive(Debug, Clone, PartialEq)]
pub struct Fitted {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    pub depth: Vec<u16>,
    pub intrinsics: Intrinsics,
    /// Output pixels per input pixel (1 when the image fits as it is).
    pub scale: f64,
}

/// The size `width x height` becomes in a `max_w x max_h` frame: itself, or scaled down by
/// the one factor that fits both sides.
pub fn fitted_size(width: u32, height: u32, max_w: usize, max_h: usize) -> (u32, u32, f64) {
    if width as usize <= max_w && height as usize <= max_h {
        return (width, height, 1.0);
    }
    let scale = (max_w as f64 / width as f64).min(max_h as f64 / height as f64);
    let w = ((width as f64 * scale).floor() as u32).clamp(1, max_w as u32);
    let h = ((height as f64 * scale).floor() as u32).clamp(1, max_h as u32);
    (w, h, scale)
}

/// Scales `rgb` (area average) and `depth` (nearest valid reading: averaging depths across an
/// object's edge would invent surfaces in mid-air) to fit `max_w x max_h`.
pub fn fit(
    width: u32,
    height: u32,
    rgb: Vec<u8>,
    depth: Vec<u16>,
    intrinsics: Intrinsics,
    max: (usize, usize),
) -> Fitted {
    let (w, h, scale) = fitted_size(width, height, max.0, max.1);
    if scale == 1.0 {
        return Fitted {
            width,
            height,
            rgb,
            depth,
            intrinsics,
            scale,
        };
    }
    let (sx, sy) = (width as f64 / w as f64, height as f64 / h as f64);
    let (iw, ih) = (width as usize, height as usize);
    let mut out_rgb = Vec::with_capacity(w as usize * h as usize * 3);
    let mut out_depth = Vec::with_capacity(w as usize * h as usize);
    for y in 0..h as usize {
        let (y0, y1) = span(y, sy, ih);
        for x in 0..w as usize {
            let (x0, x1) = span(x, sx, iw);
            let mut sum = [0u32; 3];
            for yy in y0..y1 {
                for xx in x0..x1 {
                    let p = (yy * iw + xx) * 3;
                    for (s, v) in sum.iter_mut().zip(&rgb[p..p + 3]) {
                        *s += u32::from(*v);
                    }
                }
            }
            let n = ((y1 - y0) * (x1 - x0)) as u32;
            out_rgb.extend(sum.map(|s| ((s + n / 2) / n) as u8));
            out_depth.push(nearest_valid(&depth, iw, (x0, x1), (y0, y1)));
        }
    }
    // Pixel centres map as (u + 0.5) * s - 0.5; the focal lengths scale per axis.
    let (kx, ky) = (w as f64 / width as f64, h as f64 / height as f64);
    let intrinsics = Intrinsics {
        fx: intrinsics.fx * kx,
        fy: intrinsics.fy * ky,
        cx: (intrinsics.cx + 0.5) * kx - 0.5,
        cy: (intrinsics.cy + 0.5) * ky - 0.5,
    };
    Fitted {
        width: w,
        height: h,
        rgb: out_rgb,
        depth: out_depth,
        intrinsics,
        scale,
    }
}

/// The input pixels `[from, to)` under output pixel `i` along one axis.
fn span(i: usize, step: f64, len: usize) -> (usize, usize) {
    let from = ((i as f64 * step).floor() as usize).min(len - 1);
    let to = (((i + 1) as f64 * step).ceil() as usize).clamp(from + 1, len);
    (from, to)
}

/// The reading nearest the block's centre, skipping holes (0).
fn nearest_valid(depth: &[u16], width: usize, xs: (usize, usize), ys: (usize, usize)) -> u16 {
    let (cx, cy) = (
        (xs.0 + xs.1 - 1) as f64 / 2.0,
        (ys.0 + ys.1 - 1) as f64 / 2.0,
    );
    let mut best = (f64::INFINITY, 0u16);
    for y in ys.0..ys.1 {
        for x in xs.0..xs.1 {
            let d = depth[y * width + x];
            let r = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
            if d != 0 && r < best.0 {
                best = (r, d);
            }
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn intrinsics() -> Intrinsics {
        Intrinsics {
            fx: 600.0,
            fy: 600.0,
            cx: 423.5,
            cy: 239.5,
        }
    }

    #[test]
    fn a_frame_that_fits_is_left_alone() {
        let f = fit(4, 2, vec![7; 24], vec![9; 8], intrinsics(), (640, 480));
        assert_eq!((f.width, f.height, f.scale), (4, 2, 1.0));
        assert_eq!(f.rgb, vec![7; 24]);
    }

    #[test]
    fn d435_sizes_are_scaled_to_the_frame_with_one_factor() {
        assert_eq!(fitted_size(848, 480, 640, 480).0, 640);
        assert_eq!(fitted_size(848, 480, 640, 480).1, 362);
        assert_eq!(fitted_size(1280, 720, 640, 480), (640, 360, 0.5));
    }

    #[test]
    fn halving_averages_colour_keeps_real_depths_and_scales_the_intrinsics() {
        // 4x2 -> 2x1 in a 2x1 frame.
        let rgb = vec![
            0, 0, 0, 10, 10, 10, 100, 100, 100, 100, 100, 100, 20, 20, 20, 30, 30, 30, 100, 100,
            100, 100, 100, 100,
        ];
        let depth = vec![0, 500, 900, 900, 0, 0, 1000, 0];
        let k = Intrinsics {
            fx: 4.0,
            fy: 2.0,
            cx: 1.5,
            cy: 0.5,
        };
        let f = fit(4, 2, rgb, depth, k, (2, 1));
        assert_eq!((f.width, f.height), (2, 1));
        assert_eq!(f.rgb, [15, 15, 15, 100, 100, 100]);
        assert_eq!(
            f.depth,
            [500, 900],
            "a hole or a mean of two surfaces was made up"
        );
        // The image centre stays the centre; focal lengths halve.
        assert_eq!((f.intrinsics.fx, f.intrinsics.fy), (2.0, 1.0));
        assert_eq!((f.intrinsics.cx, f.intrinsics.cy), (0.5, 0.0));
    }
}
