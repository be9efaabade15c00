//! The on-disk RGB-D format shared by the `dir` source, recordings and the demo store.
//!
//! A frame with stem `S` (e.g. `000001`) in a folder is three files:
//! `S.rgb.png` (RGB8), `S.depth.png` (16-bit grey, units of `depth_scale`, 0 = no reading) and
//! `S.json` (size, intrinsics, depth scale, optional poses). Each file is written to a
//! temporary name and renamed, metadata last, so a frame whose `.json` exists is complete.

use crate::{FRAME_MAX_HEIGHT, FRAME_MAX_WIDTH, Intrinsics, Pose, RgbdFrame};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Why RGB-D files could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum RgbdFileError {
    /// A file could not be read or written.
    #[error("{what} `{path}`: {reason}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Why it failed.
        reason: String,
    },
    /// The colour and depth images differ in size.
    #[error(
        "size mismatch: `{rgb}` is {rgb_size:?} but `{depth}` is {depth_size:?}; colour and \
         depth must be registered at the same resolution"
    )]
    SizeMismatch {
        /// Colour file.
        rgb: PathBuf,
        /// Its (width, height).
        rgb_size: (u32, u32),
        /// Depth file.
        depth: PathBuf,
        /// Its (width, height).
        depth_size: (u32, u32),
    },
    /// The metadata disagrees with the images or is out of range.
    #[error("metadata `{path}`: {problem}")]
    BadMetadata {
        /// The metadata file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// The folder has no frames.
    #[error("`{0}` holds no frames (expected NNNNNN.json + NNNNNN.rgb.png + NNNNNN.depth.png)")]
    Empty(PathBuf),
    /// An image does not fit a shared-memory frame.
    #[error(
        "image is {width}x{height}, a frame holds at most {FRAME_MAX_WIDTH}x{FRAME_MAX_HEIGHT}"
    )]
    TooLarge {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
}

/// One RGB-D image pair with its metadata, owned (for files; frames in shared memory are
/// [`RgbdFrame`]s).
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Pinhole intrinsics.
    pub intrinsics: Intrinsics,
    /// Metres per depth unit.
    pub depth_scale: f64,
    /// RGB8, row-major.
    pub rgb: Vec<u8>,
    /// Depth in `depth_scale` units, row-major, 0 = no reading.
    pub depth: Vec<u16>,
    /// World-from-camera at capture, if known.
    pub world_from_camera: Option<Isometry3<f64>>,
    /// World-from-end-effector at capture, if known.
    pub world_from_ee: Option<Isometry3<f64>>,
    /// Sequence number of the frame it came from (0 if none).
    pub seq: u64,
}

impl RgbdImage {
    /// Copies the used part of a frame.
    pub fn from_frame(frame: &RgbdFrame) -> Self {
        Self {
            width: frame.width,
            height: frame.height,
            intrinsics: frame.intrinsics,
            depth_scale: frame.depth_scale,
            rgb: frame.rgb().to_vec(),
            depth: frame.depth().to_vec(),
            world_from_camera: Some(frame.world_from_camera.to_isometry()),
            world_from_ee: Some(frame.world_from_ee.to_isometry()),
            seq: frame.trace.seq,
        }
    }

