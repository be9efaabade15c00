//! Photometric refinement (stage 3): the in-image rigid motion that lines up the bottleneck's
//! object pixels with the live frame's, by Gauss-Newton on intensities over a blur pyramid
//! (Lucas-Kanade), starting where the feature stages left off.
//!
//! Pixels resolve motions descriptors cannot (a degree turns a 12 cm object's rim by about a
//! pixel), but only when the live object *is* the bottleneck's object: a different object of
//! the class matches in features, not in pixels. So the result is kept only when the aligned
//! intensities agree (zero-mean normalised cross-correlation above a threshold) and the
//! motion stays within a patch of where the feature stages put it; otherwise the caller keeps
//! the feature estimate.

use crate::components::CellMask;
use crate::dense::{Pair2, Warp, procrustes_2d};
use crate::geometry::RgbdView;
use crate::rigid::{self, FitError};
use crate::view::{AlignConfig, PreparedView};
use nalgebra::{Isometry3, Matrix3, Point3, Unit, Vector3};

/// Settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhotoParams {
    /// Sample every `stride`-th pixel of the object.
    pub stride: usize,
    /// Box-blur radii of the pyramid levels, coarse to fine (each blur is applied twice).
    pub blur_radii: [usize; 3],
    /// Gauss-Newton iterations per level.
    pub iterations: usize,
    /// Cauchy scale of an intensity residual, grey levels.
    pub robust_scale: f64,
    /// Gradient magnitude a sample needs (grey levels per pixel): flat pixels carry no signal.
    pub min_gradient: f64,
    /// Samples needed.
    pub min_samples: usize,
    /// Aligned zero-mean normalised cross-correlation needed to trust the result.
    pub min_zncc: f64,
    /// Largest move away from the initial warp, frame pixels (about a crop patch).
    pub max_shift_px: f64,
    /// Most samples lifted to 3D for the final fit.
    pub lifted: usize,
}

impl Default for PhotoParams {
    fn default() -> Self {
        Self {
            stride: 2,
            blur_radii: [4, 2, 1],
            iterations: 12,
            robust_scale: 20.0,
            min_gradient: 1.0,
            min_samples: 200,
            min_zncc: 0.9,
            max_shift_px: 15.0,
            lifted: 400,
        }
    }
}

/// Why the photometric stage gives no pose.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PhotoError {
    /// Too few textured object pixels.
    #[error("{found} textured object pixels, {need} needed")]
    TooFewSamples {
        /// Found.
        found: usize,
        /// Needed.
        need: usize,
    },
    /// The frames differ in size, so one window cannot fit both.
    #[error("live and bottleneck frames differ in size")]
    Size,
    /// The aligned pixels do not agree: not the same object, or not converged.
    #[error("aligned intensities disagree (ZNCC {0:.2})")]
    Disagree(f64),
    /// The solution left the feature stages' neighbourhood.
    #[error("photometric motion {0:.1} px away from the feature estimate")]
    Drifted(f64),
    /// The 3D fit failed.
    #[error("rigid fit of the aligned pixels: {0}")]
    Fit(#[from] FitError),
}

/// A photometric pose.
#[derive(Debug, Clone, PartialEq)]
pub struct PhotoFit {
    /// Pose of the bottleneck camera in the live camera frame.
    pub camera_delta: Isometry3<f64>,
    /// Aligned ZNCC in [-1, 1].
    pub zncc: f64,
    /// Samples used.
    pub samples: usize,
    /// Mean 3D distance of the lifted pairs after the fit, metres.
    pub residual_m: f64,
}

/// A blurred grey image of a frame region (at `x0, y0`) with its gradients.
struct Level {
    x0: usize,
    y0: usize,
    width: usize,
    height: usize,
    grey: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
}

/// A frame rectangle: only the crop window and its neighbourhood is ever sampled.
#[derive(Debug, Clone, Copy)]
struct Region {
    x0: usize,
    y0: usize,
    width: usize,
    height: usize,
}

fn grey(view: &RgbdView<'_>, r: Region) -> Vec<f32> {
    let mut out = Vec::with_capacity(r.width * r.height);
    for y in r.y0..r.y0 + r.height {
        let row = &view.rgb[(y * view.width + r.x0) * 3..(y * view.width + r.x0 + r.width) * 3];
        out.extend(
            row.chunks_exact(3).map(|p| {
                0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2])
            }),
        );
    }
    out
}

