//! Seeded sensor noise in the style of an Intel RealSense D435 (active IR stereo, depth
//! registered to the colour image): depth error that grows with the square of the
//! distance, quantised like the sensor's disparity and depth unit, fresh every frame;
//! missing depth in the stereo shadow beside depth jumps, along the jumps, on dark and on
//! saturated surfaces, in blobs; and an exposure and white balance per episode with pixel
//! noise per frame. Deterministic for a given seed and frame number: the seed is the
//! episode (camera start), the frame number picks the frame's draws.
//!
//! Parameters and where each comes from are documented on [`NoiseModel`] and in the scene
//! file's `[camera.noise]` block (see `scenes/tabletop.toml`).

mod colour;
mod depth;
mod field;
mod normal;
#[cfg(test)]
mod tests;

pub use colour::Exposure;

use colour::PixelNoise;
use depth::{Holes, Row, Stereo};
use field::BlobField;
use normal::normal_quantile;
use rand::rngs::SmallRng;
use rand::{RngCore, SeedableRng};

/// Noise parameters. [`NoiseModel::D435`] is the default; a scene's `[camera.noise]`
/// overrides single keys and sets `focal_px` to its camera's focal length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    /// Stereo baseline, metres (D435 datasheet: 50 mm).
    pub baseline_m: f32,
    /// Focal length of the image the depth is registered to, pixels: with the baseline it
    /// turns disparity into depth (z = f B / d).
    pub focal_px: f32,
    /// RMS error of a disparity, pixels (Intel's D400 tuning white paper: about 0.08 px
    /// on a well-textured surface with the projector on). Depth RMS is then
    /// z² · subpixel / (f B): with f = 615 px and B = 50 mm, 0.08 / 30.75 = 2.6 mm at
    /// 1 m, 0.42 mm at the 0.4 m a wrist camera sees the table from.
    pub subpixel_rms_px: f32,
    /// Smallest disparity step, pixels (Intel's subpixel linearity white paper: the D4
    /// computes disparity to 1/32 pixel). A depth step of z² / 32 / (f B): 0.16 mm at
    /// 0.4 m, 1 mm at 1 m; the depth unit (1 mm, the image's `depth_scale`) is coarser at
    /// table range.
    pub disparity_step_px: f32,
    /// Stereo shadow on: the band left of every near surface that the right imager does
    /// not see, as wide as the disparity jump (geometry, no parameter).
    pub stereo_shadow: bool,
    /// Depth difference to a 4-neighbour that makes a depth jump, metres.
    pub edge_jump_m: f32,
    /// Half-width of the band along a depth jump where matching may fail, pixels
    /// (measured in practice: block matching with a 7-9 px window straddles the jump).
    pub edge_band_px: f32,
    /// Share of that band missing, in blobs (measured in practice: D435 edges are ragged,
    /// about a third missing).
    pub edge_hole_share: f32,
    /// Luminance (0..1 of the clean colour) below which a surface counts as dark.
    pub dark_level: f32,
    /// Share of dark surfaces missing, in blobs (measured in practice: black plastic and
    /// cloth absorb the projector's IR pattern and read as holes).
    pub dark_hole_share: f32,
    /// Luminance above which a surface counts as shiny / saturated.
    pub bright_level: f32,
    /// Share of saturated surfaces missing, in blobs (measured in practice: specular
    /// highlights blind one imager).
    pub bright_hole_share: f32,
    /// Share of every other surface missing, in blobs (measured in practice: a few tenths
    /// of a percent of a textured scene).
    pub dropout: f32,
    /// Size of a hole blob, pixels (the correlation length of the hole field).
    pub blob_px: f32,
    /// Share of the hole field's variance redrawn every frame (0: holes stay put; 1: new
    /// holes every frame; measured in practice: holes mostly stay, their rims flicker).
    pub hole_flicker: f32,
    /// Standard deviation of additive pixel noise per frame, 8-bit levels.
    pub rgb_sigma: f32,
    /// Largest exposure change between episodes, stops (auto-exposure settling: assumed).
    pub exposure_ev: f32,
    /// Largest red and blue white-balance gain change between episodes (auto white
    /// balance settling: assumed).
    pub white_balance: f32,
}

