//! The depth half of the sensor: where a stereo pair cannot measure (the shadow beside a
//! depth jump, the band along it), and how a measured depth errs (disparity noise, then the
//! disparity's and the depth unit's quantisation).

/// The stereo pair as far as depth error goes, in the units the loop works in: depth
/// units and disparity steps.
#[derive(Debug, Clone, Copy)]
pub(super) struct Stereo {
    /// Disparity in steps times depth in units: `fb / (depth_scale * step)`, so a depth of
    /// `d` units has a disparity of `k / d` steps.
    k: f32,
    /// Standard deviation of a disparity, steps (the matcher's subpixel RMS / the step).
    sigma_steps: f32,
    /// The disparity step, pixels.
    step_px: f32,
}

impl Stereo {
    /// The pair of focal length times baseline `fb` (pixel metres), subpixel RMS
    /// `sigma_px` and disparity step `step_px` (pixels), for depths of `depth_scale`
    /// metres per unit.
    pub(super) fn new(fb: f32, sigma_px: f32, step_px: f32, depth_scale: f32) -> Self {
        Self {
            k: fb / (depth_scale * step_px),
            sigma_steps: sigma_px / step_px,
            step_px,
        }
    }

    /// The disparity of each depth of `row` (units), in steps; infinite for a hole. One
    /// division per pixel, shared by the shadow and the noise.
    pub(super) fn disparities(&self, row: &[u16], out: &mut [f32]) {
        for (o, &d) in out.iter_mut().zip(row) {
            *o = self.k / d as f32;
        }
    }

    /// A depth of `disparity` steps as the sensor reports it (units), given a unit normal
    /// sample `g`: the disparity plus `g * sigma`, rounded to the disparity step, back to
    /// depth and rounded to the unit. A disparity error of sigma is a depth error of
    /// `z² sigma / fb`: the error grows with the square of the distance, and so does the
    /// step. 0 (no reading) where the rounded disparity is not positive.
    #[inline]
    pub(super) fn measure(&self, disparity: f32, g: f32) -> u16 {
        // +0.5 and truncate: `round` is a libm call on x86-64; a negative value
        // clamps to 0 steps. Branch-free (a hole gives some value the caller discards),
        // so a row of these vectorises; `as` would add a scalar saturation fix-up per lane.
        let steps = to_int(disparity + g * self.sigma_steps + 0.5, 0.0, 1e9);
        let z = to_int(self.k / steps as f32 + 0.5, 1.0, u16::MAX as f32);
        if steps == 0 { 0 } else { z as u16 }
    }

    /// Marks (sets to 1) the stereo shadow in one row of depths (units) with their
    /// `disparity` (steps): pixels of the reference (left) imager that the right imager,
    /// `baseline` to the camera's +x, cannot see because something nearer to their right
    /// covers them. A point at column u with disparity d appears at u - d in the right
    /// image; a nearer point q right of p (u_q > u_p) hides p when u_q - d_q <= u_p - d_p.
    /// One sweep from the right, keeping the smallest u - d so far, finds them all: a band
    /// on the left of every near surface as wide as the disparity jump, as a D435 shows.
    /// Holes are skipped (and may be marked: they read 0 either way).
    pub(super) fn mark_shadow(&self, row: &[u16], disparity: &[f32], shadow: &mut [u8]) {
        let mut reach = f32::INFINITY;
        let pixels = row.iter().zip(disparity).zip(shadow.iter_mut());
        for (u, ((&d, &disparity), m)) in pixels.enumerate().rev() {
            // A hole's key is +inf: above any reach, and leaves the reach alone.
            let key = if d == 0 {
                f32::INFINITY
            } else {
                u as f32 - disparity * self.step_px
            };
            *m = (key > reach) as u8;
            // Not `f32::min`: its NaN handling lengthens this serial chain, and keys are
            // never NaN.
            reach = if key < reach { key } else { reach };
        }
    }
}

/// Thresholds of the hole field by kind of surface (the normal quantiles of their hole
/// shares): a pixel is a hole where the field is below the largest that applies.
#[derive(Debug, Clone, Copy)]
pub(super) struct Holes {
    /// Every surface.
    pub(super) any: f32,
    /// In the band along a depth jump.
    pub(super) edge: f32,
    /// Dark surfaces: luma below `dark_luma`.
    pub(super) dark: f32,
    /// Saturated surfaces: luma above `bright_luma`.
    pub(super) bright: f32,
    /// Luma levels (299 R + 587 G + 114 B) of dark and saturated surfaces.
    pub(super) dark_luma: u32,
    pub(super) bright_luma: u32,
}

/// One image row's inputs beside its clean depth, one entry (three for `rgb`) per pixel.
pub(super) struct Row<'a> {
    /// 1 in the band along a depth jump.
    pub(super) edge: &'a [u8],
    /// 1 in the stereo shadow (ignored where the depth is a hole).
    pub(super) shadow: &'a [u8],
    /// The clean colour.
    pub(super) rgb: &'a [u8],
    /// The hole field.
    pub(super) field: &'a [f32],
    /// The clean disparity, steps.
    pub(super) disparity: &'a [f32],
    /// 32 random bits per pixel for its disparity noise.
    pub(super) draws: &'a [u32],
}

/// Turns one row of clean depth into what the sensor reports: 0 in the shadow and the
/// holes, a noisy quantised measurement elsewhere. Where the CPU has AVX2 (checked once
/// and cached by the standard library) the same code runs compiled for it: eight lanes
/// instead of SSE2's four for the divisions and conversions that dominate.
pub(super) fn corrupt_row(stereo: &Stereo, holes: &Holes, inputs: &Row, depth: &mut [u16]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        unsafe { corrupt_row_avx2(stereo, holes, inputs, depth) };
        return;
    }
    corrupt_row_generic(stereo, holes, inputs, depth);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn corrupt_row_avx2(stereo: &Stereo, holes: &Holes, inputs: &Row, depth: &mut [u16]) {
    corrupt_row_generic(stereo, holes, inputs, depth);
}

