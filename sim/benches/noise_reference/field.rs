//! Spatially correlated random fields: what makes holes come in blobs, not single pixels.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// A unit-variance Gaussian random field over the image, smooth at the scale of `cell`
/// pixels: N(0, 1) values on a coarse grid, interpolated bilinearly and divided by the
/// norm of the interpolation weights, so every pixel's value is exactly N(0, 1) while
/// neighbours within a cell are strongly correlated. Thresholding it at the normal
/// quantile of `p` marks a share `p` of the pixels, in blobs about a cell across.
#[derive(Debug, Clone, Default)]
pub(super) struct BlobField {
    cols: usize,
    cell: f32,
    /// A random shift of the grid (pixels), so blob centres of two fields do not line up.
    offset: (f32, f32),
    grid: Vec<f32>,
    /// Per image column: its grid column, the weight of the next one, and the inverse norm
    /// of the two weights.
    columns: Vec<(usize, f32, f32)>,
    /// The two grid rows of the current image row, blended.
    blended: Vec<f32>,
}

impl BlobField {
    /// Draws the grid for a `width` x `height` image with blobs of `cell` pixels.
    pub(super) fn draw(&mut self, seed: u64, width: usize, height: usize, cell: f32) {
        let cell = cell.max(1.0);
        self.cell = cell;
        self.cols = (width as f32 / cell).ceil() as usize + 3;
        let rows = (height as f32 / cell).ceil() as usize + 3;
        let mut rng = SmallRng::seed_from_u64(seed);
        self.offset = (rng.random::<f32>() * cell, rng.random::<f32>() * cell);
        self.grid.clear();
        self.grid
            .extend((0..self.cols * rows).map(|_| super::colour::gaussian(&mut rng)));
        self.columns.clear();
        self.columns.extend((0..width).map(|x| {
            let (i, a, inv_norm) = weights(x as f32 + self.offset.0, cell);
            (i, a, inv_norm)
        }));
    }

    /// Row `y` of the field into `out` (one value per image column). Bilinear
    /// interpolation is separable and so is the norm of its weights: a row costs one blend
    /// of two grid rows, then two multiply-adds and a multiply per pixel.
    pub(super) fn row(&mut self, y: usize, out: &mut [f32]) {
        let (iy, ay, inv_ny) = weights(y as f32 + self.offset.1, self.cell);
        let c = self.cols;
        let (g0, g1) = (
            &self.grid[iy * c..(iy + 1) * c],
            &self.grid[(iy + 1) * c..(iy + 2) * c],
        );
        self.blended.clear();
        self.blended.extend(
            g0.iter()
                .zip(g1)
                .map(|(a, b)| ((1.0 - ay) * a + ay * b) * inv_ny),
        );
        let b = &self.blended;
        for (o, &(ix, ax, inv_nx)) in out.iter_mut().zip(&self.columns) {
            *o = ((1.0 - ax) * b[ix] + ax * b[ix + 1]) * inv_nx;
        }
    }
}

/// Grid cell, weight of the next grid point and inverse norm of the two weights for a
/// position `p` (pixels) on a grid of `cell` pixels.
fn weights(p: f32, cell: f32) -> (usize, f32, f32) {
    let f = p / cell;
    let i = f as usize;
    let a = f - i as f32;
    (i, a, 1.0 / ((1.0 - a) * (1.0 - a) + a * a).sqrt())
}

/// The standard normal quantile Φ⁻¹(p) (Acklam's rational approximation, relative error
/// below 1.2e-9); -inf for p <= 0 and +inf for p >= 1.
pub(super) fn normal_quantile(p: f64) -> f64 {
    if p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    const LOW: f64 = 0.02425;
    if p < LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}