    /// Writes pixels and header into a frame (poses default to identity when unknown).
    pub fn copy_into(&self, frame: &mut RgbdFrame) -> Result<(), RgbdFileError> {
        let n = self.width as usize * self.height as usize;
        if self.width as usize > FRAME_MAX_WIDTH || self.height as usize > FRAME_MAX_HEIGHT {
            return Err(RgbdFileError::TooLarge {
                width: self.width,
                height: self.height,
            });
        }
        frame.width = self.width;
        frame.height = self.height;
        frame.intrinsics = self.intrinsics;
        frame.depth_scale = self.depth_scale;
        frame.world_from_camera = self.world_from_camera.map(Pose::from).unwrap_or_default();
        frame.world_from_ee = self.world_from_ee.map(Pose::from).unwrap_or_default();
        frame.rgb[..n * 3].copy_from_slice(&self.rgb[..n * 3]);
        frame.depth[..n].copy_from_slice(&self.depth[..n]);
        Ok(())
    }
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Metadata {
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    depth_scale: f64,
    #[serde(default)]
    seq: u64,
    #[serde(default)]
    world_from_camera: Option<PoseJson>,
    #[serde(default)]
    world_from_ee: Option<PoseJson>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseJson {
    translation: [f64; 3],
    rotation_xyzw: [f64; 4],
}

impl From<&Isometry3<f64>> for PoseJson {
    fn from(iso: &Isometry3<f64>) -> Self {
        let p = Pose::from(iso);
        Self {
            translation: p.translation,
            rotation_xyzw: p.rotation_xyzw,
        }
    }
}

impl PoseJson {
    fn to_isometry(&self) -> Isometry3<f64> {
        Pose {
            translation: self.translation,
            rotation_xyzw: self.rotation_xyzw,
        }
        .to_isometry()
    }
}

/// Paths of the three files of frame `stem` in `dir`: (rgb, depth, metadata).
pub fn frame_paths(dir: &Path, stem: &str) -> (PathBuf, PathBuf, PathBuf) {
    (
        dir.join(format!("{stem}.rgb.png")),
        dir.join(format!("{stem}.depth.png")),
        dir.join(format!("{stem}.json")),
    )
}

/// Stems of the complete frames in `dir`, sorted.
pub fn list_frames(dir: &Path) -> Result<Vec<String>, RgbdFileError> {
    let entries = std::fs::read_dir(dir).map_err(|e| io_err("list folder", dir, e))?;
    let mut stems: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            name.strip_suffix(".json").map(str::to_string)
        })
        .collect();
    stems.sort();
    Ok(stems)
}

/// Loads frame `stem` from `dir`.
pub fn load_rgbd(dir: &Path, stem: &str) -> Result<RgbdImage, RgbdFileError> {
    let (rgb, depth, meta) = frame_paths(dir, stem);
    load_rgbd_files(&rgb, &depth, &meta)
}

/// Loads one RGB-D pair and its metadata from explicit files.
pub fn load_rgbd_files(
    rgb_path: &Path,
    depth_path: &Path,
    meta_path: &Path,
) -> Result<RgbdImage, RgbdFileError> {
    let text = std::fs::read_to_string(meta_path).map_err(|e| io_err("read", meta_path, e))?;
    let meta: Metadata = serde_json::from_str(&text).map_err(|e| RgbdFileError::BadMetadata {
        path: meta_path.to_path_buf(),
        problem: e.to_string(),
    })?;
    let rgb = image::open(rgb_path)
        .map_err(|e| io_err("decode colour image", rgb_path, e))?
        .into_rgb8();
    let depth = image::open(depth_path).map_err(|e| io_err("decode depth image", depth_path, e))?;
    if !matches!(depth, image::DynamicImage::ImageLuma16(_)) {
        return Err(RgbdFileError::Io {
            what: "decode depth image",
            path: depth_path.to_path_buf(),
            reason: format!("must be 16-bit greyscale PNG, found {:?}", depth.color()),
        });
    }
    let depth = depth.into_luma16();
    if rgb.dimensions() != depth.dimensions() {
        return Err(RgbdFileError::SizeMismatch {
            rgb: rgb_path.to_path_buf(),
            rgb_size: rgb.dimensions(),
            depth: depth_path.to_path_buf(),
            depth_size: depth.dimensions(),
        });
    }
    let bad = |problem: String| RgbdFileError::BadMetadata {
        path: meta_path.to_path_buf(),
        problem,
    };
    if (meta.width, meta.height) != rgb.dimensions() {
        return Err(bad(format!(
            "says {}x{} but `{}` is {}x{}",
            meta.width,
            meta.height,
            rgb_path.display(),
            rgb.width(),
            rgb.height()
        )));
    }
    let positive = [meta.fx, meta.fy, meta.depth_scale];
    if positive.iter().any(|v| !(v.is_finite() && *v > 0.0))
        || !(meta.cx.is_finite() && meta.cy.is_finite())
    {
        return Err(bad(format!(
            "fx, fy, depth_scale must be positive and cx, cy finite: fx={} fy={} cx={} cy={} depth_scale={}",
            meta.fx, meta.fy, meta.cx, meta.cy, meta.depth_scale
        )));
    }
    Ok(RgbdImage {
        width: meta.width,
        height: meta.height,
        intrinsics: Intrinsics {
            fx: meta.fx,
            fy: meta.fy,
            cx: meta.cx,
            cy: meta.cy,
        },
        depth_scale: meta.depth_scale,
        rgb: rgb.into_raw(),
        depth: depth.into_raw(),
        world_from_camera: meta.world_from_camera.as_ref().map(PoseJson::to_isometry),
        world_from_ee: meta.world_from_ee.as_ref().map(PoseJson::to_isometry),
        seq: meta.seq,
    })
}

