//! The depth half of the sensor: where a stereo pair cannot measure (the shadow beside a
//! depth jump, the band along it), and how a measured depth errs (disparity noise, then the
//! disparity's and the depth unit's quantisation).

/// The stereo pair as far as depth error goes.
#[derive(Debug, Clone, Copy)]
pub(super) struct Stereo {
    /// Focal length times baseline, pixel metres: disparity = `fb / z`.
    pub(super) fb: f32,
    /// Standard deviation of a disparity, pixels (the matcher's subpixel RMS).
    pub(super) sigma_px: f32,
    /// Smallest disparity step, pixels.
    pub(super) step_px: f32,
}

impl Stereo {
    /// A depth `z` (metres) as the sensor reports it, given a unit normal sample `g`: the
    /// disparity `fb / z` plus `g * sigma`, rounded to the disparity step, back to depth. A
    /// disparity error of sigma is a depth error of `z² sigma / fb`: the error grows with
    /// the square of the distance, and so does the step. `None` where the disparity is not
    /// positive (no reading).
    #[inline]
    pub(super) fn measure(&self, z: f32, g: f32) -> Option<f32> {
        let disparity = self.fb / z + g * self.sigma_px;
        // +0.5 and truncate (the value is positive): `round` is a libm call on x86-64.
        let steps = (disparity / self.step_px + 0.5) as u32;
        (steps > 0).then(|| self.fb / (steps as f32 * self.step_px))
    }
}

/// Marks the stereo shadow: pixels of the reference (left) imager that the right imager,
/// `baseline` to the camera's +x, cannot see because something nearer to their right
/// covers them. A point at column u with disparity d appears at u - d in the right image;
/// a nearer point q right of p (u_q > u_p) hides p when u_q - d_q <= u_p - d_p. One sweep
/// from the right per row, keeping the smallest u - d so far, finds them all: a band on
/// the left of every near surface as wide as the disparity jump, as a D435 shows.
pub(super) fn mark_shadow(
    width: usize,
    depth: &[u16],
    depth_scale: f32,
    fb: f32,
    mask: &mut [bool],
) {
    for (row, mask_row) in depth.chunks_exact(width).zip(mask.chunks_exact_mut(width)) {
        let mut reach = f32::INFINITY;
        for (u, (&d, m)) in row.iter().zip(mask_row.iter_mut()).enumerate().rev() {
            if d == 0 {
                continue;
            }
            let key = u as f32 - fb / (d as f32 * depth_scale);
            if key > reach {
                *m = true;
            }
            reach = reach.min(key);
        }
    }
}

/// Marks pixels within `radius` pixels (a square) of a depth jump larger than `jump`
/// units to a 4-neighbour, or of the border of a hole, from the clean depth: where block
/// matching straddles two surfaces and fails.
pub(super) fn mark_edge_band(
    width: usize,
    height: usize,
    depth: &[u16],
    jump: u16,
    radius: usize,
    mask: &mut [bool],
    scratch: &mut Vec<u16>,
) {
    let differs = |a: u16, b: u16| (a == 0) != (b == 0) || a.abs_diff(b) > jump;
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            let d = depth[i];
            if x + 1 < width && differs(d, depth[i + 1]) {
                mask[i] = true;
                mask[i + 1] = true;
            }
            if y + 1 < height && differs(d, depth[i + width]) {
                mask[i] = true;
                mask[i + width] = true;
            }
        }
    }
    dilate(width, height, radius, mask, scratch);
}

/// Grows `mask` by a (2r+1)² square: a running count along each row, then a running
/// count per column while sliding a window of rows down the image.
fn dilate(width: usize, height: usize, r: usize, mask: &mut [bool], count: &mut Vec<u16>) {
    if r == 0 {
        return;
    }
    let mut rows = vec![false; width * height];
    for (src, dst) in mask.chunks_exact(width).zip(rows.chunks_exact_mut(width)) {
        let mut n = src[..r.min(width)].iter().filter(|&&m| m).count();
        for x in 0..width {
            if x + r < width && src[x + r] {
                n += 1;
            }
            dst[x] = n > 0;
            if x >= r && src[x - r] {
                n -= 1;
            }
        }
    }
    count.clear();
    count.resize(width, 0);
    let add = |count: &mut [u16], row: &[bool], sign: i32| {
        for (c, &m) in count.iter_mut().zip(row) {
            if m {
                *c = (*c as i32 + sign) as u16;
            }
        }
    };
    for y in 0..r.min(height) {
        add(count, &rows[y * width..(y + 1) * width], 1);
    }
    for y in 0..height {
        if y + r < height {
            add(count, &rows[(y + r) * width..(y + r + 1) * width], 1);
        }
        for (m, &c) in mask[y * width..(y + 1) * width]
            .iter_mut()
            .zip(count.iter())
        {
            *m = c > 0;
        }
        if y >= r {
            add(count, &rows[(y - r) * width..(y - r + 1) * width], -1);
        }
    }
}
