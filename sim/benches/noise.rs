//! Cost of the sensor noise per 640x480 frame of the default scene, part by part, for the
//! current implementation and the one before it was made cheaper (`noise_reference/`),
//! side by side with the render cost of the same frames. Thread CPU time, so the other
//! processes of a shared machine do not count; medians over the frames, and the old/new
//! ratio as the median of the per-frame ratios (the two run in turn on the same frame).
//!
//! `cargo bench -p sim --bench noise`; `NOISE_FRAMES=n` sets the number of frames (120).
//! `NOISE_CAMERA=old|new|clean` instead renders and corrupts `NOISE_FRAMES` frames the way
//! the camera process does, with one implementation or none, so whole processes can be
//! timed against each other (`/usr/bin/time`, or any tool that runs two commands in turn).

#[path = "noise_reference/mod.rs"]
mod noise_reference;

use nalgebra::{Isometry3, Vector3};
use node::cpu_time::thread_cpu_ms;
use sim::noise::SensorNoise;
use sim::{RenderOptions, Scene, render_with};
use std::collections::BTreeMap;
use std::path::Path;

/// Distinct rendered views the noise is applied to, in turn.
const VIEWS: usize = 12;

/// The upper median ([`node::stats::upper_median`]; 0 for no values).
fn median(xs: &[f64]) -> f64 {
    node::stats::upper_median(&mut xs.to_vec()).unwrap_or(0.0)
}

/// Per-part CPU times of one implementation, in the order the parts first ran.
#[derive(Default)]
struct Laps {
    order: Vec<&'static str>,
    times: BTreeMap<&'static str, Vec<f64>>,
    total: Vec<f64>,
}

