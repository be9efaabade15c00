//! Seeded sensor noise in the style of a D435: depth noise growing with z², holes at depth
//! edges and random dropout, and RGB noise. Deterministic for a given seed and frame number.

use rand::rngs::SmallRng;
use rand::{Rng, RngCore, SeedableRng};

/// Noise parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    /// Depth standard deviation per squared metre of depth (sigma = k * z²), metres / m².
    /// A D435 at 640x480 is about 2 mm at 1 m in practice, hence k = 0.002... 0.005.
    pub depth_sigma_per_m2: f32,
    /// Standard deviation of additive RGB noise, 8-bit levels.
    pub rgb_sigma: f32,
    /// Probability that any valid depth pixel reads 0.
    pub dropout: f32,
    /// Probability that a pixel next to a depth jump reads 0 (stereo occlusion).
    pub edge_dropout: f32,
    /// Depth difference to a 4-neighbour that counts as an edge, metres.
    pub edge_jump_m: f32,
}

impl NoiseModel {
    /// Values resembling a RealSense D435 at short range.
    pub const D435: NoiseModel = NoiseModel {
        depth_sigma_per_m2: 0.004,
        rgb_sigma: 2.0,
        dropout: 0.002,
        edge_dropout: 0.5,
        edge_jump_m: 0.008,
    };
}

/// Applies a [`NoiseModel`] to rendered frames, reusing its scratch memory.
#[derive(Debug, Clone)]
pub struct SensorNoise {
    model: NoiseModel,
    seed: u64,
    edge: Vec<bool>,
}

impl SensorNoise {
    /// Noise with `model`, seeded by `seed`.
    pub fn new(model: NoiseModel, seed: u64) -> Self {
        Self {
            model,
            seed,
            edge: Vec::new(),
        }
    }

