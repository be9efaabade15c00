//! Textures: premultiplied RGBA images with bilinear sampling, and the seeded procedural wood
//! grain that covers the table.

use glam::Vec4;
use std::path::Path;

/// A premultiplied-alpha RGBA8 image. Premultiplied so that bilinear filtering across a
/// footprint edge never bleeds the colour of transparent texels into the object.
#[derive(Debug, Clone)]
pub struct Texture {
    width: usize,
    height: usize,
    texels: Vec<[u8; 4]>,
}

/// Why an image could not become a texture.
#[derive(Debug, thiserror::Error)]
pub enum TextureError {
    /// The file is missing or not a readable image.
    #[error("cannot read image `{path}`: {reason}")]
    Read {
        /// The image file.
        path: std::path::PathBuf,
        /// The decoder's reason.
        reason: String,
    },
    /// The image has no pixels.
    #[error("image `{path}` is empty ({width}x{height})")]
    Empty {
        /// The image file.
        path: std::path::PathBuf,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
}

impl Texture {
    /// Loads any image the `image` crate reads (PNG here), converting to premultiplied RGBA.
    pub fn load(path: &Path) -> Result<Self, TextureError> {
        let img = image::open(path)
            .map_err(|e| TextureError::Read {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?
            .into_rgba8();
        let (width, height) = img.dimensions();
        if width == 0 || height == 0 {
            return Err(TextureError::Empty {
                path: path.to_path_buf(),
                width,
                height,
            });
        }
        let texels = img.pixels().map(|p| premultiply(p.0)).collect();
        Ok(Self {
            width: width as usize,
            height: height as usize,
            texels,
        })
    }

    /// A texture from premultiplied texels, row-major.
    ///
    /// # Panics
    /// If `texels.len() != width * height` (a programming error, not input).
    pub fn from_texels(width: usize, height: usize, texels: Vec<[u8; 4]>) -> Self {
        assert_eq!(texels.len(), width * height, "texel count");
        Self {
            width,
            height,
            texels,
        }
    }

    /// Width in texels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in texels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Straight (not premultiplied) alpha of texel `(x, y)` in `[0, 1]`.
    pub fn alpha_at(&self, x: usize, y: usize) -> f32 {
        self.texels[y * self.width + x][3] as f32 / 255.0
    }

    /// Bilinear sample at texel coordinates (texel centres at `i + 0.5`); outside the image
    /// everything is transparent. Returns premultiplied RGBA in `[0, 1]`.
    #[inline]
    pub fn sample_clamped(&self, x: f32, y: f32) -> Vec4 {
        let (x0, y0, tx, ty) = split(x, y);
        let fetch = |ix: i32, iy: i32| -> Vec4 {
            if ix < 0 || iy < 0 || ix as usize >= self.width || iy as usize >= self.height {
                Vec4::ZERO
            } else {
                texel(&self.texels[iy as usize * self.width + ix as usize])
            }
        };
        blend(
            fetch(x0, y0),
            fetch(x0 + 1, y0),
            fetch(x0, y0 + 1),
            fetch(x0 + 1, y0 + 1),
            tx,
            ty,
        )
    }

    /// Bilinear sample with the image repeating in both directions.
    #[inline]
    pub fn sample_wrapped(&self, x: f32, y: f32) -> Vec4 {
        let (w, h) = (self.width as f32, self.height as f32);
        // Wrap in floating point first: cheaper than two integer remainders per sample.
        let x = x - (x / w).floor() * w;
        let y = y - (y / h).floor() * h;
        let (x0, y0, tx, ty) = split(x, y);
        let wrap = |i: i32, n: usize| -> usize {
            if i < 0 {
                n - 1
            } else if i as usize >= n {
                i as usize - n
            } else {
                i as usize
            }
        };
        let xa = wrap(x0, self.width);
        let ya = wrap(y0, self.height);
        let xb = wrap(xa as i32 + 1, self.width);
        let yb = wrap(ya as i32 + 1, self.height);
        let row_a = ya * self.width;
        let row_b = yb * self.width;
        let t = &self.texels;
        blend(
            texel(&t[row_a + xa]),
            texel(&t[row_a + xb]),
            texel(&t[row_b + xa]),
            texel(&t[row_b + xb]),
            tx,
            ty,
        )
    }
}

#[inline]
fn split(x: f32, y: f32) -> (i32, i32, f32, f32) {
    let fx = x - 0.5;
    let fy = y - 0.5;
    let x0 = fx.floor();
    let y0 = fy.floor();
    (x0 as i32, y0 as i32, fx - x0, fy - y0)
}

#[inline]
fn texel(t: &[u8; 4]) -> Vec4 {
    Vec4::new(t[0] as f32, t[1] as f32, t[2] as f32, t[3] as f32) * (1.0 / 255.0)
}

#[inline]
fn blend(a: Vec4, b: Vec4, c: Vec4, d: Vec4, tx: f32, ty: f32) -> Vec4 {
    let top = a.lerp(b, tx);
    let bottom = c.lerp(d, tx);
    top.lerp(bottom, ty)
}

fn premultiply([r, g, b, a]: [u8; 4]) -> [u8; 4] {
    let m = |c: u8| ((c as u32 * a as u32 + 127) / 255) as u8;
    [m(r), m(g), m(b), a]
}

/// Seeded, tileable wood grain: `width x height` texels that repeat seamlessly, so a texture
/// offset (a different placement per benchmark trial) never shows a seam.
pub fn wood(width: usize, height: usize, base_rgb: [f32; 3], seed: u64) -> Texture {
    let seed = (seed ^ (seed >> 32)) as u32;
    // Lattice periods divide the texture size so every noise layer tiles.
    // Cells are longer along x than y: grain and fibres run along x.
    let warp = PeriodicNoise::new(width, height, (384.0, 96.0), seed);
    let knots = PeriodicNoise::new(width, height, (40.0, 40.0), seed.wrapping_add(1));
    let fibre = PeriodicNoise::new(width, height, (27.0, 4.0), seed.wrapping_add(2));
    let blotch = PeriodicNoise::new(width, height, (200.0, 200.0), seed.wrapping_add(3));
    let pores = PeriodicNoise::new(width, height, (6.0, 1.5), seed.wrapping_add(4));
    let rings = (height as f32 / 28.0).round().max(1.0);
    let base = glam::Vec3::from(base_rgb);
    let dark = base * 0.55;
    let mut texels = Vec::with_capacity(width * height);
    for y in 0..height {
        for x in 0..width {
            let (fx, fy) = (x as f32, y as f32);
            // Grain runs along x: rings are bands in y, bent by low-frequency warp and knots.
            let bend = 3.0 * warp.fbm(fx, fy, 2) + 1.5 * knots.fbm(fx, fy, 2);
            let phase = (fy / height as f32 + bend * 0.02) * rings;
            let band = 0.5 + 0.5 * (std::f32::consts::TAU * phase).sin();
            let ring = band * band * band;
            // Fibres: fine noise stretched along the grain.
            let streak = fibre.fbm(fx, fy, 2);
            let shade = 0.85 + 0.3 * blotch.fbm(fx, fy, 2);
            // Pores: short dark dashes along the grain, the detail a close camera sees.
            let pore = ((pores.fbm(fx, fy, 1) - 0.62) * 4.0).max(0.0);
            let t = (0.5 * ring + 0.5 * streak + 0.6 * pore).clamp(0.0, 1.0);
            let c = (base.lerp(dark, t) * shade).clamp(glam::Vec3::ZERO, glam::Vec3::ONE);
            let q = |v: f32| (v * 255.0 + 0.5) as u8;
            texels.push([q(c.x), q(c.y), q(c.z), 255]);
        }
    }
    Texture::from_texels(width, height, texels)
}

/// Value noise on a lattice that wraps at the texture size.
struct PeriodicNoise {
    cell: (f32, f32),
    periods: (u32, u32),
    seed: u32,
}

impl PeriodicNoise {
    fn new(width: usize, height: usize, cell: (f32, f32), seed: u32) -> Self {
        let px = ((width as f32 / cell.0).round() as u32).max(1);
        let py = ((height as f32 / cell.1).round() as u32).max(1);
        // Stretch the cell so an integer number of cells spans the texture exactly.
        Self {
            cell: (width as f32 / px as f32, height as f32 / py as f32),
            periods: (px, py),
            seed,
        }
    }

    /// Octaves of value noise in `[0, 1]`; each octave doubles the lattice, still periodic.
    fn fbm(&self, x: f32, y: f32, octaves: u32) -> f32 {
        let mut sum = 0.0;
        let mut amp = 0.5;
        let mut norm = 0.0;
        for o in 0..octaves {
            let scale = (1u32 << o) as f32;
            sum += amp * self.value(x * scale / self.cell.0, y * scale / self.cell.1, 1 << o);
            norm += amp;
            amp *= 0.5;
        }
        sum / norm
    }

    fn value(&self, x: f32, y: f32, mult: u32) -> f32 {
        let (px, py) = (self.periods.0 * mult, self.periods.1 * mult);
        let x0 = x.floor();
        let y0 = y.floor();
        let (tx, ty) = (smooth(x - x0), smooth(y - y0));
        let ix = (x0 as i64).rem_euclid(px as i64) as u32;
        let iy = (y0 as i64).rem_euclid(py as i64) as u32;
        let h = |i: u32, j: u32| lattice(i % px, j % py, self.seed);
        let top = h(ix, iy) + (h(ix + 1, iy) - h(ix, iy)) * tx;
        let bottom = h(ix, iy + 1) + (h(ix + 1, iy + 1) - h(ix, iy + 1)) * tx;
        top + (bottom - top) * ty
    }
}

fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// A hash of a lattice point to `[0, 1]` (PCG-style integer mixing).
fn lattice(i: u32, j: u32, seed: u32) -> f32 {
    let mut h =
        i.wrapping_mul(0x27d4_eb2d) ^ j.wrapping_mul(0x1656_67b1) ^ seed.wrapping_mul(0x9e37_79b9);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    h as f32 / u32::MAX as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wood_is_textured_seeded_and_tiles() {
        let a = wood(256, 192, [0.6, 0.42, 0.25], 1);
        let b = wood(256, 192, [0.6, 0.42, 0.25], 1);
        let c = wood(256, 192, [0.6, 0.42, 0.25], 2);
        assert_eq!(a.texels, b.texels, "same seed, same texture");
        assert_ne!(a.texels, c.texels, "seed changes the texture");
        let lum: Vec<f32> = a.texels.iter().map(|t| t[0] as f32).collect();
        let mean = lum.iter().sum::<f32>() / lum.len() as f32;
        let var = lum.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / lum.len() as f32;
        assert!(var.sqrt() > 8.0, "texture too flat: std {}", var.sqrt());
        // Seamless: the jump across the wrap is no larger than between neighbouring columns.
        let col_diff = |x0: usize, x1: usize| -> f32 {
            (0..192)
                .map(|y| {
                    (a.texels[y * 256 + x0][0] as f32 - a.texels[y * 256 + x1][0] as f32).abs()
                })
                .sum::<f32>()
                / 192.0
        };
        assert!(col_diff(255, 0) < 3.0 * col_diff(100, 101) + 2.0);
    }

    #[test]
    fn bilinear_is_continuous_and_premultiplied() {
        let t = Texture::from_texels(2, 1, vec![[255, 0, 0, 255], [0, 0, 0, 0]]);
        let mid = t.sample_clamped(1.0, 0.5);
        assert!((mid.x - 0.5).abs() < 1e-6 && (mid.w - 0.5).abs() < 1e-6);
        assert_eq!(t.sample_clamped(-3.0, 0.5), Vec4::ZERO);
        let wrapped = t.sample_wrapped(2.0, 0.5);
        assert!((wrapped.x - 0.5).abs() < 1e-6);
    }
}
