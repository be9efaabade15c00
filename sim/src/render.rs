//! The ray caster: RGB and depth of the scene from any camera pose.
//!
//! Every surface is a horizontal plane (the table at z = 0, each object's top face at its
//! height), so a ray needs one division per plane and no acceleration structure. Surfaces are
//! composited front to back with the images' own (bilinear, premultiplied) alpha, which gives
//! anti-aliased edges that move smoothly with sub-pixel camera motion; depth takes the nearest
//! surface whose alpha exceeds 0.5 (the footprint).

use crate::scene::{Scene, SceneObject};
use crate::texture::Texture;
use glam::{DMat3, Vec3, Vec4Swizzles};
use nalgebra::{Isometry3, Point3};
use shm_types::Intrinsics;

/// Colour seen where a ray hits nothing (beyond the table edge, or above the horizon).
pub const BACKGROUND_RGB: [f32; 3] = [0.16, 0.16, 0.18];

/// Why a render could not run.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// An output buffer is smaller than the scene's camera needs.
    #[error("{buffer} buffer holds {got} values, the {width}x{height} camera needs {need}")]
    BufferTooSmall {
        /// "rgb" or "depth".
        buffer: &'static str,
        /// Its length.
        got: usize,
        /// Needed length.
        need: usize,
        /// Camera width.
        width: u32,
        /// Camera height.
        height: u32,
    },
    /// The camera pose has a NaN or infinity.
    #[error("camera pose is not finite: {0:?}")]
    BadPose(Isometry3<f64>),
    /// Supersampling factor outside 1..=4.
    #[error("supersample must be 1..=4, got {0}")]
    BadSupersample(u32),
}

/// Render settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Colour rays per pixel along each axis (1 = one ray, 2 = 2x2).
    pub supersample: u32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { supersample: 1 }
    }
}

/// Renders noiselessly with default options: `rgb` is RGB8 row-major (`width * height * 3`),
/// `depth` is millimetres (`width * height`, 0 = no reading).
pub fn render(
    scene: &Scene,
    world_from_camera: &Isometry3<f64>,
    rgb: &mut [u8],
    depth: &mut [u16],
) -> Result<(), RenderError> {
    render_with(
        scene,
        world_from_camera,
        &RenderOptions::default(),
        rgb,
        depth,
    )
}

/// Renders with explicit options; depth in millimetres.
pub fn render_with(
    scene: &Scene,
    world_from_camera: &Isometry3<f64>,
    options: &RenderOptions,
    rgb: &mut [u8],
    depth: &mut [u16],
) -> Result<(), RenderError> {
    let cam = &scene.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    check_len("rgb", rgb.len(), w * h * 3, cam.width, cam.height)?;
    check_len("depth", depth.len(), w * h, cam.width, cam.height)?;
    if !(1..=4).contains(&options.supersample) {
        return Err(RenderError::BadSupersample(options.supersample));
    }
    let m = world_from_camera.to_homogeneous();
    if m.iter().any(|v| !v.is_finite()) {
        return Err(RenderError::BadPose(*world_from_camera));
    }
    let rays = RayFrame::new(scene, world_from_camera);
    let surfaces = Surfaces::new(scene, world_from_camera);
    let [near, far] = cam.depth_range;
    let depth_mm = |t: f32| -> u16 {
        let t = t as f64;
        if t >= near && t <= far {
            // +0.5 and truncate (t > 0): `round` is a libm call on baseline x86-64.
            (t * 1000.0 + 0.5).min(u16::MAX as f64) as u16
        } else {
            0
        }
    };
    let ss = options.supersample;
    let sub: Vec<(f32, f32)> = (0..ss * ss)
        .map(|i| {
            let step = 1.0 / ss as f32;
            let off = |k: u32| (k as f32 + 0.5) * step - 0.5;
            (off(i % ss), off(i / ss))
        })
        .collect();
    let inv = 1.0 / sub.len() as f32;
    for (v, (rgb_row, depth_row)) in rgb[..w * h * 3]
        .chunks_exact_mut(w * 3)
        .zip(depth[..w * h].chunks_exact_mut(w))
        .enumerate()
    {
        let vf = v as f32;
        for (u, (px, d)) in rgb_row
            .chunks_exact_mut(3)
            .zip(depth_row.iter_mut())
            .enumerate()
        {
            let uf = u as f32;
            let (colour, t) = if ss == 1 {
                surfaces.shade(rays.origin, rays.dir(uf, vf), uf, vf)
            } else {
                let mut acc = Vec3::ZERO;
                for &(du, dv) in &sub {
                    let (su, sv) = (uf + du, vf + dv);
                    acc += surfaces.shade(rays.origin, rays.dir(su, sv), su, sv).0;
                }
                (
                    acc * inv,
                    surfaces.shade(rays.origin, rays.dir(uf, vf), uf, vf).1,
                )
            };
            let c = (colour * 255.0 + Vec3::splat(0.5)).clamp(Vec3::ZERO, Vec3::splat(255.0));
            px.copy_from_slice(&[c.x as u8, c.y as u8, c.z as u8]);
            *d = t.map_or(0, depth_mm);
        }
    }
    Ok(())
}

