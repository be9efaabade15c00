//! The frames both sides read, on disk: `.npy` arrays and `frames.json`.

use super::{ROUNDS, WARMUP};
use crate::bench::perception::BenchError;
use crate::scenario::Trial;
use nalgebra::Isometry3;
use perception_proc::view::AlignConfig;
use serde_json::{Value, json};
use shm_types::RgbdImage;
use std::path::Path;

/// A `.npy` file (format 1.0): C-order array of `descr` (`|u1`, `<u2`) and `shape`.
pub fn npy_bytes(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    // Magic (6) + version (2) + length (2) + header + newline, padded to 64 bytes.
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat(unpadded.next_multiple_of(64) - unpadded));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

pub(super) fn write_file(path: &Path, bytes: &[u8]) -> Result<(), BenchError> {
    std::fs::write(path, bytes).map_err(|source| BenchError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// `STEM.rgb.npy` (H x W x 3 u8), `STEM.depth.npy` (H x W u16) and the image's camera.
fn write_image(dir: &Path, stem: &str, image: &RgbdImage) -> Result<Value, BenchError> {
    let (w, h) = (image.width as usize, image.height as usize);
    write_file(
        &dir.join(format!("{stem}.rgb.npy")),
        &npy_bytes("|u1", &[h, w, 3], &image.rgb),
    )?;
    let depth: Vec<u8> = image.depth.iter().flat_map(|d| d.to_le_bytes()).collect();
    write_file(
        &dir.join(format!("{stem}.depth.npy")),
        &npy_bytes("<u2", &[h, w], &depth),
    )?;
    let pose = image
        .world_from_camera
        .unwrap_or_else(Isometry3::identity)
        .to_homogeneous();
    let k = image.intrinsics;
    Ok(json!({
        "stem": stem,
        "depth_scale": image.depth_scale,
        "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
        "world_from_camera": pose.transpose().as_slice(),
    }))
}

pub(super) fn write_frames(
    dir: &Path,
    trials: &[Trial],
    model: &Path,
    size: usize,
    threads: usize,
    n_frames: usize,
    align: &AlignConfig,
) -> Result<(), BenchError> {
    let bottleneck = write_image(dir, "bottleneck", &trials[0].bottleneck)?;
    let live = trials
        .iter()
        .enumerate()
        .map(|(i, t)| write_image(dir, &format!("live{i}"), &t.live))
        .collect::<Result<Vec<_>, _>>()?;
    let spec = json!({
        "model": model, "input_size": size, "threads": threads.max(1),
        "frames": n_frames, "warmup": WARMUP, "rounds": ROUNDS,
        "bottleneck": bottleneck, "live": live,
        "align": serde_json::to_value(align).expect("AlignConfig serialises"),
    });
    write_file(
        &dir.join("frames.json"),
        serde_json::to_string_pretty(&spec)
            .expect("JSON values serialise")
            .as_bytes(),
    )
}
