//! Statistics of each effect on small synthetic frames.

use super::*;
use rand::Rng;

const SCALE: f64 = 0.001;

/// A model with only the effect under test left on.
fn quiet() -> NoiseModel {
    NoiseModel {
        stereo_shadow: false,
        edge_hole_share: 0.0,
        dark_hole_share: 0.0,
        bright_hole_share: 0.0,
        dropout: 0.0,
        rgb_sigma: 0.0,
        exposure_ev: 0.0,
        white_balance: 0.0,
        ..NoiseModel::D435
    }
}

fn flat(w: usize, h: usize, z_m: f64, grey: u8) -> (Vec<u8>, Vec<u16>) {
    (vec![grey; w * h * 3], vec![(z_m / SCALE) as u16; w * h])
}

/// Depth standard deviation (metres) of a flat wall at `z_m` over a few frames.
fn measured_sigma(model: NoiseModel, z_m: f64) -> f64 {
    let (w, h) = (64, 64);
    let mut noise = SensorNoise::new(model, 3);
    let mut xs = Vec::new();
    for frame in 0..8 {
        let (mut rgb, mut depth) = flat(w, h, z_m, 128);
        noise.apply(frame, w, h, SCALE, &mut rgb, &mut depth);
        xs.extend(depth.iter().map(|&d| d as f64 * SCALE));
    }
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt()
}

#[test]
fn depth_error_grows_with_the_square_of_the_distance() {
    let m = quiet();
    let (s1, s2) = (measured_sigma(m, 1.0), measured_sigma(m, 2.0));
    let ratio = s2 / s1;
    assert!(
        (3.5..4.5).contains(&ratio),
        "sigma 1 m {s1}, 2 m {s2}: ratio {ratio}"
    );
    // 0.08 px / (615 px * 50 mm) = 2.6 mm at 1 m, plus the steps' rounding.
    let expected = m.depth_sigma_m(1.0);
    assert!((expected - 0.0026).abs() < 1e-4, "{expected}");
    assert!(
        (s1 / expected - 1.0).abs() < 0.15,
        "sigma at 1 m {s1} vs {expected}"
    );
    let near = measured_sigma(m, 0.5);
    assert!(near < s1 / 3.0, "0.5 m {near} vs 1 m {s1}");
    println!(
        "depth sigma: 0.5 m {near:.5}, 1 m {s1:.5}, 2 m {s2:.5} m; 2 m / 1 m = {ratio:.2}, 1 m / 0.5 m = {:.2}",
        s1 / near
    );
}

#[test]
fn depth_is_quantised_by_the_disparity_step_and_the_depth_unit() {
    let (w, h) = (64, 64);
    let (mut rgb, mut depth) = flat(w, h, 2.0, 128);
    SensorNoise::new(quiet(), 1).apply(0, w, h, SCALE, &mut rgb, &mut depth);
    let mut values: Vec<u16> = depth.clone();
    values.sort_unstable();
    values.dedup();
    assert!(
        values.len() >= 3,
        "noise spreads over several steps: {values:?}"
    );
    // At 2 m one 1/32 px disparity step is 4 m² / 32 / 30.75 px m = 4.07 mm.
    for pair in values.windows(2) {
        let gap = pair[1] - pair[0];
        assert!((3..=6).contains(&gap), "steps at 2 m: {values:?}");
    }
    // At table range the 1 mm unit is the step: values are whole millimetres near 0.4 m.
    let (mut rgb, mut depth) = flat(w, h, 0.4, 128);
    SensorNoise::new(quiet(), 1).apply(0, w, h, SCALE, &mut rgb, &mut depth);
    assert!(depth.iter().all(|&d| (397..=403).contains(&d)), "{depth:?}");
}