/// One box-blur pass of radius `r` along rows (`step` 1) or columns (`step` = width).
fn box_pass(src: &[f32], width: usize, height: usize, r: usize, horizontal: bool) -> Vec<f32> {
    let mut out = vec![0f32; src.len()];
    let (lines, len) = if horizontal {
        (height, width)
    } else {
        (width, height)
    };
    let at = |line: usize, k: usize| {
        if horizontal {
            line * width + k
        } else {
            k * width + line
        }
    };
    let mut prefix = vec![0f32; len + 1];
    for line in 0..lines {
        for k in 0..len {
            prefix[k + 1] = prefix[k] + src[at(line, k)];
        }
        for k in 0..len {
            let (lo, hi) = (k.saturating_sub(r), (k + r + 1).min(len));
            out[at(line, k)] = (prefix[hi] - prefix[lo]) / (hi - lo) as f32;
        }
    }
    out
}

impl Level {
    fn new(grey: &[f32], region: Region, radius: usize) -> Self {
        let (width, height) = (region.width, region.height);
        let mut g = grey.to_vec();
        for _ in 0..if radius > 0 { 2 } else { 0 } {
            g = box_pass(&g, width, height, radius, true);
            g = box_pass(&g, width, height, radius, false);
        }
        let (mut gx, mut gy) = (vec![0f32; g.len()], vec![0f32; g.len()]);
        for y in 1..height.saturating_sub(1) {
            for x in 1..width.saturating_sub(1) {
                let i = y * width + x;
                gx[i] = 0.5 * (g[i + 1] - g[i - 1]);
                gy[i] = 0.5 * (g[i + width] - g[i - width]);
            }
        }
        Level {
            x0: region.x0,
            y0: region.y0,
            width,
            height,
            grey: g,
            gx,
            gy,
        }
    }

    /// Bilinear (value, d/du, d/dv) at `(u, v)`, None outside.
    fn sample(&self, u: f64, v: f64) -> Option<(f64, f64, f64)> {
        let (u, v) = (u - self.x0 as f64, v - self.y0 as f64);
        if !(1.0..(self.width - 2) as f64).contains(&u)
            || !(1.0..(self.height - 2) as f64).contains(&v)
        {
            return None;
        }
        let (x0, y0) = (u.floor() as usize, v.floor() as usize);
        let (a, b) = (u - x0 as f64, v - y0 as f64);
        let i = y0 * self.width + x0;
        let lerp = |m: &[f32]| {
            let (p, q, s, t) = (
                f64::from(m[i]),
                f64::from(m[i + 1]),
                f64::from(m[i + self.width]),
                f64::from(m[i + self.width + 1]),
            );
            (1.0 - a) * (1.0 - b) * p + a * (1.0 - b) * q + (1.0 - a) * b * s + a * b * t
        };
        Some((lerp(&self.grey), lerp(&self.gx), lerp(&self.gy)))
    }
}

/// What the photometric stage aligns the live frame to.
#[derive(Debug, Clone, Copy)]
pub struct Goal<'a> {
    /// The bottleneck frame.
    pub bottleneck: &'a RgbdView<'a>,
    /// Its crop around the object.
    pub fine: &'a PreparedView,
    /// The demonstrated object's cells when the frame shows several (None: the whole
    /// foreground is the object).
    pub object: Option<&'a CellMask>,
}

