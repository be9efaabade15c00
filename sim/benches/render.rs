//! Render time of the default scene at 640x480: median and p90 over many frames, for the
//! plain renderer, with sensor noise, and with 2x2 supersampling.
//!
//! `cargo bench -p sim`; set `RENDER_PREVIEW=/tmp/x` to also save the first frame as
//! `/tmp/x.rgb.png` + `.depth.png` + `.json`, and `RENDER_SCENE=path.toml` to time another
//! scene than `scenes/tabletop.toml`.

use nalgebra::{Isometry3, Vector3};
use node::cpu_time::thread_cpu_ms;
use shm_types::{RgbdImage, save_rgbd};
use sim::noise::SensorNoise;
use sim::{RenderOptions, Scene, render_with};
use std::path::Path;
use std::time::Instant;

// Thread CPU time as well as wall time: on a shared 2-core machine wall time also counts the
// time other processes held the core, so both are printed.

fn summary(times: &mut [f64]) -> String {
    times.sort_by(f64::total_cmp);
    let n = times.len();
    format!(
        "median {:6.2}  p90 {:6.2}  max {:6.2}",
        times[n / 2],
        times[n * 9 / 10],
        times[n - 1]
    )
}

fn main() -> anyhow::Result<()> {
    let scene_path = std::env::var("RENDER_SCENE").map_or_else(
        |_| Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/tabletop.toml"),
        Into::into,
    );
    let scene = Scene::load(&scene_path)?;
    let (w, h) = (scene.camera.width as usize, scene.camera.height as usize);
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = vec![0u16; w * h];
    let start = scene.start_camera_pose();
    // A slow circle, so texture caches and branches see a moving camera.
    let pose = |i: usize| {
        let a = i as f64 * 0.05;
        Isometry3::new(
            Vector3::new(0.02 * a.cos(), 0.02 * a.sin(), 0.0),
            Vector3::z() * 0.1 * a.sin(),
        ) * start
    };
    if let Ok(prefix) = std::env::var("RENDER_PREVIEW") {
        render_with(
            &scene,
            &start,
            &RenderOptions::default(),
            &mut rgb,
            &mut depth,
        )?;
        let p = Path::new(&prefix);
        let image = RgbdImage {
            width: w as u32,
            height: h as u32,
            intrinsics: scene.camera.intrinsics,
            depth_scale: 0.001,
            rgb: rgb.clone(),
            depth: depth.clone(),
            world_from_camera: Some(start),
            world_from_ee: Some(scene.start_pose),
            seq: 0,
        };
        save_rgbd(
            p.parent().unwrap_or(Path::new(".")),
            &p.file_name().unwrap().to_string_lossy(),
            &image,
        )?;
    }
    // RENDER_FRAMES=3 keeps runs under valgrind short.
    let frames: usize = std::env::var("RENDER_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(120);
    println!(
        "render {w}x{h}, {} objects, {frames} frames each (ms)",
        scene.objects.len()
    );
    for (label, ss, noisy) in [
        ("plain", 1, false),
        ("noise", 1, true),
        ("2x2 supersample", 2, false),
    ] {
        let options = RenderOptions { supersample: ss };
        let mut noise = noisy.then(|| SensorNoise::new(scene.noise_model(), 1));
        let mut times = Vec::with_capacity(frames);
        let mut cpu = Vec::with_capacity(frames);
        for i in 0..frames {
            let t0 = Instant::now();
            let c0 = thread_cpu_ms();
            render_with(&scene, &pose(i), &options, &mut rgb, &mut depth)?;
            if let Some(n) = &mut noise {
                n.apply(i as u64, w, h, 0.001, &mut rgb, &mut depth);
            }
            cpu.push(thread_cpu_ms() - c0);
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        println!("  {label:<16} wall {}", summary(&mut times));
        println!("  {:<16} cpu  {}", "", summary(&mut cpu));
    }
    Ok(())
}