/// Writes `image` as frame `stem` in `dir` (which must exist).
pub fn save_rgbd(dir: &Path, stem: &str, image: &RgbdImage) -> Result<(), RgbdFileError> {
    let (rgb_path, depth_path, meta_path) = frame_paths(dir, stem);
    let n = image.width as usize * image.height as usize;
    if image.rgb.len() != n * 3 || image.depth.len() != n {
        return Err(RgbdFileError::BadMetadata {
            path: meta_path,
            problem: format!(
                "{}x{} needs {} colour bytes and {} depth values, got {} and {}",
                image.width,
                image.height,
                n * 3,
                n,
                image.rgb.len(),
                image.depth.len()
            ),
        });
    }
    let rgb = image::RgbImage::from_raw(image.width, image.height, image.rgb.clone())
        .expect("length checked above");
    let depth = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(
        image.width,
        image.height,
        image.depth.clone(),
    )
    .expect("length checked above");
    write_atomic(&rgb_path, |tmp| {
        rgb.save_with_format(tmp, image::ImageFormat::Png)
    })?;
    write_atomic(&depth_path, |tmp| {
        depth.save_with_format(tmp, image::ImageFormat::Png)
    })?;
    let meta = Metadata {
        width: image.width,
        height: image.height,
        fx: image.intrinsics.fx,
        fy: image.intrinsics.fy,
        cx: image.intrinsics.cx,
        cy: image.intrinsics.cy,
        depth_scale: image.depth_scale,
        seq: image.seq,
        world_from_camera: image.world_from_camera.as_ref().map(PoseJson::from),
        world_from_ee: image.world_from_ee.as_ref().map(PoseJson::from),
    };
    let text = serde_json::to_string_pretty(&meta).expect("metadata always serialises");
    write_atomic(&meta_path, |tmp| std::fs::write(tmp, &text))
}

fn write_atomic<E: std::fmt::Display>(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), RgbdFileError> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    write(&tmp).map_err(|e| io_err("write", &tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| io_err("rename into place", path, e))
}

fn io_err(what: &'static str, path: &Path, e: impl std::fmt::Display) -> RgbdFileError {
    RgbdFileError::Io {
        what,
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// Records frames into a folder as `000001`, `000002`, ...
#[derive(Debug)]
pub struct DirWriter {
    dir: PathBuf,
    next: u64,
}

impl DirWriter {
    /// Creates the folder if needed; numbering continues after any frames already there.
    pub fn create(dir: &Path) -> Result<Self, RgbdFileError> {
        std::fs::create_dir_all(dir).map_err(|e| io_err("create folder", dir, e))?;
        let next = list_frames(dir)?
            .iter()
            .filter_map(|s| s.parse::<u64>().ok())
            .max()
            .map_or(1, |n| n + 1);
        Ok(Self {
            dir: dir.to_path_buf(),
            next,
        })
    }

    /// Writes one image; returns its stem.
    pub fn write_image(&mut self, image: &RgbdImage) -> Result<String, RgbdFileError> {
        let stem = format!("{:06}", self.next);
        save_rgbd(&self.dir, &stem, image)?;
        self.next += 1;
        Ok(stem)
    }

    /// Writes one shared-memory frame; returns its stem.
    pub fn write_frame(&mut self, frame: &RgbdFrame) -> Result<String, RgbdFileError> {
        self.write_image(&RgbdImage::from_frame(frame))
    }
}
