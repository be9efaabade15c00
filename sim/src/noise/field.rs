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
    /// A random shift of the grid (pixels), so the blobs of two seeds do not sit on the
    /// same lattice.
    offset: (f32, f32),
    grid: Vec<f32>,
    /// Runs of image columns between the same two grid columns: the first grid column
    /// and the run's image columns (start, end exclusive).
    spans: Vec<(usize, usize, usize)>,
    /// Per image column: the weights of its two grid columns, each divided by the norm of
    /// the two.
    column_weights: (Vec<f32>, Vec<f32>),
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
            .extend((0..self.cols * rows).map(|_| super::normal::gaussian(&mut rng)));
        self.spans.clear();
        let (w0, w1) = &mut self.column_weights;
        w0.clear();
        w1.clear();
        for x in 0..width {
            let (i, a, inv_norm) = weights(x as f32 + self.offset.0, cell);
            w0.push((1.0 - a) * inv_norm);
            w1.push(a * inv_norm);
            match self.spans.last_mut() {
                Some((last, _, end)) if *last == i => *end = x + 1,
                _ => self.spans.push((i, x, x + 1)),
            }
        }
    }

    /// The grid values: N(0, 1) each. Interpolation is linear, so a field whose grid is
    /// `a * g1 + b * g2` (with `a² + b² = 1`) is `a` times the field of `g1` plus `b` times
    /// that of `g2`, and still N(0, 1) at every pixel.
    pub(super) fn grid(&self) -> &[f32] {
        &self.grid
    }

    /// The grid values, to mix another grid in (see [`BlobField::grid`]).
    pub(super) fn grid_mut(&mut self) -> &mut [f32] {
        &mut self.grid
    }

    /// Row `y` of the field into `out` (one value per image column). Bilinear
    /// interpolation is separable and so is the norm of its weights: a row costs one blend
    /// of two grid rows, then per run of columns between the same two grid columns, two
    /// multiply-adds per pixel with the two grid values fixed.
    #[inline]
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
        let (b, (w0, w1)) = (&self.blended, &self.column_weights);
        for &(ix, start, end) in &self.spans {
            let (left, right) = (b[ix], b[ix + 1]);
            let run = out[start..end]
                .iter_mut()
                .zip(&w0[start..end])
                .zip(&w1[start..end]);
            for ((o, &w0), &w1) in run {
                *o = w0 * left + w1 * right;
            }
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