/// Refines `init` photometrically: the goal's object pixels inside its crop window (above
/// its support plane by `cfg.min_height_m`), aligned to the live frame; the 4-DOF fit turns
/// about `axis`.
pub fn refine(
    goal: Goal<'_>,
    live: &RgbdView<'_>,
    axis: &Unit<Vector3<f64>>,
    init: &Isometry3<f64>,
    cfg: &AlignConfig,
    params: &PhotoParams,
) -> Result<PhotoFit, PhotoError> {
    let Goal {
        bottleneck,
        fine,
        object,
    } = goal;
    let (min_height_m, depth_window) = (cfg.min_height_m, cfg.depth_window);
    let region = search_region(fine, bottleneck, params);
    if live.width != bottleneck.width || live.height != bottleneck.height {
        return Err(PhotoError::Size);
    }
    let grey_b = grey(bottleneck, region);
    let grey_l = grey(live, region);
    let sharp_b = Level::new(&grey_b, region, 0);
    let samples = object_samples(bottleneck, fine, object, &sharp_b, min_height_m, params);
    if samples.len() < params.min_samples {
        return Err(PhotoError::TooFewSamples {
            found: samples.len(),
            need: params.min_samples,
        });
    }
    let n = samples.len() as f64;
    let centre = (
        samples.iter().map(|s| s.0).sum::<f64>() / n,
        samples.iter().map(|s| s.1).sum::<f64>() / n,
    );
    let projected: Vec<Pair2> = samples
        .iter()
        .filter_map(|&(u, v, p)| Some(((u, v), live.intrinsics.project(&(init * p))?)))
        .collect();
    let start = procrustes_2d(&projected, centre);
    let mut warp = start;
    let c2 = params.robust_scale * params.robust_scale;
    for &radius in &params.blur_radii {
        let lb = Level::new(&grey_b, region, radius);
        let ll = Level::new(&grey_l, region, radius);
        let targets: Vec<f64> = samples
            .iter()
            .map(|&(u, v, _)| lb.sample(u, v).map_or(f64::NAN, |s| s.0))
            .collect();
        for _ in 0..params.iterations {
            let (mut hh, mut g) = (Matrix3::<f64>::zeros(), Vector3::<f64>::zeros());
            for (&(u, v, _), &t) in samples.iter().zip(&targets) {
                let (wu, wv) = warp.apply(centre, u, v);
                let Some((val, gu, gv)) = ll.sample(wu, wv).filter(|_| t.is_finite()) else {
                    continue;
                };
                let r = val - t;
                let (du, dv) = warp.d_theta(centre, u, v);
                let j = Vector3::new(gu * du + gv * dv, gu, gv);
                let weight = 1.0 / (1.0 + r * r / c2);
                hh += j * j.transpose() * weight;
                g += j * (r * weight);
            }
            let Some(step) = hh.lu().solve(&(-g)) else {
                break;
            };
            warp = Warp {
                theta: warp.theta + step.x,
                tc: warp.tc + step.y,
                tr: warp.tr + step.z,
            };
            if step.y.hypot(step.z) + step.x.abs() * 100.0 < 1e-3 {
                break;
            }
        }
    }
    let drift = samples
        .iter()
        .map(|&(u, v, _)| {
            let (a, b) = (warp.apply(centre, u, v), start.apply(centre, u, v));
            (a.0 - b.0).hypot(a.1 - b.1)
        })
        .fold(0.0, f64::max);
    if !drift.is_finite() || drift > params.max_shift_px {
        return Err(PhotoError::Drifted(drift));
    }
    let sharp_l = Level::new(&grey_l, region, 0);
    let zncc = zncc(&samples, &sharp_b, &sharp_l, &warp, centre);
    if zncc.is_nan() || zncc < params.min_zncc {
        return Err(PhotoError::Disagree(zncc));
    }
    let every = (samples.len() / params.lifted.max(1)).max(1);
    let (src, dst): (Vec<Point3<f64>>, Vec<Point3<f64>>) = samples
        .iter()
        .step_by(every)
        .filter_map(|&(u, v, p)| {
            let (wu, wv) = warp.apply(centre, u, v);
            let q = RgbdView::point_near(live, wu, wv, depth_window)?;
            Some((p, q))
        })
        .unzip();
    let camera_delta = rigid::fit_4dof(&src, &dst, axis)?;
    let residual_m = src
        .iter()
        .zip(&dst)
        .map(|(s, d)| (camera_delta * s - d).norm())
        .sum::<f64>()
        / src.len().max(1) as f64;
    Ok(PhotoFit {
        camera_delta,
        zncc,
        samples: src.len(),
        residual_m,
    })
}

/// The crop window grown by the largest allowed motion plus the blur's reach, inside the
/// frame.
fn search_region(fine: &PreparedView, view: &RgbdView<'_>, params: &PhotoParams) -> Region {
    let map = fine.features.map;
    let reach = params.max_shift_px as usize + 4 * params.blur_radii.iter().max().unwrap_or(&0) + 4;
    let (x0, y0) = (
        (map.x0 as usize).saturating_sub(reach),
        (map.y0 as usize).saturating_sub(reach),
    );
    let x1 = (map.x0 as usize + map.side() + reach).min(view.width);
    let y1 = (map.y0 as usize + map.side() + reach).min(view.height);
    Region {
        x0,
        y0,
        width: x1 - x0,
        height: y1 - y0,
    }
}