impl Laps {
    /// Times one application: `run` gets a lap callback to call after each part.
    fn time(&mut self, run: impl FnOnce(&mut dyn FnMut(&'static str))) -> f64 {
        let start = thread_cpu_ms();
        let mut last = start;
        let mut lap = |name: &'static str| {
            let now = thread_cpu_ms();
            if !self.times.contains_key(name) {
                self.order.push(name);
            }
            self.times.entry(name).or_default().push(now - last);
            last = now;
        };
        run(&mut lap);
        let total = thread_cpu_ms() - start;
        self.total.push(total);
        total
    }

    fn print(&self, label: &str) {
        println!("  {label}");
        for name in &self.order {
            println!("    {name:<26} {:7.3}", median(&self.times[name]));
        }
        println!("    {:<26} {:7.3}", "total", median(&self.total));
    }
}

/// What the noise did to the frames, to show the two implementations make the same noise.
#[derive(Default)]
struct Effects {
    /// Pixels with a clean depth.
    valid: usize,
    /// Of those, the ones that read 0.
    holes: usize,
    /// 4-connected groups of those holes.
    blobs: usize,
    /// Squared depth error of the measured pixels (units²) and their count.
    depth_sq: f64,
    measured: usize,
    /// Squared colour change (levels²) and the number of values.
    rgb_sq: f64,
    values: usize,
}

impl Effects {
    fn add(&mut self, w: usize, clean: (&[u8], &[u16]), noisy: (&[u8], &[u16])) {
        let hole = |i: usize| clean.1[i] != 0 && noisy.1[i] == 0;
        for (&c, &n) in clean.1.iter().zip(noisy.1) {
            if c != 0 {
                self.valid += 1;
                if n == 0 {
                    self.holes += 1;
                } else {
                    self.depth_sq += (n as f64 - c as f64).powi(2);
                    self.measured += 1;
                }
            }
        }
        let mut seen = vec![false; noisy.1.len()];
        for start in 0..noisy.1.len() {
            if !hole(start) || seen[start] {
                continue;
            }
            self.blobs += 1;
            seen[start] = true;
            let mut stack = vec![start];
            while let Some(i) = stack.pop() {
                let (x, y) = (i % w, i / w);
                let next = [
                    (x > 0).then(|| i - 1),
                    (x + 1 < w).then(|| i + 1),
                    (y > 0).then(|| i - w),
                    (i + w < noisy.1.len()).then(|| i + w),
                ];
                for j in next.into_iter().flatten() {
                    if hole(j) && !seen[j] {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        for (&c, &n) in clean.0.iter().zip(noisy.0) {
            self.rgb_sq += (n as f64 - c as f64).powi(2);
        }
        self.values += clean.0.len();
    }

    fn print(&self, label: &str) {
        println!(
            "  {label:<4} holes {:5.2} % of valid depth in blobs of {:5.1} px; depth RMS {:.3} units; colour RMS change {:.2} levels",
            100.0 * self.holes as f64 / self.valid as f64,
            self.holes as f64 / self.blobs.max(1) as f64,
            (self.depth_sq / self.measured as f64).sqrt(),
            (self.rgb_sq / self.values as f64).sqrt()
        );
    }
}

/// The `i`th camera pose: a slow circle around the start, turning a little.
fn view(start: &Isometry3<f64>, i: usize) -> Isometry3<f64> {
    let a = i as f64 * 0.5;
    Isometry3::new(
        Vector3::new(0.02 * a.cos(), 0.02 * a.sin(), 0.0),
        Vector3::z() * 0.1 * a.sin(),
    ) * start
}

/// `frames` frames rendered and corrupted by the `which` implementation ("clean": none),
/// as the camera process makes them; prints the median thread CPU time per frame.
fn camera(scene: &Scene, which: &str, frames: usize) -> anyhow::Result<()> {
    let (w, h) = (scene.camera.width as usize, scene.camera.height as usize);
    let model = scene.noise_model();
    let (mut old, mut new) = match which {
        "old" => (Some(noise_reference::SensorNoise::new(model, 1)), None),
        "new" => (None, Some(SensorNoise::new(model, 1))),
        "clean" => (None, None),
        other => anyhow::bail!("NOISE_CAMERA must be old, new or clean, got {other:?}"),
    };
    let (mut rgb, mut depth) = (vec![0u8; w * h * 3], vec![0u16; w * h]);
    let start = scene.start_camera_pose();
    let mut cpu = Vec::with_capacity(frames);
    for i in 0..frames {
        let t0 = thread_cpu_ms();
        render_with(
            scene,
            &view(&start, i),
            &RenderOptions::default(),
            &mut rgb,
            &mut depth,
        )?;
        if let Some(n) = &mut old {
            n.apply(i as u64, w, h, 0.001, &mut rgb, &mut depth, &mut |_| {});
        }
        if let Some(n) = &mut new {
            n.apply(i as u64, w, h, 0.001, &mut rgb, &mut depth);
        }
        cpu.push(thread_cpu_ms() - t0);
    }
    println!(
        "{which}: {frames} frames, median {:.2} ms a frame (thread CPU)",
        median(&cpu)
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let scene =
        Scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/tabletop.toml"))?;
    let (w, h) = (scene.camera.width as usize, scene.camera.height as usize);
    let frames: usize = std::env::var("NOISE_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(120);
    let start = scene.start_camera_pose();
    if let Ok(which) = std::env::var("NOISE_CAMERA") {
        return camera(&scene, &which, frames);
    }
    let mut render_ms = Vec::new();
    let views: Vec<(Vec<u8>, Vec<u16>)> = (0..VIEWS)
        .map(|i| {
            let pose = view(&start, i);
            let (mut rgb, mut depth) = (vec![0u8; w * h * 3], vec![0u16; w * h]);
            let t0 = thread_cpu_ms();
            render_with(
                &scene,
                &pose,
                &RenderOptions::default(),
                &mut rgb,
                &mut depth,
            )?;
            render_ms.push(thread_cpu_ms() - t0);
            Ok((rgb, depth))
        })
        .collect::<anyhow::Result<_>>()?;

    let model = scene.noise_model();
    let mut old = noise_reference::SensorNoise::new(model, 1);
    let mut new = SensorNoise::new(model, 1);
    let (mut old_laps, mut new_laps) = (Laps::default(), Laps::default());
    let mut ratios = Vec::with_capacity(frames);
    let (mut rgb, mut depth) = (vec![0u8; w * h * 3], vec![0u16; w * h]);
    let mut field_rows = Vec::with_capacity(frames);
    let mut sink = 0.0f32;
    let (mut old_effects, mut new_effects) = (Effects::default(), Effects::default());
    for i in 0..frames {
        let (clean_rgb, clean_depth) = &views[i % VIEWS];
        let frame = i as u64;
        rgb.copy_from_slice(clean_rgb);
        depth.copy_from_slice(clean_depth);
        let t_old = old_laps
            .time(|lap| old.apply(frame, w, h, 0.001, &mut rgb, &mut depth, &mut |n| lap(n)));
        old_effects.add(w, (clean_rgb, clean_depth), (&rgb, &depth));
        let t0 = thread_cpu_ms();
        sink += old.field_rows(w, h);
        field_rows.push(thread_cpu_ms() - t0);
        rgb.copy_from_slice(clean_rgb);
        depth.copy_from_slice(clean_depth);
        let t_new =
            new_laps.time(|lap| new.apply_with_laps(frame, w, h, 0.001, &mut rgb, &mut depth, lap));
        ratios.push(t_old / t_new);
        new_effects.add(w, (clean_rgb, clean_depth), (&rgb, &depth));
    }
    std::hint::black_box(sink);

    println!(
        "sensor noise, {w}x{h}, {} objects, {frames} frames over {VIEWS} views (thread CPU ms, medians)",
        scene.objects.len()
    );
    println!(
        "  render (clean)                 {:7.3}",
        median(&render_ms)
    );
    old_laps.print("old noise (f621e37)");
    println!(
        "    {:<26} {:7.3}  (within depth + field rows)",
        "of which field rows",
        median(&field_rows)
    );
    new_laps.print("new noise");
    println!(
        "  old / new                      {:7.2}x   noise / render: old {:.2}, new {:.2}",
        median(&ratios),
        median(&old_laps.total) / median(&render_ms),
        median(&new_laps.total) / median(&render_ms)
    );
    println!("effects over all frames:");
    old_effects.print("old");
    new_effects.print("new");
    Ok(())
}
