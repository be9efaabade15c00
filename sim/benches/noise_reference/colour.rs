//! The colour half of the sensor: an episode's exposure and white balance, and per-frame
//! pixel noise; and the cheap near-Gaussian samplers both halves draw from.

use rand::rngs::SmallRng;
use rand::{Rng, RngCore};

/// The exposure and white balance of one episode (one noise seed): auto-exposure and
/// auto-white-balance settle differently each time a camera starts, so the demo's images
/// and the live scene's differ in brightness and tint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Exposure {
    /// Exposure change, stops (EV): linear light is scaled by `2^ev`.
    pub ev: f32,
    /// Gains of the red, green and blue channels in linear light (green is the reference:
    /// white balance moves red and blue against it).
    pub white_balance: [f32; 3],
}

impl Exposure {
    /// The neutral setting: no change.
    #[allow(dead_code)]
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

/// Applies the episode's exposure tables and additive pixel noise of `sigma` 8-bit levels.
pub(super) fn expose(
    rgb: &mut [u8],
    tables: &[[u8; 256]; 3],
    sigma: f32,
    rng: &mut SmallRng,
    lap: &mut impl FnMut(&'static str),
) {
    for px in rgb.chunks_exact_mut(3) {
        for (c, table) in px.iter_mut().zip(tables) {
            *c = table[*c as usize];
        }
    }
    lap("colour: exposure tables");
    if sigma <= 0.0 {
        lap("colour: pixel noise");
        return;
    }
    let noisy = |c: &mut u8, g: f32| {
        *c = (*c as f32 + g * sigma + 0.5).clamp(0.0, 255.0) as u8;
    };
    let mut pairs = rgb.chunks_exact_mut(2);
    for pair in &mut pairs {
        let (g0, g1) = gaussian_pair(rng);
        noisy(&mut pair[0], g0);
        noisy(&mut pair[1], g1);
    }
    if let [c] = pairs.into_remainder() {
        noisy(c, gaussian(rng));
    }
    lap("colour: pixel noise");
}

/// A unit-variance, near-Gaussian sample from one 64-bit draw: the Irwin-Hall sum of four
/// 16-bit uniforms. Several times cheaper than an exact normal, and a sensor-noise model
/// does not need tails beyond 3.5 sigma.
#[inline]
pub(super) fn gaussian(rng: &mut SmallRng) -> f32 {
    let r = rng.next_u64();
    let sum = (r & 0xFFFF) + ((r >> 16) & 0xFFFF) + ((r >> 32) & 0xFFFF) + (r >> 48);
    // Mean 2 * 65535, variance 4/12 in units of 65536^2.
    (sum as f32 / 65536.0 - 2.0) * 3.0f32.sqrt()
}

/// Two coarser near-Gaussian samples from one draw (four bytes summed for each): plenty for
/// 8-bit colour noise, and the colour pass is three quarters of the pixel noise work.
#[inline]
pub(super) fn gaussian_pair(rng: &mut SmallRng) -> (f32, f32) {
    let r = rng.next_u64();
    let bytes = |r: u64| (r & 0xFF) + ((r >> 8) & 0xFF) + ((r >> 16) & 0xFF) + ((r >> 24) & 0xFF);
    // Mean 4 * 127.5, standard deviation sqrt(4 * (256^2 - 1) / 12).
    const SD: f32 = 147.801_22;
    let z = |s: u64| (s as f32 - 510.0) / SD;
    (z(bytes(r)), z(bytes(r >> 32)))
}
