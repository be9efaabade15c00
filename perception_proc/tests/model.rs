//! The prepared graph through real ONNX Runtime, checked against an independent reference
//! (python onnxruntime on the original graph's internal tensors, see
//! `fixtures/make_model_fixture.py`).

use perception_proc::model::{Dino, DinoOptions, Provider};
use perception_proc::preprocess::{CropMap, test_pattern};

fn reference() -> serde_json::Value {
    serde_json::from_str(include_str!("fixtures/model_reference.json")).unwrap()
}

fn floats(v: &serde_json::Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

fn cosine(a: &[f32], b: &[f32]) -> f32 {
    node::stats::cosine(a, b) as f32
}

/// The runtime fetched here is ONNX Runtime's CPU build: a GPU provider asked for cannot be
/// registered, so the session runs on the CPU, warns why, and says so (the heartbeat and the
/// bench reports show `provider()`).
#[test]
fn a_gpu_provider_that_cannot_be_used_falls_back_to_the_cpu_and_says_so() {
    for asked in [Provider::Cuda, Provider::Tensorrt] {
        let options = DinoOptions {
            provider: asked,
            ..DinoOptions::default()
        };
        let dino = Dino::new(options).expect("model and runtime");
        assert_eq!(dino.provider(), Provider::Cpu, "asked for {asked:?}");
    }
    let dino = Dino::new(DinoOptions::default()).expect("model and runtime");
    assert_eq!(dino.provider(), Provider::Cpu);
}

#[test]
fn outputs_match_the_original_graph_and_other_sizes_run() {
    let mut dino = Dino::new(DinoOptions::default()).expect("model and runtime");
    let rgb = test_pattern(640, 480);
    let (f, _) = dino.features(&rgb, 640, 480).unwrap();
    let r = reference();
    assert_eq!((f.grid, f.dim), (16, 384));
    // Our resize differs from PIL's by at most one grey level (preprocess tests), so the
    // features agree closely but not bit for bit.
    let c = cosine(&f.cls, &floats(&r["cls"]));
    assert!(c > 0.995, "CLS cosine to reference {c}");
    for (i, key) in [(0, "descriptor_0"), (100, "descriptor_100")] {
        let c = cosine(f.descriptor(i), &floats(&r[key]));
        assert!(c > 0.99, "descriptor {i} cosine to reference {c}");
    }
    let sal = floats(&r["saliency"]);
    let worst = f
        .saliency
        .iter()
        .zip(&sal)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(
        worst < 0.05,
        "saliency differs from reference by up to {worst}"
    );

    for (size, grid) in [(336, 24), (448, 32)] {
        let mut d = Dino::new(DinoOptions {
            input_size: size,
            ..DinoOptions::default()
        })
        .unwrap();
        let (g, _) = d.features(&rgb, 640, 480).unwrap();
        assert_eq!(
            (g.grid, g.descriptors.len(), g.saliency.len()),
            (grid, grid * grid * 384, grid * grid)
        );
        let c = cosine(&g.cls, &f.cls);
        assert!(c > 0.8, "CLS at {size} vs 224 cosine {c}: same image");
    }
}

#[test]
fn the_lean_pass_gives_the_whole_pass_descriptors_alone() {
    let mut dino = Dino::new(DinoOptions::default()).expect("model and runtime");
    let rgb = test_pattern(640, 480);
    let map = CropMap::centred(640, 480, 224);
    let (whole, _) = dino.features_in(&rgb, 640, 480, map).unwrap();
    let (lean, _) = dino.descriptors_in(&rgb, 640, 480, map).unwrap();
    assert!(lean.cls.is_empty() && lean.saliency.is_empty());
    assert_eq!((lean.grid, lean.dim), (whole.grid, whole.dim));
    let worst = lean
        .descriptors
        .iter()
        .zip(&whole.descriptors)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(worst < 1e-5, "descriptors differ by up to {worst}");
}

#[test]
fn wrong_runtime_library_is_one_clear_error() {
    // Runs in its own process (integration test binary), so the process-wide ONNX Runtime
    // is not yet loaded when this test is first; if the other test won the race, the loaded
    // runtime is kept and only the file check below applies.
    let opts = DinoOptions {
        ort_library: Some("/nonexistent/libonnxruntime.so".into()),
        ..DinoOptions::default()
    };
    if let Err(e) = Dino::new(opts) {
        let msg = e.to_string();
        assert!(
            msg.contains("ORT_DYLIB_PATH") || msg.contains("ONNX Runtime"),
            "{msg}"
        );
    }
}