fn check_len(
    buffer: &'static str,
    got: usize,
    need: usize,
    width: u32,
    height: u32,
) -> Result<(), RenderError> {
    if got < need {
        Err(RenderError::BufferTooSmall {
            buffer,
            got,
            need,
            width,
            height,
        })
    } else {
        Ok(())
    }
}

/// Camera origin and the world direction of pixel rays, scaled so the camera-frame z of each
/// direction is 1: the ray parameter at a hit is then the depth itself.
struct RayFrame {
    origin: Vec3,
    /// World direction of pixel (0, 0), and its change per pixel along u and v.
    d00: Vec3,
    du: Vec3,
    dv: Vec3,
}

impl RayFrame {
    fn new(scene: &Scene, world_from_camera: &Isometry3<f64>) -> Self {
        let k = &scene.camera.intrinsics;
        let r = world_from_camera.rotation.to_rotation_matrix();
        let cols: [f64; 9] = r.matrix().as_slice().try_into().expect("a 3x3 matrix");
        let r = DMat3::from_cols_array(&cols).as_mat3();
        let t = world_from_camera.translation.vector;
        Self {
            origin: Vec3::new(t.x as f32, t.y as f32, t.z as f32),
            d00: r * Vec3::new((-k.cx / k.fx) as f32, (-k.cy / k.fy) as f32, 1.0),
            du: r * Vec3::new((1.0 / k.fx) as f32, 0.0, 0.0),
            dv: r * Vec3::new(0.0, (1.0 / k.fy) as f32, 0.0),
        }
    }

    #[inline]
    fn dir(&self, u: f32, v: f32) -> Vec3 {
        self.d00 + self.du * u + self.dv * v
    }
}

/// An object's top face prepared for ray casting: its plane height and the affine map from
/// world (x, y) to texel coordinates.
struct Face<'a> {
    z: f32,
    tex: &'a Texture,
    tx: Vec3,
    ty: Vec3,
    size: (f32, f32),
    /// Pixel box (u0, v0, u1, v1) the face can cover: rays outside it skip the face.
    screen: [f32; 4],
}

impl<'a> Face<'a> {
    fn new(o: &'a SceneObject, world_from_camera: &Isometry3<f64>, k: &Intrinsics) -> Self {
        let (s, c) = o.yaw.sin_cos();
        let (tw, th) = (o.texture.width() as f64, o.texture.height() as f64);
        // Local x = c*(X-x) + s*(Y-y), local y = -s*(X-x) + c*(Y-y); columns along +x,
        // rows along -y (see `SceneObject::texel_to_world`).
        let (ax, bx) = (c * tw / o.width, s * tw / o.width);
        let (ay, by) = (s * th / o.length, -c * th / o.length);
        let cx = -(ax * o.x + bx * o.y) + 0.5 * tw;
        let cy = -(ay * o.x + by * o.y) + 0.5 * th;
        Self {
            z: o.height as f32,
            tex: &o.texture,
            tx: Vec3::new(ax as f32, bx as f32, cx as f32),
            ty: Vec3::new(ay as f32, by as f32, cy as f32),
            size: (tw as f32, th as f32),
            screen: screen_box(o, world_from_camera, k),
        }
    }
}