/// 4-connected components of the zero pixels: (count, mean size).
fn hole_components(w: usize, h: usize, depth: &[u16]) -> (usize, f64) {
    let mut seen = vec![false; w * h];
    let (mut count, mut total) = (0, 0);
    for start in 0..w * h {
        if depth[start] != 0 || seen[start] {
            continue;
        }
        count += 1;
        let mut stack = vec![start];
        seen[start] = true;
        while let Some(i) = stack.pop() {
            total += 1;
            let (x, y) = (i % w, i / w);
            let mut visit = |j: usize| {
                if depth[j] == 0 && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
    }
    (count, total as f64 / count.max(1) as f64)
}

#[test]
fn holes_come_in_blobs_at_the_configured_share() {
    let (w, h) = (160, 120);
    let model = NoiseModel {
        dropout: 0.05,
        ..quiet()
    };
    let (mut rgb, mut depth) = flat(w, h, 0.4, 128);
    SensorNoise::new(model, 9).apply(0, w, h, SCALE, &mut rgb, &mut depth);
    let share = depth.iter().filter(|&&d| d == 0).count() as f64 / (w * h) as f64;
    assert!((0.02..0.09).contains(&share), "hole share {share}");
    let (count, size) = hole_components(w, h, &depth);
    assert!(
        count >= 3 && size > 4.0,
        "{count} holes of {size} px on average"
    );
    println!("dropout 0.05: share {share:.3}, {count} holes, mean size {size:.1} px");
}

#[test]
fn dark_and_saturated_surfaces_lose_depth_in_blobs() {
    let (w, h) = (160, 120);
    let model = NoiseModel {
        dark_hole_share: 0.5,
        bright_hole_share: 0.3,
        ..quiet()
    };
    for (grey, expected) in [(5u8, 0.5), (255, 0.3), (128, 0.0)] {
        let (mut rgb, mut depth) = flat(w, h, 0.4, grey);
        SensorNoise::new(model, 4).apply(0, w, h, SCALE, &mut rgb, &mut depth);
        let share = depth.iter().filter(|&&d| d == 0).count() as f64 / (w * h) as f64;
        assert!(
            (share - expected).abs() < 0.15,
            "grey {grey}: share {share}"
        );
        if expected > 0.0 {
            let (count, size) = hole_components(w, h, &depth);
            assert!(size > 4.0, "grey {grey}: {count} holes of {size} px");
            println!("grey {grey}: hole share {share:.3}, {count} holes, mean {size:.1} px");
        }
    }
}

#[test]
fn stereo_shadow_is_a_band_left_of_a_near_surface_as_wide_as_the_disparity_jump() {
    let (w, h) = (120, 10);
    let model = NoiseModel {
        stereo_shadow: true,
        subpixel_rms_px: 0.0,
        ..quiet()
    };
    // The table at 0.43 m, a box top at 0.33 m over columns 60..90.
    let (mut rgb, _) = flat(w, h, 0.4, 128);
    let mut depth: Vec<u16> = (0..w * h)
        .map(|i| {
            if (60..90).contains(&(i % w)) {
                330
            } else {
                430
            }
        })
        .collect();
    SensorNoise::new(model, 2).apply(0, w, h, SCALE, &mut rgb, &mut depth);
    // 615 px * 0.05 m * (1 / 0.33 - 1 / 0.43) = 21.7 px.
    let row = &depth[5 * w..6 * w];
    let band = row.iter().filter(|&&d| d == 0).count();
    println!("stereo shadow of a 10 cm step at 0.43 m: {band} px (geometry: 21.7)");
    assert!((21..=22).contains(&band), "shadow {band} px: {row:?}");
    assert!(
        row[39..60].iter().all(|&d| d == 0),
        "the band ends at the box: {row:?}"
    );
    assert!(
        row[90..].iter().all(|&d| d != 0),
        "nothing right of the box: {row:?}"
    );
}

#[test]
fn edge_band_loses_part_of_its_depth() {
    let (w, h) = (64, 64);
    let model = NoiseModel {
        edge_hole_share: 0.5,
        ..quiet()
    };
    let (mut rgb, _) = flat(w, h, 0.4, 128);
    let mut depth: Vec<u16> = (0..w * h)
        .map(|i| if i % w < 32 { 400 } else { 370 })
        .collect();
    SensorNoise::new(model, 7).apply(0, w, h, SCALE, &mut rgb, &mut depth);
    let holes_at = |x: usize| (0..h).filter(|y| depth[y * w + x] == 0).count();
    let band: usize = (30..34).map(holes_at).sum();
    assert!(
        band > 20 && band < 4 * h - 20,
        "{band} of {} band pixels",
        4 * h
    );
    assert_eq!((0..28).chain(36..64).map(holes_at).sum::<usize>(), 0);
}

#[test]
fn noise_repeats_per_seed_and_frame_and_jitters_between_frames() {
    let (w, h) = (64, 48);
    let run = |seed: u64, frame: u64| {
        let (mut rgb, mut depth) = flat(w, h, 1.0, 128);
        SensorNoise::new(NoiseModel::D435, seed).apply(frame, w, h, SCALE, &mut rgb, &mut depth);
        (rgb, depth)
    };
    assert_eq!(run(7, 3), run(7, 3));
    let (a, b) = (run(7, 3).1, run(7, 4).1);
    assert_ne!(a, b);
    // Frame-to-frame differences of one pixel: sqrt(2) times the per-frame sigma.
    let diffs: Vec<f64> = a
        .iter()
        .zip(&b)
        .filter(|(x, y)| **x != 0 && **y != 0)
        .map(|(&x, &y)| (x as f64 - y as f64) * SCALE)
        .collect();
    let sd = (diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len() as f64).sqrt();
    let expected = 2f64.sqrt() * NoiseModel::D435.depth_sigma_m(1.0);
    assert!(
        (sd / expected - 1.0).abs() < 0.2,
        "frame-to-frame {sd} vs {expected}"
    );
    println!("frame-to-frame difference at 1 m: sd {sd:.5} m (sqrt 2 sigma {expected:.5})");
}

#[test]
fn exposure_differs_between_seeds_within_bounds() {
    let m = NoiseModel::D435;
    let exposures: Vec<Exposure> = (0..50).map(|s| SensorNoise::new(m, s).exposure()).collect();
    for e in &exposures {
        assert!(e.ev.abs() <= m.exposure_ev, "{e:?}");
        assert_eq!(e.white_balance[1], 1.0);
        for g in [e.white_balance[0], e.white_balance[2]] {
            assert!((g - 1.0).abs() <= m.white_balance, "{e:?}");
        }
    }
    let spread = |f: &dyn Fn(&Exposure) -> f32| {
        let v: Vec<f32> = exposures.iter().map(f).collect();
        v.iter().cloned().fold(f32::MIN, f32::max) - v.iter().cloned().fold(f32::MAX, f32::min)
    };
    assert!(spread(&|e| e.ev) > m.exposure_ev, "exposures barely differ");
    assert!(spread(&|e| e.white_balance[0]) > m.white_balance);
    // The demo's seed and the live scene's give visibly different grey levels.
    let grey = |seed: u64| {
        let model = NoiseModel {
            rgb_sigma: 0.0,
            ..m
        };
        let (mut rgb, mut depth) = flat(4, 4, 0.4, 128);
        let mut noise = SensorNoise::new(model, seed);
        noise.apply(0, 4, 4, SCALE, &mut rgb, &mut depth);
        (rgb[1], noise.exposure().ev)
    };
    let (g1, ev1) = grey(1);
    let (g2, ev2) = grey(2);
    assert_eq!(g1 > g2, ev1 > ev2, "brighter exposure, brighter grey");
    assert!(
        g1.abs_diff(g2) >= 3 || (ev1 - ev2).abs() < 0.05,
        "{g1} vs {g2}"
    );
    println!("grey 128 -> seed 1: {g1} ({ev1:+.2} EV), seed 2: {g2} ({ev2:+.2} EV)");
}

#[test]
fn quantile_and_field_are_standard_normal() {
    for (p, z) in [(0.5, 0.0), (0.975, 1.959_964), (0.003, -2.747_781)] {
        assert!((normal_quantile(p) - z).abs() < 1e-5, "{p}");
    }
    let mut f = BlobField::default();
    f.draw(5, 400, 300, 5.0);
    let mut xs = vec![0.0f32; 400 * 300];
    for (y, row) in xs.chunks_exact_mut(400).enumerate() {
        f.row(y, row);
    }
    // Neighbours within a blob agree: the field is smooth at the blob scale.
    let step: f32 = xs.windows(2).map(|p| (p[1] - p[0]).abs()).sum::<f32>() / xs.len() as f32;
    assert!(step < 0.4, "mean step between neighbours {step}");
    let mean = xs.iter().sum::<f32>() / xs.len() as f32;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / xs.len() as f32;
    assert!(
        mean.abs() < 0.1 && (var - 1.0).abs() < 0.1,
        "mean {mean} var {var}"
    );
}

#[test]
fn gaussian_has_unit_variance() {
    let mut rng = SmallRng::seed_from_u64(1);
    let xs: Vec<f32> = (0..100_000).map(|_| normal::gaussian(&mut rng)).collect();
    let mean = xs.iter().sum::<f32>() / xs.len() as f32;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / xs.len() as f32;
    assert!(mean.abs() < 0.02, "mean {mean}");
    assert!((var - 1.0).abs() < 0.03, "variance {var}");
    // The 32-bit sampler the disparity noise uses: also unit variance, and the two halves
    // of one 64-bit draw independent.
    let pairs: Vec<(f32, f32)> = (0..50_000)
        .map(|_| {
            let r = rng.next_u64();
            (
                normal::gaussian_from_u32(r as u32),
                normal::gaussian_from_u32((r >> 32) as u32),
            )
        })
        .collect();
    let ys: Vec<f32> = pairs.iter().flat_map(|&(a, b)| [a, b]).collect();
    let mean = ys.iter().sum::<f32>() / ys.len() as f32;
    let var = ys.iter().map(|y| (y - mean).powi(2)).sum::<f32>() / ys.len() as f32;
    let cov = pairs.iter().map(|&(a, b)| a * b).sum::<f32>() / pairs.len() as f32;
    assert!(
        mean.abs() < 0.02 && (var - 1.0).abs() < 0.03,
        "32-bit mean {mean} var {var}"
    );
    assert!(cov.abs() < 0.02, "halves must be independent: cov {cov}");
    assert!(
        ys.iter().all(|y| y.abs() < 3.46),
        "bounded by the byte sums"
    );
}

/// Standard deviation and mean of the pixel noise on mid grey (neutral exposure).
fn pixel_noise_stats(sigma: f32) -> (f64, f64) {
    let model = NoiseModel {
        rgb_sigma: sigma,
        ..quiet()
    };
    let (w, h) = (160, 120);
    let mut noise = SensorNoise::new(model, 11);
    let mut diffs = Vec::new();
    for frame in 0..4 {
        let (mut rgb, mut depth) = flat(w, h, 0.4, 128);
        noise.apply(frame, w, h, SCALE, &mut rgb, &mut depth);
        diffs.extend(rgb.iter().map(|&c| c as f64 - 128.0));
    }
    let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
    let var = diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / diffs.len() as f64;
    (var.sqrt(), mean)
}

#[test]
fn pixel_noise_has_the_configured_sigma_rounded_to_whole_levels() {
    for sigma in [0.8f32, 2.0, 6.0] {
        let (sd, mean) = pixel_noise_stats(sigma);
        // Rounding to whole levels adds a uniform error of variance 1/12.
        let expected = (sigma as f64 * sigma as f64 + 1.0 / 12.0).sqrt();
        assert!(
            (sd / expected - 1.0).abs() < 0.03 && mean.abs() < 0.05,
            "sigma {sigma}: sd {sd} (expected {expected}), mean {mean}"
        );
        println!("pixel noise sigma {sigma}: sd {sd:.3} (expected {expected:.3}), mean {mean:+.3}");
    }
    // Frames and channels draw independent values: neighbouring values do not co-vary.
    let model = NoiseModel {
        rgb_sigma: 2.0,
        ..quiet()
    };
    let (mut rgb, mut depth) = flat(64, 64, 0.4, 128);
    SensorNoise::new(model, 3).apply(0, 64, 64, SCALE, &mut rgb, &mut depth);
    let centred: Vec<f64> = rgb.iter().map(|&c| c as f64 - 128.0).collect();
    let var = centred.iter().map(|c| c * c).sum::<f64>() / centred.len() as f64;
    for lag in [1, 3, 5, 15] {
        let cov = centred.windows(lag + 1).map(|p| p[0] * p[lag]).sum::<f64>()
            / (centred.len() - lag) as f64;
        assert!(
            cov.abs() < 0.03 * var,
            "lag {lag}: covariance {cov}, variance {var}"
        );
    }
    assert_eq!(pixel_noise_stats(0.0), (0.0, 0.0));
}

#[test]
fn edge_band_is_the_square_dilation_of_the_jumps() {
    // Random blocks of depth with holes: the fast band must equal its definition, every
    // pixel within `radius` (a square) of either pixel of a differing 4-neighbour pair.
    let (w, h) = (53, 41);
    let mut rng = SmallRng::seed_from_u64(8);
    let depth: Vec<u16> = (0..w * h)
        .map(|i| {
            let block = (i % w) / 7 + 11 * ((i / w) / 5);
            let base = [0u16, 400, 405, 430, 600][(block * 7 + 3) % 5];
            if base == 0 || rng.random::<f32>() < 0.02 {
                0
            } else {
                base + rng.random_range(0..3)
            }
        })
        .collect();
    let jump = 8;
    let differs = |a: u16, b: u16| (a == 0) != (b == 0) || a.abs_diff(b) > jump;
    let mut seeds = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if x + 1 < w && differs(depth[i], depth[i + 1]) {
                seeds[i] = true;
                seeds[i + 1] = true;
            }
            if y + 1 < h && differs(depth[i], depth[i + w]) {
                seeds[i] = true;
                seeds[i + w] = true;
            }
        }
    }
    for radius in [0usize, 1, 2, 3, 5, 9] {
        let (mut band, mut spare) = (Vec::new(), Vec::new());
        depth::mark_edge_band(w, &depth, jump, radius, &mut band, &mut spare);
        for y in 0..h {
            for x in 0..w {
                let near = (y.saturating_sub(radius)..(y + radius + 1).min(h)).any(|v| {
                    (x.saturating_sub(radius)..(x + radius + 1).min(w)).any(|u| seeds[v * w + u])
                });
                assert_eq!(band[y * w + x] != 0, near, "radius {radius} at ({x}, {y})");
            }
        }
    }
}

