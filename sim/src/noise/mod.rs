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
#[cfg(test)]
mod tests;

pub use colour::Exposure;

use depth::Stereo;
use field::{BlobField, normal_quantile};
use rand::SeedableRng;
use rand::rngs::SmallRng;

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
    /// The hole field's part that stays for the episode.
    steady: BlobField,
    /// Its part redrawn each frame.
    flicker: BlobField,
    steady_size: (usize, usize),
    shadow: Vec<bool>,
    edge: Vec<bool>,
    scratch: Vec<u16>,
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
            steady: BlobField::default(),
            flicker: BlobField::default(),
            steady_size: (0, 0),
            shadow: Vec::new(),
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
        self.mark_unmeasurable(width, height, depth_scale, depth);
        lap("shadow + edge band");
        let m = self.model;
        if self.steady_size != (width, height) {
            self.steady
                .draw(self.seed ^ 0x0057_EAD1, width, height, m.blob_px);
            self.steady_size = (width, height);
        }
        self.flicker
            .draw(frame_seed ^ 0xF11C, width, height, m.blob_px);
        lap("field draws");
        let mut rng = SmallRng::seed_from_u64(frame_seed);
        self.corrupt_depth(width, depth_scale as f32, rgb, depth, &mut rng);
        lap("depth + field rows");
        colour::expose(rgb, &self.tables, m.rgb_sigma, &mut rng);
        lap("colour");
    }

    /// The stereo shadow and the band along depth jumps, from the clean depth.
    fn mark_unmeasurable(&mut self, width: usize, height: usize, scale: f64, depth: &[u16]) {
        let m = self.model;
        let n = width * height;
        for mask in [&mut self.shadow, &mut self.edge] {
            mask.clear();
            mask.resize(n, false);
        }
        if m.stereo_shadow {
            let fb = m.focal_px * m.baseline_m;
            depth::mark_shadow(width, depth, scale as f32, fb, &mut self.shadow);
        }
        let jump = (m.edge_jump_m as f64 / scale).min(u16::MAX as f64) as u16;
        let radius = (m.edge_band_px + 0.5) as usize;
        depth::mark_edge_band(
            width,
            height,
            depth,
            jump,
            radius,
            &mut self.edge,
            &mut self.scratch,
        );
    }

    /// Holes where the hole field falls below the quantile of the pixel's hole share, and
    /// disparity noise with quantisation everywhere else; row by row.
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
        let (t_any, t_edge) = (threshold(m.dropout), threshold(m.edge_hole_share));
        let (t_dark, t_bright) = (threshold(m.dark_hole_share), threshold(m.bright_hole_share));
        // Luminance in 8-bit levels times 1000 (integer weights 299, 587, 114).
        let (dark, bright) = (m.dark_level * 255_000.0, m.bright_level * 255_000.0);
        let flicker = m.hole_flicker.clamp(0.0, 1.0);
        let (a, b) = ((1.0 - flicker).sqrt(), flicker.sqrt());
        let stereo = Stereo {
            fb: m.focal_px * m.baseline_m,
            sigma_px: m.subpixel_rms_px,
            step_px: m.disparity_step_px,
        };
        let inv_scale = 1.0 / scale;
        let (mut steady, mut flick) = (vec![0.0f32; width], vec![0.0f32; width]);
        for (y, row) in depth.chunks_exact_mut(width).enumerate() {
            self.steady.row(y, &mut steady);
            self.flicker.row(y, &mut flick);
            let base = y * width;
            for (x, d) in row.iter_mut().enumerate() {
                if *d == 0 {
                    continue;
                }
                let i = base + x;
                if self.shadow[i] {
                    *d = 0;
                    continue;
                }
                let px = &rgb[i * 3..i * 3 + 3];
                let luma = (299 * px[0] as u32 + 587 * px[1] as u32 + 114 * px[2] as u32) as f32;
                let mut t = t_any;
                if self.edge[i] {
                    t = t.max(t_edge);
                }
                if luma < dark {
                    t = t.max(t_dark);
                } else if luma > bright {
                    t = t.max(t_bright);
                }
                if a * steady[x] + b * flick[x] < t {
                    *d = 0;
                    continue;
                }
                let g = colour::gaussian(rng);
                *d = match stereo.measure(*d as f32 * scale, g) {
                    Some(z) => (z * inv_scale + 0.5).clamp(1.0, u16::MAX as f32) as u16,
                    None => 0,
                };
            }
        }
    }
}