/// Pixel bounding box of an object's image rectangle (one texel of margin, and two pixels
/// for bilinear taps and sub-samples); the whole plane when a corner is behind the camera.
fn screen_box(o: &SceneObject, world_from_camera: &Isometry3<f64>, k: &Intrinsics) -> [f32; 4] {
    let everywhere = [
        f32::NEG_INFINITY,
        f32::NEG_INFINITY,
        f32::INFINITY,
        f32::INFINITY,
    ];
    let (mx, my) = (
        1.0 / o.texture.width() as f64,
        1.0 / o.texture.height() as f64,
    );
    let (tw, th) = (o.texture.width() as f64, o.texture.height() as f64);
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for (fx, fy) in [
        (-mx, -my),
        (1.0 + mx, -my),
        (-mx, 1.0 + my),
        (1.0 + mx, 1.0 + my),
    ] {
        let [x, y] = o.texel_to_world(fx * tw, fy * th);
        let p = world_from_camera.inverse_transform_point(&Point3::new(x, y, o.height));
        let Some((u, v)) = k.project(&p).filter(|_| p.z > 1e-3) else {
            return everywhere;
        };
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    [b[0] - 2.0, b[1] - 2.0, b[2] + 2.0, b[3] + 2.0].map(|v| v as f32)
}

/// The table top prepared for ray casting.
struct TableTop<'a> {
    min: (f32, f32),
    max: (f32, f32),
    tex: Option<&'a Texture>,
    colour: Vec3,
    /// Texel coordinates = (X * scale + bias.0, -Y * scale + bias.1).
    scale: f32,
    bias: (f32, f32),
}

struct Surfaces<'a> {
    faces: Vec<Face<'a>>,
    table: TableTop<'a>,
}

impl<'a> Surfaces<'a> {
    fn new(scene: &'a Scene, world_from_camera: &Isometry3<f64>) -> Self {
        let camera_z = world_from_camera.translation.z as f32;
        let k = &scene.camera.intrinsics;
        let mut faces: Vec<Face> = scene
            .objects
            .iter()
            .map(|o| Face::new(o, world_from_camera, k))
            // A face at or above the camera is seen edge-on or from below (cards have no
            // underside): skip it.
            .filter(|f| f.z < camera_z)
            .collect();
        // Highest first: for a camera above every face that is nearest first along any ray.
        faces.sort_by(|a, b| b.z.total_cmp(&a.z));
        let t = &scene.table;
        let s = &t.surface;
        let scale = (1.0 / s.texel_size) as f32;
        let ox = t.centre[0] + s.offset[0];
        let oy = t.centre[1] + s.offset[1];
        let table = TableTop {
            min: (
                (t.centre[0] - t.size[0] / 2.0) as f32,
                (t.centre[1] - t.size[1] / 2.0) as f32,
            ),
            max: (
                (t.centre[0] + t.size[0] / 2.0) as f32,
                (t.centre[1] + t.size[1] / 2.0) as f32,
            ),
            tex: s.texture.as_deref(),
            colour: Vec3::from(s.colour),
            scale,
            bias: ((-ox as f32) * scale, (oy as f32) * scale),
        };
        Self { faces, table }
    }

    /// Colour and depth (ray parameter) along the ray through pixel position `(u, v)`.
    #[inline]
    fn shade(&self, o: Vec3, d: Vec3, u: f32, v: f32) -> (Vec3, Option<f32>) {
        if d.z > -1e-6 {
            return (Vec3::from(BACKGROUND_RGB), None);
        }
        let inv_dz = 1.0 / d.z;
        let mut colour = Vec3::ZERO;
        let mut transmit = 1.0f32;
        let mut depth = None;
        for f in &self.faces {
            if u < f.screen[0] || v < f.screen[1] || u > f.screen[2] || v > f.screen[3] {
                continue;
            }
            let t = (f.z - o.z) * inv_dz;
            let x = o.x + t * d.x;
            let y = o.y + t * d.y;
            let tx = f.tx.x * x + f.tx.y * y + f.tx.z;
            let ty = f.ty.x * x + f.ty.y * y + f.ty.z;
            if tx < -1.0 || ty < -1.0 || tx > f.size.0 + 1.0 || ty > f.size.1 + 1.0 {
                continue;
            }
            let s = f.tex.sample_clamped(tx, ty);
            if s.w <= 0.0 {
                continue;
            }
            colour += transmit * s.xyz();
            if depth.is_none() && s.w > 0.5 {
                depth = Some(t);
            }
            transmit *= 1.0 - s.w;
            if transmit < 1.0 / 512.0 {
                return (colour, depth);
            }
        }
        let tb = &self.table;
        let t = -o.z * inv_dz;
        let x = o.x + t * d.x;
        let y = o.y + t * d.y;
        let on_table = x >= tb.min.0 && x <= tb.max.0 && y >= tb.min.1 && y <= tb.max.1;
        if on_table && t > 0.0 {
            let c = match tb.tex {
                Some(tex) => tex
                    .sample_wrapped(x * tb.scale + tb.bias.0, -y * tb.scale + tb.bias.1)
                    .xyz(),
                None => tb.colour,
            };
            (colour + transmit * c, depth.or(Some(t)))
        } else {
            (colour + transmit * Vec3::from(BACKGROUND_RGB), depth)
        }
    }
}