    /// The parameters.
    pub fn model(&self) -> &NoiseModel {
        &self.model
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
        let n = width * height;
        let (rgb, depth) = (&mut rgb[..n * 3], &mut depth[..n]);
        let mut rng =
            SmallRng::seed_from_u64(self.seed ^ frame.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        self.mark_edges(width, height, depth_scale, depth);
        let m = self.model;
        let scale = depth_scale as f32;
        for (i, d) in depth.iter_mut().enumerate() {
            if *d == 0 {
                continue;
            }
            let p_drop = if self.edge[i] {
                m.edge_dropout
            } else {
                m.dropout
            };
            if p_drop > 0.0 && rng.random::<f32>() < p_drop {
                *d = 0;
                continue;
            }
            let z = *d as f32 * scale;
            let g = gaussian(&mut rng);
            let noisy = (z + g * m.depth_sigma_per_m2 * z * z) / scale;
            // +0.5 and truncate: `round` is a libm call on baseline x86-64.
            *d = (noisy + 0.5).clamp(1.0, u16::MAX as f32) as u16;
        }
        if m.rgb_sigma > 0.0 {
            let noisy = |c: &mut u8, g: f32| {
                *c = (*c as f32 + g * m.rgb_sigma + 0.5).clamp(0.0, 255.0) as u8;
            };
            let mut pairs = rgb.chunks_exact_mut(2);
            for pair in &mut pairs {
                let (g0, g1) = gaussian_pair(&mut rng);
                noisy(&mut pair[0], g0);
                noisy(&mut pair[1], g1);
            }
            if let [c] = pairs.into_remainder() {
                noisy(c, gaussian(&mut rng));
            }
        }
    }

    /// Marks pixels whose depth jumps against a 4-neighbour (or that border a hole), from
    /// the clean depth, before any pixel is changed.
    fn mark_edges(&mut self, width: usize, height: usize, depth_scale: f64, depth: &[u16]) {
        self.edge.clear();
        self.edge.resize(width * height, false);
        let jump = (self.model.edge_jump_m as f64 / depth_scale) as i32;
        let differs = |a: u16, b: u16| (a == 0) != (b == 0) || (a as i32 - b as i32).abs() > jump;
        for y in 0..height {
            for x in 0..width {
                let i = y * width + x;
                let d = depth[i];
                let right = x + 1 < width && differs(d, depth[i + 1]);
                let down = y + 1 < height && differs(d, depth[i + width]);
                if right {
                    self.edge[i] = true;
                    self.edge[i + 1] = true;
                }
                if down {
                    self.edge[i] = true;
                    self.edge[i + width] = true;
                }
            }
        }
    }
}

/// A unit-variance, near-Gaussian sample from one 64-bit draw: the Irwin-Hall sum of four
/// 16-bit uniforms. Several times cheaper than an exact normal, and a sensor-noise model
/// does not need tails beyond 3.5 sigma.
#[inline]
fn gaussian(rng: &mut SmallRng) -> f32 {
    let r = rng.next_u64();
    let sum = (r & 0xFFFF) + ((r >> 16) & 0xFFFF) + ((r >> 32) & 0xFFFF) + (r >> 48);
    // Mean 2 * 65535, variance 4/12 in units of 65536^2.
    (sum as f32 / 65536.0 - 2.0) * 3.0f32.sqrt()
}

/// Two coarser near-Gaussian samples from one draw (four bytes summed for each): plenty for
/// 8-bit colour noise, and the colour pass is three quarters of the noise work.
#[inline]
fn gaussian_pair(rng: &mut SmallRng) -> (f32, f32) {
    let r = rng.next_u64();
    let bytes = |r: u64| (r & 0xFF) + ((r >> 8) & 0xFF) + ((r >> 16) & 0xFF) + ((r >> 24) & 0xFF);
    // Mean 4 * 127.5, standard deviation sqrt(4 * (256^2 - 1) / 12).
    const SD: f32 = 147.801_22;
    let z = |s: u64| (s as f32 - 510.0) / SD;
    (z(bytes(r)), z(bytes(r >> 32)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_and_drops_edges() {
        let (w, h) = (32, 8);
        let mut depth: Vec<u16> = (0..w * h)
            .map(|i| if i % w < 16 { 400 } else { 370 })
            .collect();
        let mut rgb = vec![128u8; w * h * 3];
        let (mut d2, mut r2) = (depth.clone(), rgb.clone());
        let mut noise = SensorNoise::new(NoiseModel::D435, 7);
        noise.apply(3, w, h, 0.001, &mut rgb, &mut depth);
        SensorNoise::new(NoiseModel::D435, 7).apply(3, w, h, 0.001, &mut r2, &mut d2);
        assert_eq!(depth, d2);
        assert_eq!(rgb, r2);
        let edge_holes = (0..h)
            .filter(|y| depth[y * w + 15] == 0 || depth[y * w + 16] == 0)
            .count();
        assert!(edge_holes > 0, "some edge pixels should be holes");
        let far_from_edge = (0..h).map(|y| depth[y * w + 4]).collect::<Vec<_>>();
        assert!(
            far_from_edge
                .iter()
                .all(|&d| d == 0 || (395..=405).contains(&d))
        );
        assert!(rgb.iter().any(|&c| c != 128));
    }

    #[test]
    fn gaussian_has_unit_variance() {
        let mut rng = SmallRng::seed_from_u64(1);
        let xs: Vec<f32> = (0..100_000).map(|_| gaussian(&mut rng)).collect();
        let mean = xs.iter().sum::<f32>() / xs.len() as f32;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / xs.len() as f32;
        assert!(mean.abs() < 0.02, "mean {mean}");
        assert!((var - 1.0).abs() < 0.03, "variance {var}");
        let pairs: Vec<(f32, f32)> = (0..50_000).map(|_| gaussian_pair(&mut rng)).collect();
        let ys: Vec<f32> = pairs.iter().flat_map(|&(a, b)| [a, b]).collect();
        let mean = ys.iter().sum::<f32>() / ys.len() as f32;
        let var = ys.iter().map(|y| (y - mean).powi(2)).sum::<f32>() / ys.len() as f32;
        let cov = pairs.iter().map(|&(a, b)| a * b).sum::<f32>() / pairs.len() as f32;
        assert!(
            mean.abs() < 0.02 && (var - 1.0).abs() < 0.03,
            "pair mean {mean} var {var}"
        );
        assert!(
            cov.abs() < 0.02,
            "pair samples must be independent: cov {cov}"
        );
    }
}