/// Textured object pixels of the bottleneck inside the crop window, with their 3D points:
/// of the demonstrated `object` only when the frame shows several (None: all that stands
/// above the table). A distractor beside it in the demo is elsewhere or gone in the live
/// frame, and its pixels would make the same object's aligned intensities disagree (the
/// closed-loop bench's hats with two distractors: ZNCC 0.71-0.79, against 0.99 alone).
fn object_samples(
    view: &RgbdView<'_>,
    fine: &PreparedView,
    object: Option<&CellMask>,
    sharp: &Level,
    min_height_m: f64,
    params: &PhotoParams,
) -> Vec<(f64, f64, Point3<f64>)> {
    let map = fine.features.map;
    let side = map.side();
    let (x0, y0) = (map.x0 as usize, map.y0 as usize);
    let mut out = Vec::new();
    for y in (y0..(y0 + side).min(view.height)).step_by(params.stride.max(1)) {
        for x in (x0..(x0 + side).min(view.width)).step_by(params.stride.max(1)) {
            let i = (y - sharp.y0) * sharp.width + (x - sharp.x0);
            if f64::from(sharp.gx[i]).hypot(f64::from(sharp.gy[i])) < params.min_gradient
                || object.is_some_and(|o| !o.contains(x as f64, y as f64))
            {
                continue;
            }
            let Some(p) = view.point_near(x as f64, y as f64, 0) else {
                continue;
            };
            if fine.plane.is_some_and(|pl| pl.height(&p) <= min_height_m) {
                continue;
            }
            out.push((x as f64, y as f64, p));
        }
    }
    out
}

fn zncc(
    samples: &[(f64, f64, Point3<f64>)],
    b: &Level,
    l: &Level,
    warp: &Warp,
    centre: (f64, f64),
) -> f64 {
    let pairs: Vec<(f64, f64)> = samples
        .iter()
        .filter_map(|&(u, v, _)| {
            let (wu, wv) = warp.apply(centre, u, v);
            Some((b.sample(u, v)?.0, l.sample(wu, wv)?.0))
        })
        .collect();
    let n = pairs.len() as f64;
    if n < 2.0 {
        return f64::NAN;
    }
    let (ma, mb) = (
        pairs.iter().map(|p| p.0).sum::<f64>() / n,
        pairs.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (a, b) in &pairs {
        sab += (a - ma) * (b - mb);
        saa += (a - ma) * (a - ma);
        sbb += (b - mb) * (b - mb);
    }
    sab / (saa * sbb).sqrt().max(1e-12)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_blur_keeps_constants_and_spreads_a_spike() {
        let mut img = vec![10f32; 9 * 7];
        let flat = box_pass(&img, 9, 7, 2, true);
        assert!(flat.iter().all(|v| (v - 10.0).abs() < 1e-5));
        img[3 * 9 + 4] = 60.0;
        let b = box_pass(&img, 9, 7, 1, true);
        assert!((b[3 * 9 + 4] - (80.0 / 3.0)).abs() < 1e-4);
        assert!((b[3 * 9 + 3] - (80.0 / 3.0)).abs() < 1e-4);
        assert!((b[2 * 9 + 4] - 10.0).abs() < 1e-5);
    }

    #[test]
    fn zncc_is_one_for_a_gain_and_offset() {
        let (w, h) = (20, 20);
        let g: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 101) as f32).collect();
        let g2: Vec<f32> = g.iter().map(|v| 2.0 * v + 5.0).collect();
        let region = Region {
            x0: 0,
            y0: 0,
            width: w,
            height: h,
        };
        let (a, b) = (Level::new(&g, region, 0), Level::new(&g2, region, 0));
        let samples: Vec<(f64, f64, Point3<f64>)> = (3..15)
            .flat_map(|y| (3..15).map(move |x| (x as f64, y as f64, Point3::origin())))
            .collect();
        let id = Warp {
            theta: 0.0,
            tc: 0.0,
            tr: 0.0,
        };
        assert!((zncc(&samples, &a, &b, &id, (8.0, 8.0)) - 1.0).abs() < 1e-9);
    }
}
