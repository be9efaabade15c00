//! The colour half of the sensor: an episode's exposure and white balance, and per-frame
//! pixel noise.

use super::normal::normal_quantile;
use rand::rngs::SmallRng;
use rand::{Rng, RngCore};

/// The exposure and white balance of one episode (one noise seed): auto-exposure and
/// auto-white-balance settle differently each time a camera starts, so the demo's images
/// and the live scene's differ in brightness and tint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exposure {
    /// Exposure change, stops (EV): linear light is scaled by `2^ev`.
    pub ev: f32,
    /// Gains of the red, green and blue channels in linear light (green is the reference:
    /// white balance moves red and blue against it).
    pub white_balance: [f32; 3],
}

impl Exposure {
    /// The neutral setting: no change.
    pub const NEUTRAL: Exposure = Exposure {
        ev: 0.0,
        white_balance: [1.0; 3],
    };

    /// Draws an episode's setting: `ev` uniform in ±`max_ev`, red and blue gains uniform in
    /// 1 ± `max_wb`.
    pub(super) fn draw(rng: &mut SmallRng, max_ev: f32, max_wb: f32) -> Self {
        let mut uniform = |half: f32| (rng.random::<f32>() * 2.0 - 1.0) * half;
        let ev = uniform(max_ev);
        let (r, b) = (1.0 + uniform(max_wb), 1.0 + uniform(max_wb));
        Self {
            ev,
            white_balance: [r, 1.0, b],
        }
    }

    /// Per-channel lookup tables from an 8-bit sRGB value to the exposed one: decode to
    /// linear light, scale, re-encode (a table, as a power per pixel would cost more than
    /// the rest of the noise).
    pub(super) fn tables(&self) -> [[u8; 256]; 3] {
        let gain = self.ev.exp2();
        let mut out = [[0u8; 256]; 3];
        for (table, wb) in out.iter_mut().zip(self.white_balance) {
            for (v, o) in table.iter_mut().enumerate() {
                let linear = srgb_to_linear(v as f32 / 255.0) * gain * wb;
                *o = (linear_to_srgb(linear.min(1.0)) * 255.0 + 0.5) as u8;
            }
        }
        out
    }
}

fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// Bits of a random draw that pick one pixel noise value: six values (two pixels) a draw.
const NOISE_BITS: u32 = 10;

/// Additive pixel noise of `sigma` 8-bit levels as the image holds it, rounded to whole
/// levels: `floor(sigma * g + 0.5)` for a standard normal `g`. The rounded value depends
/// on `g` alone (the level it is added to is whole), so it is drawn directly from a table
/// of its quantiles: 1024 equally likely values, `g` at the midpoints of 1024 equal
/// probability slices (to 3.3 sigma). Ten random bits per value, no arithmetic.
#[derive(Debug, Clone)]
pub(super) struct PixelNoise {
    offsets: Box<[i16; 1 << NOISE_BITS]>,
}

impl PixelNoise {
    /// The table for `sigma` levels; `None` for no noise.
    pub(super) fn new(sigma: f32) -> Option<Self> {
        if sigma <= 0.0 {
            return None;
        }
        let slices = (1usize << NOISE_BITS) as f64;
        let mut offsets = Box::new([0i16; 1 << NOISE_BITS]);
        for (j, o) in offsets.iter_mut().enumerate() {
            let g = normal_quantile((j as f64 + 0.5) / slices);
            *o = (sigma as f64 * g + 0.5).floor().clamp(-255.0, 255.0) as i16;
        }
        Some(Self { offsets })
    }

    /// The value `bits` (its low [`NOISE_BITS`]) picks.
    #[inline]
    fn pick(&self, bits: u64) -> i16 {
        self.offsets[(bits & ((1 << NOISE_BITS) - 1)) as usize]
    }
}

/// Applies the episode's exposure tables and the pixel noise (one pass over the image).
pub(super) fn expose(
    rgb: &mut [u8],
    tables: &[[u8; 256]; 3],
    noise: Option<&PixelNoise>,
    rng: &mut SmallRng,
) {
    let Some(noise) = noise else {
        for px in rgb.chunks_exact_mut(3) {
            for (c, table) in px.iter_mut().zip(tables) {
                *c = table[*c as usize];
            }
        }
        return;
    };
    let noisy = |c: &mut u8, table: &[u8; 256], bits: u64| {
        *c = (table[*c as usize] as i16 + noise.pick(bits)).clamp(0, 255) as u8;
    };
    let [r, g, b] = tables;
    let mut pairs = rgb.chunks_exact_mut(6);
    for px in &mut pairs {
        let draw = rng.next_u64();
        noisy(&mut px[0], r, draw);
        noisy(&mut px[1], g, draw >> NOISE_BITS);
        noisy(&mut px[2], b, draw >> (2 * NOISE_BITS));
        noisy(&mut px[3], r, draw >> (3 * NOISE_BITS));
        noisy(&mut px[4], g, draw >> (4 * NOISE_BITS));
        noisy(&mut px[5], b, draw >> (5 * NOISE_BITS));
    }
    // An odd pixel count leaves one pixel.
    let rest = pairs.into_remainder();
    if !rest.is_empty() {
        let draw = rng.next_u64();
        for (k, (c, table)) in rest.iter_mut().zip(tables).enumerate() {
            noisy(c, table, draw >> (k as u32 * NOISE_BITS));
        }
    }
}