impl NoiseModel {
    /// Values of a RealSense D435 at short range, registered to a 615 px colour camera.
    pub const D435: NoiseModel = NoiseModel {
        baseline_m: 0.050,
        focal_px: 615.0,
        subpixel_rms_px: 0.08,
        disparity_step_px: 1.0 / 32.0,
        stereo_shadow: true,
        edge_jump_m: 0.008,
        edge_band_px: 2.0,
        edge_hole_share: 0.3,
        dark_level: 0.06,
        dark_hole_share: 0.5,
        bright_level: 0.98,
        bright_hole_share: 0.3,
        dropout: 0.003,
        blob_px: 5.0,
        hole_flicker: 0.3,
        rgb_sigma: 2.0,
        exposure_ev: 0.3,
        white_balance: 0.05,
    };

    /// Depth standard deviation at `z` metres from the disparity error alone (before any
    /// quantisation), metres.
    pub fn depth_sigma_m(&self, z: f64) -> f64 {
        z * z * self.subpixel_rms_px as f64 / (self.focal_px as f64 * self.baseline_m as f64)
    }
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self::D435
    }
}

/// Applies a [`NoiseModel`] to rendered frames, reusing its scratch memory.
#[derive(Debug, Clone)]
pub struct SensorNoise {
    model: NoiseModel,
    seed: u64,
    exposure: Exposure,
    tables: [[u8; 256]; 3],
    pixel_noise: Option<PixelNoise>,
    /// The hole field: its grid is the episode's steady grid mixed with a fresh one each
    /// frame (one field to interpolate, not two: interpolation is linear).
    field: BlobField,
    /// The grid of the hole field's part that stays for the episode.
    steady: Vec<f32>,
    steady_size: (usize, usize),
    /// Per pixel: 1 in the band along a depth jump.
    edge: Vec<u8>,
    scratch: Vec<u8>,
}

impl SensorNoise {
    /// Noise with `model`, seeded by `seed` (an episode: its exposure and steady holes).
    pub fn new(model: NoiseModel, seed: u64) -> Self {
        let mut rng = SmallRng::seed_from_u64(seed ^ 0x0E05_E0E0_5E0E);
        let exposure = Exposure::draw(&mut rng, model.exposure_ev, model.white_balance);
        Self {
            model,
            seed,
            exposure,
            tables: exposure.tables(),
            pixel_noise: PixelNoise::new(model.rgb_sigma),
            field: BlobField::default(),
            steady: Vec::new(),
            steady_size: (0, 0),
            edge: Vec::new(),
            scratch: Vec::new(),
        }
    }

    /// The parameters.
    pub fn model(&self) -> &NoiseModel {
        &self.model
    }

    /// This episode's exposure and white balance.
    pub fn exposure(&self) -> Exposure {
        self.exposure
    }

    /// Corrupts one frame in place; `frame` picks the random stream, so frame `n` of a run is
    /// the same every run. `depth_scale` is metres per depth unit.
    pub fn apply(
        &mut self,
        frame: u64,
        width: usize,
        height: usize,
        depth_scale: f64,
        rgb: &mut [u8],
        depth: &mut [u16],
    ) {
        self.apply_with_laps(frame, width, height, depth_scale, rgb, depth, |_| {});
    }