#[test]
fn the_avx2_build_of_the_depth_row_gives_the_same_depths() {
    // Same operations in the same order, no fused multiply-adds: where the CPU has AVX2
    // (checked by `corrupt_row`), its build must give the baseline build's depths exactly.
    let w = 1000;
    let mut rng = SmallRng::seed_from_u64(12);
    let stereo = depth::Stereo::new(615.0 * 0.05, 0.08, 1.0 / 32.0, 0.001);
    let holes = depth::Holes {
        any: -2.7,
        edge: -0.5,
        dark: 0.0,
        bright: -0.5,
        dark_luma: 15_300,
        bright_luma: 249_900,
    };
    let clean: Vec<u16> = (0..w)
        .map(|_| {
            if rng.random::<f32>() < 0.05 {
                0
            } else {
                rng.random_range(150..6000)
            }
        })
        .collect();
    let mut disparity = vec![0.0; w];
    stereo.disparities(&clean, &mut disparity);
    let bytes = |rng: &mut SmallRng, n: usize, p: f32| -> Vec<u8> {
        (0..n).map(|_| (rng.random::<f32>() < p) as u8).collect()
    };
    let (edge, shadow) = (bytes(&mut rng, w, 0.2), bytes(&mut rng, w, 0.1));
    let rgb: Vec<u8> = (0..3 * w).map(|_| rng.random()).collect();
    let field: Vec<f32> = (0..w).map(|_| normal::gaussian(&mut rng)).collect();
    let draws: Vec<u32> = (0..w).map(|_| rng.random()).collect();
    let row = depth::Row {
        edge: &edge,
        shadow: &shadow,
        rgb: &rgb,
        field: &field,
        disparity: &disparity,
        draws: &draws,
    };
    let (mut fast, mut baseline) = (clean.clone(), clean.clone());
    depth::corrupt_row(&stereo, &holes, &row, &mut fast);
    depth::corrupt_row_generic(&stereo, &holes, &row, &mut baseline);
    assert_eq!(fast, baseline);
    let changed = fast.iter().zip(&clean).filter(|(a, b)| a != b).count();
    assert!(
        changed > w / 4,
        "the row must be corrupted: {changed} of {w} changed"
    );
}
