//! Retrieval embeddings of rendered tabletop views (real ONNX Runtime): the crop kinds
//! embed the object, and a view without depth or without anything above the table falls
//! back to the whole frame's CLS, saying why.

use evaluation::scenario;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use perception_proc::model::DinoOptions;
use perception_proc::object_crop::{Embedded, Fallback, embed};
use perception_proc::pipeline::{Perception, view_of};
use perception_proc::view::AlignConfig;
use shm_types::EmbeddingKind;
use shm_types::RgbdImage;

fn perception() -> Perception {
    Perception::new(DinoOptions::default(), AlignConfig::default()).expect("model")
}

/// A pear on the wooden table seen from 40 cm straight above.
fn pear_view(x: f64, y: f64) -> RgbdImage {
    let scene = scenario::tabletop("food/fruit/pear.png", 0.1, x, y, 20.0, 3).unwrap();
    let cam = nalgebra::Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 0.43),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    );
    scenario::render(&scene, &cam).unwrap()
}

fn embed_image(p: &mut Perception, image: &RgbdImage, kind: EmbeddingKind) -> Embedded {
    let view = view_of(image);
    let (features, _) = p.features(&view).unwrap();
    embed(p, &features, &view, image.world_from_camera.as_ref(), kind).unwrap()
}

fn cos(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[test]
fn crop_kinds_embed_the_object_and_fall_back_to_the_whole_frame_without_one() {
    let mut p = perception();
    let image = pear_view(0.02, -0.01);
    let whole = embed_image(&mut p, &image, EmbeddingKind::Whole);
    assert_eq!((whole.kind, whole.fallback), (EmbeddingKind::Whole, None));
    for kind in [EmbeddingKind::ObjectCrop, EmbeddingKind::ObjectPatches] {
        let e = embed_image(&mut p, &image, kind);
        assert_eq!((e.kind, e.fallback), (kind, None), "{kind:?}");
        assert_eq!(e.values.len(), whole.values.len());
        let norm: f32 = e.values.iter().map(|v| v * v).sum();
        assert!((norm - 1.0).abs() < 1e-4, "{kind:?} not normalised: {norm}");
        assert!(
            cos(&e.values, &whole.values) < 0.999,
            "{kind:?} is the whole CLS"
        );
    }
    // The same object moved on the table: its patches' mean stays closer than the
    // whole frame's CLS does (the table around it changed).
    let moved = pear_view(-0.06, 0.05);
    let kind = EmbeddingKind::ObjectPatches;
    let (a, b) = (
        embed_image(&mut p, &image, kind),
        embed_image(&mut p, &moved, kind),
    );
    let w = embed_image(&mut p, &moved, EmbeddingKind::Whole);
    assert!(
        cos(&a.values, &b.values) > cos(&whole.values, &w.values),
        "object {} vs whole {}",
        cos(&a.values, &b.values),
        cos(&whole.values, &w.values)
    );

    // No depth at all (a camera without its depth stream): the whole frame's CLS.
    let mut no_depth = image.clone();
    no_depth.depth.iter_mut().for_each(|d| *d = 0);
    let e = embed_image(&mut p, &no_depth, kind);
    assert_eq!(
        (e.kind, e.fallback),
        (EmbeddingKind::Whole, Some(Fallback::NoDepth))
    );
    let plain = embed_image(&mut p, &no_depth, EmbeddingKind::Whole);
    assert_eq!(e.values, plain.values);

    // A featureless, flat view (grey wall at 40 cm): nothing above a plane.
    let mut flat = image.clone();
    flat.rgb.iter_mut().for_each(|c| *c = 128);
    flat.depth.iter_mut().for_each(|d| *d = 400);
    let e = embed_image(&mut p, &flat, kind);
    assert_eq!(
        (e.kind, e.fallback),
        (EmbeddingKind::Whole, Some(Fallback::NoForeground))
    );
}