    /// [`SensorNoise::apply`], calling `lap` with the name of each part as it finishes, so
    /// a bench can split the cost (`apply` passes a no-op, which compiles away).
    #[allow(clippy::too_many_arguments)]
    pub fn apply_with_laps(
        &mut self,
        frame: u64,
        width: usize,
        height: usize,
        depth_scale: f64,
        rgb: &mut [u8],
        depth: &mut [u16],
        mut lap: impl FnMut(&'static str),
    ) {
        let n = width * height;
        let (rgb, depth) = (&mut rgb[..n * 3], &mut depth[..n]);
        let frame_seed = self.seed ^ frame.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        self.mark_edge_band(width, depth_scale, depth);
        lap("edge band");
        self.mix_hole_field(frame_seed, width, height);
        lap("field draws");
        let mut rng = SmallRng::seed_from_u64(frame_seed);
        self.corrupt_depth(width, depth_scale as f32, rgb, depth, &mut rng);
        lap("depth: shadow, holes, noise");
        colour::expose(rgb, &self.tables, self.pixel_noise.as_ref(), &mut rng);
        lap("colour");
    }

    /// The band along depth jumps, from the clean depth.
    fn mark_edge_band(&mut self, width: usize, scale: f64, depth: &[u16]) {
        let m = self.model;
        let jump = (m.edge_jump_m as f64 / scale).min(u16::MAX as f64) as u16;
        let radius = (m.edge_band_px + 0.5) as usize;
        depth::mark_edge_band(
            width,
            depth,
            jump,
            radius,
            &mut self.edge,
            &mut self.scratch,
        );
    }

    /// This frame's hole field: the episode's steady grid (drawn on the first frame of a
    /// size) and a fresh one, mixed so that the fresh part holds `hole_flicker` of the
    /// variance.
    fn mix_hole_field(&mut self, frame_seed: u64, width: usize, height: usize) {
        let m = self.model;
        if self.steady_size != (width, height) {
            self.field
                .draw(self.seed ^ 0x0057_EAD1, width, height, m.blob_px);
            self.steady = self.field.grid().to_vec();
            self.steady_size = (width, height);
        }
        let flicker = m.hole_flicker.clamp(0.0, 1.0);
        let (a, b) = ((1.0 - flicker).sqrt(), flicker.sqrt());
        let mut rng = SmallRng::seed_from_u64(frame_seed ^ 0xF11C);
        for (g, &s) in self.field.grid_mut().iter_mut().zip(&self.steady) {
            *g = a * s + b * normal::gaussian(&mut rng);
        }
    }

    /// Row by row: the stereo shadow, holes where the hole field falls below the quantile
    /// of the pixel's hole share, and disparity noise with quantisation everywhere else.
    /// The shadow and the edge band come from the clean depth (the row is only written
    /// after its shadow is marked; the band was marked before).
    fn corrupt_depth(
        &mut self,
        width: usize,
        scale: f32,
        rgb: &[u8],
        depth: &mut [u16],
        rng: &mut SmallRng,
    ) {
        let m = self.model;
        let threshold = |share: f32| normal_quantile(share as f64) as f32;
        let holes = Holes {
            any: threshold(m.dropout),
            edge: threshold(m.edge_hole_share),
            dark: threshold(m.dark_hole_share),
            bright: threshold(m.bright_hole_share),
            // Luminance in 8-bit levels times 1000 (integer weights 299, 587, 114), so the
            // levels are whole: luma < x iff luma < ceil(x), luma > x iff luma > floor(x).
            dark_luma: (m.dark_level * 255_000.0).ceil() as u32,
            bright_luma: (m.bright_level * 255_000.0).floor() as u32,
        };
        let stereo = Stereo::new(
            m.focal_px * m.baseline_m,
            m.subpixel_rms_px,
            m.disparity_step_px,
            scale,
        );
        let (mut field, mut disparity) = (vec![0.0f32; width], vec![0.0f32; width]);
        let (mut draws, mut shadow) = (vec![0u32; width], vec![0u8; width]);
        let rows = depth
            .chunks_exact_mut(width)
            .zip(self.edge.chunks_exact(width))
            .zip(rgb.chunks_exact(3 * width));
        for (y, ((row, edge), rgb)) in rows.enumerate() {
            stereo.disparities(row, &mut disparity);
            if m.stereo_shadow {
                stereo.mark_shadow(row, &disparity, &mut shadow);
            }
            self.field.row(y, &mut field);
            // 32 random bits per pixel, holes included: the pixel loop then has no branch and no
            // dependency between pixels.
            for pair in draws.chunks_mut(2) {
                let r = rng.next_u64();
                pair[0] = r as u32;
                if let Some(second) = pair.get_mut(1) {
                    *second = (r >> 32) as u32;
                }
            }
            let inputs = Row {
                edge,
                shadow: &shadow,
                rgb,
                field: &field,
                disparity: &disparity,
                draws: &draws,
            };
            depth::corrupt_row(&stereo, &holes, &inputs, row);
        }
    }
}
