//! The sensor noise as it was before it was made cheaper (commit f621e37's
//! `sim/src/noise`), kept so the noise bench can time the old and the new side by side in
//! one run; `lap` is called after each part so the bench can split the cost.

mod colour;
mod depth;
mod field;

use colour::Exposure;
use depth::Stereo;
use field::{BlobField, normal_quantile};
use rand::SeedableRng;
use rand::rngs::SmallRng;
use sim::noise::NoiseModel;

/// Applies a [`NoiseModel`] to rendered frames, reusing its scratch memory.
#[derive(Debug, Clone)]
pub struct SensorNoise {
    model: NoiseModel,
    seed: u64,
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
            tables: exposure.tables(),
            steady: BlobField::default(),
            flicker: BlobField::default(),
            steady_size: (0, 0),
            shadow: Vec::new(),
            edge: Vec::new(),
            scratch: Vec::new(),
        }
    }

    /// Corrupts one frame in place; `frame` picks the random stream, so frame `n` of a run is
    /// the same every run. `depth_scale` is metres per depth unit.
    #[allow(clippy::too_many_arguments)]
    pub fn apply(
        &mut self,
        frame: u64,
        width: usize,
        height: usize,
        depth_scale: f64,
        rgb: &mut [u8],
        depth: &mut [u16],
        lap: &mut impl FnMut(&'static str),
    ) {
        let n = width * height;
        let (rgb, depth) = (&mut rgb[..n * 3], &mut depth[..n]);
        let frame_seed = self.seed ^ frame.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        self.mark_unmeasurable(width, height, depth_scale, depth, lap);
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
        colour::expose(rgb, &self.tables, m.rgb_sigma, &mut rng, lap);
    }

    /// The field rows alone (what `corrupt_depth` evaluates per row), for the bench's split.
    pub fn field_rows(&mut self, width: usize, height: usize) -> f32 {
        let (mut steady, mut flick) = (vec![0.0f32; width], vec![0.0f32; width]);
        let mut sum = 0.0;
        for y in 0..height {
            self.steady.row(y, &mut steady);
            self.flicker.row(y, &mut flick);
            sum += steady[y % width] + flick[(y * 7) % width];
        }
        sum
    }

    /// The stereo shadow and the band along depth jumps, from the clean depth.
    fn mark_unmeasurable(
        &mut self,
        width: usize,
        height: usize,
        scale: f64,
        depth: &[u16],
        lap: &mut impl FnMut(&'static str),
    ) {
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
        lap("shadow");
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
        lap("edge band");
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