#[inline(always)]
pub(super) fn corrupt_row_generic(stereo: &Stereo, holes: &Holes, inputs: &Row, depth: &mut [u16]) {
    let pixels = depth
        .iter_mut()
        .zip(inputs.edge.iter().zip(inputs.shadow))
        .zip(inputs.rgb.chunks_exact(3))
        .zip(inputs.field.iter().zip(inputs.disparity))
        .zip(inputs.draws);
    for ((((d, (&edge, &shadow)), px), (&f, &disparity)), &r) in pixels {
        let luma = 299 * px[0] as u32 + 587 * px[1] as u32 + 114 * px[2] as u32;
        let mut t = holes.any;
        if edge != 0 {
            t = t.max(holes.edge);
        }
        if luma < holes.dark_luma {
            t = t.max(holes.dark);
        }
        if luma > holes.bright_luma {
            t = t.max(holes.bright);
        }
        let hole = (*d == 0) | (shadow != 0) | (f < t);
        let measured = stereo.measure(disparity, super::normal::gaussian_from_u32(r));
        *d = if hole { 0 } else { measured };
    }
}

/// `v` clamped to `lo..=hi` and truncated towards zero; `lo` and `hi` must lie in i32's
/// range.
#[inline]
fn to_int(v: f32, lo: f32, hi: f32) -> i32 {
    debug_assert!(lo >= i32::MIN as f32 && hi <= i32::MAX as f32);
    // `max` and `min` return the other operand for NaN, so `c` is a number in range.
    let c = v.max(lo).min(hi);
    // SAFETY: `c` is finite and within i32 (above), as `to_int_unchecked` requires.
    unsafe { c.to_int_unchecked() }
}

/// Marks (sets to 1) pixels within `radius` pixels (a square) of a depth jump larger than
/// `jump` units to a 4-neighbour, or of the border of a hole, from the clean depth: where
/// block matching straddles two surfaces and fails. `spare` is scratch.
pub(super) fn mark_edge_band(
    width: usize,
    depth: &[u16],
    jump: u16,
    radius: usize,
    mask: &mut Vec<u8>,
    spare: &mut Vec<u8>,
) {
    mask.clear();
    mask.resize(depth.len(), 0);
    mark_jumps(width, depth, jump, mask);
    dilate(width, radius, mask, spare);
}

/// Sets both pixels (to 1) of every 4-neighbour pair that differs by more than `jump`
/// units or where one side is a hole. Branch-free byte passes the compiler vectorises.
fn mark_jumps(width: usize, depth: &[u16], jump: u16, seeds: &mut [u8]) {
    if width < 2 {
        return;
    }
    let differs = |a: u16, b: u16| (((a == 0) != (b == 0)) | (a.abs_diff(b) > jump)) as u8;
    let mut pairs = vec![0u8; width - 1];
    for (row, s) in depth.chunks_exact(width).zip(seeds.chunks_exact_mut(width)) {
        for (e, (&a, &b)) in pairs.iter_mut().zip(row.iter().zip(&row[1..])) {
            *e = differs(a, b);
        }
        for (s, &e) in s.iter_mut().zip(&pairs) {
            *s |= e;
        }
        for (s, &e) in s[1..].iter_mut().zip(&pairs) {
            *s |= e;
        }
    }
    for (y, pair) in depth
        .chunks_exact(width)
        .collect::<Vec<_>>()
        .windows(2)
        .enumerate()
    {
        let (above, below) = seeds[y * width..(y + 2) * width].split_at_mut(width);
        let rows = above
            .iter_mut()
            .zip(below.iter_mut())
            .zip(pair[0].iter().zip(pair[1]));
        for ((a, b), (&p, &q)) in rows {
            let e = differs(p, q);
            *a |= e;
            *b |= e;
        }
    }
}

/// Grows a 0/1 `mask` by a (2r+1)² square in place: along rows, then along columns, each as
/// a few shifted ORs. Shifts of 1, 2, 4, ... pixels (the last one shorter) add up to any
/// radius: {-a, 0, a} + {-b, 0, b} covers a gapless interval while b <= 2a + 1.
fn dilate(width: usize, r: usize, mask: &mut Vec<u8>, spare: &mut Vec<u8>) {
    spare.clear();
    spare.resize(mask.len(), 0);
    let mut covered = 0;
    while covered < r {
        let shift = (covered + 1).min(r - covered);
        for (src, dst) in mask.chunks_exact(width).zip(spare.chunks_exact_mut(width)) {
            or_shifted(src, dst, shift);
        }
        std::mem::swap(mask, spare);
        covered += shift;
    }
    let mut covered = 0;
    while covered < r {
        let shift = (covered + 1).min(r - covered);
        or_shifted(mask, spare, shift * width);
        std::mem::swap(mask, spare);
        covered += shift;
    }
}

/// `dst[i] = src[i - k] | src[i] | src[i + k]`, missing neighbours counting as 0.
fn or_shifted(src: &[u8], dst: &mut [u8], k: usize) {
    dst.copy_from_slice(src);
    if k >= src.len() {
        return;
    }
    let len = src.len();
    for (d, &s) in dst[k..].iter_mut().zip(&src[..len - k]) {
        *d |= s;
    }
    for (d, &s) in dst[..len - k].iter_mut().zip(&src[k..]) {
        *d |= s;
    }
}
