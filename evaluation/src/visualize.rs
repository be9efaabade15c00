//! The visual check: bottleneck and live images side by side with the matched pairs drawn
//! (inliers green, outliers red), and below each the saliency map with the foreground
//! patches outlined.

use anyhow::{Context, Result};
use image::{Rgb, RgbImage};
use perception_proc::align::{self, Alignment};
use perception_proc::config::PerceptionConfig;
use perception_proc::pipeline::{BOTTLENECK_STEM, view_of};
use perception_proc::view::{self, PreparedView};
use shm_types::RgbdImage;
use std::path::Path;

/// Loads `bottleneck.*` from `dir`, or else its first recorded frame.
fn load_any(dir: &Path) -> Result<RgbdImage> {
    if dir.join(format!("{BOTTLENECK_STEM}.json")).is_file() {
        return shm_types::load_rgbd(dir, BOTTLENECK_STEM)
            .with_context(|| format!("loading {}", dir.display()));
    }
    let stems =
        shm_types::rgbd::list_frames(dir).with_context(|| format!("listing {}", dir.display()))?;
    let first = stems.first().with_context(|| {
        format!(
            "`{}` holds no RGB-D frame (*.json + *.rgb.png + *.depth.png)",
            dir.display()
        )
    })?;
    shm_types::load_rgbd(dir, first).with_context(|| format!("loading {}/{first}", dir.display()))
}

/// Aligns `live` to `bottleneck` and writes the picture to `out`; returns a summary line.
pub fn visualize(
    config: &PerceptionConfig,
    bottleneck: &Path,
    live: &Path,
    out: &Path,
) -> Result<String> {
    let mut p = config.open_session()?;
    let b_img = load_any(bottleneck)?;
    let l_img = load_any(live)?;
    let b = p.bottleneck_from_image(b_img.clone())?;
    let (features, _) = p.features(&view_of(&l_img))?;
    let l = view::prepare_view(
        features,
        &view_of(&l_img),
        l_img.world_from_camera.as_ref(),
        &p.config,
        "live",
    )?;
    let result = align::align(&b.view, &l, &p.config);
    let summary = match &result {
        Ok(a) => {
            let t = a.camera_delta.translation.vector * 1e3;
            let (r, pch, y) = a.camera_delta.rotation.euler_angles();
            format!(
                "camera_delta t = [{:.1}, {:.1}, {:.1}] mm, rpy = [{:.1}, {:.1}, {:.1}] deg, {}/{} inliers, residual {:.1} mm",
                t.x,
                t.y,
                t.z,
                r.to_degrees(),
                pch.to_degrees(),
                y.to_degrees(),
                a.inliers,
                a.pairs.len(),
                a.residual_m * 1e3
            )
        }
        Err(e) => format!("no transform: {e}"),
    };
    draw(&b_img, &b.view, &l_img, &l, result.as_ref().ok())
        .save(out)
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(summary)
}

fn draw(
    b_img: &RgbdImage,
    b: &PreparedView,
    l_img: &RgbdImage,
    l: &PreparedView,
    alignment: Option<&Alignment>,
) -> RgbImage {
    let (w, h) = (b_img.width.max(l_img.width), b_img.height.max(l_img.height));
    let mut canvas = RgbImage::new(2 * w, 2 * h);
    for (img, view, x0) in [(b_img, b, 0), (l_img, l, w)] {
        blit(&mut canvas, img, x0, 0, None);
        blit(&mut canvas, img, x0, h, Some(view));
        outline_foreground(&mut canvas, view, x0, h);
    }
    if let Some(a) = alignment {
        for fp in &a.pairs {
            let g = b.features.grid;
            let (bu, bv) = b.features.map.patch_centre(fp.pair.a / g, fp.pair.a % g);
            let (lu, lv) = l.features.map.patch_centre(fp.pair.b / g, fp.pair.b % g);
            let colour = if fp.inlier {
                Rgb([40, 230, 60])
            } else {
                Rgb([240, 50, 40])
            };
            line(&mut canvas, (bu, bv), (lu + w as f64, lv), colour);
            dot(&mut canvas, bu, bv, colour);
            dot(&mut canvas, lu + w as f64, lv, colour);
        }
    }
    canvas
}

/// Copies an image; with a view, blends the saliency in as a heat map (red = salient).
fn blit(canvas: &mut RgbImage, img: &RgbdImage, x0: u32, y0: u32, saliency: Option<&PreparedView>) {
    for y in 0..img.height {
        for x in 0..img.width {
            let i = ((y * img.width + x) * 3) as usize;
            let mut px = [img.rgb[i], img.rgb[i + 1], img.rgb[i + 2]];
            if let Some(view) = saliency {
                let saliency_at = |p: usize| view.features.saliency.get(p).copied();
                let s = patch_at(view, x as f64, y as f64)
                    .and_then(saliency_at)
                    .unwrap_or(0.0);
                let grey = (px.iter().map(|&c| c as f32).sum::<f32>() / 3.0) * 0.4;
                px = [
                    (grey + 150.0 * s) as u8,
                    grey as u8,
                    (grey + 150.0 * (1.0 - s)) as u8,
                ];
            }
            canvas.put_pixel(x0 + x, y0 + y, Rgb(px));
        }
    }
}

/// The patch covering frame pixel (x, y), if any.
fn patch_at(view: &PreparedView, x: f64, y: f64) -> Option<usize> {
    let m = view.features.map;
    let c = ((x - m.x0) / m.patch_pixels()).floor();
    let r = ((y - m.y0) / m.patch_pixels()).floor();
    let g = view.features.grid as f64;
    (c >= 0.0 && r >= 0.0 && c < g && r < g).then_some((r * g + c) as usize)
}

fn outline_foreground(canvas: &mut RgbImage, view: &PreparedView, x0: u32, y0: u32) {
    let g = view.features.grid;
    let m = view.features.map;
    let side = m.patch_pixels();
    for (i, _) in view.mask.iter().enumerate().filter(|(_, m)| **m) {
        let (left, top) = (m.x0 + (i % g) as f64 * side, m.y0 + (i / g) as f64 * side);
        let (right, bottom) = (left + side - 1.0, top + side - 1.0);
        let c = Rgb([255, 255, 0]);
        let o = (x0 as f64, y0 as f64);
        line(canvas, (left + o.0, top + o.1), (right + o.0, top + o.1), c);
        line(
            canvas,
            (left + o.0, bottom + o.1),
            (right + o.0, bottom + o.1),
            c,
        );
        line(
            canvas,
            (left + o.0, top + o.1),
            (left + o.0, bottom + o.1),
            c,
        );
        line(
            canvas,
            (right + o.0, top + o.1),
            (right + o.0, bottom + o.1),
            c,
        );
    }
}

fn put(canvas: &mut RgbImage, x: f64, y: f64, c: Rgb<u8>) {
    if x >= 0.0 && y >= 0.0 && (x as u32) < canvas.width() && (y as u32) < canvas.height() {
        canvas.put_pixel(x as u32, y as u32, c);
    }
}

fn line(canvas: &mut RgbImage, a: (f64, f64), b: (f64, f64), c: Rgb<u8>) {
    let steps = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as usize;
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        put(canvas, a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1), c);
    }
}

fn dot(canvas: &mut RgbImage, x: f64, y: f64, c: Rgb<u8>) {
    for dy in -3..=3 {
        for dx in -3..=3 {
            if dx * dx + dy * dy <= 9 {
                put(canvas, x + dx as f64, y + dy as f64, c);
            }
        }
    }
}
