//! Alignment on rendered scenes at known poses (the simulator's renderer, real ONNX Runtime).
//!
//! Tolerances, at the default 224 input: one patch covers about 2.2 cm of the table from
//! 0.43 m (30 frame pixels at fx = 615); best-buddy matches are patch-level, refined below the
//! grid by a parabola fit. Yaw has a dead zone of about 10 degrees at 224 (ALGORITHM.md), and
//! half a patch of match error at a 12 cm object's rim (5 cm from its centre) is another
//! 12 degrees, so a single shot is held to 15 degrees. Asserted on medians over six motions
//! (translation up to 8 cm, yaw up to 35 degrees), so one unlucky motion does not decide but
//! a systematic error (e.g. "nothing moved", about 6 cm and 20 degrees off) does:
//! - same object (apple, mug): under 1 cm (the project's single-shot target), 15 degrees;
//! - another apple of the class: within 1.5 patches (33 mm) and 25 degrees.
//!
//! Measured here (log-binned descriptors, K = 32): apple 7.2 mm / 10.1°, mug 7.6 mm /
//! 12.8°, other apple see the test output.

mod common;

use common::perception;
use evaluation::scenario::{self, Motion};
use nalgebra::{Isometry3, Vector3};
use perception_proc::align;
use perception_proc::pipeline::{Perception, PerceptionError, view_of};
use perception_proc::rigid::Dof;
use perception_proc::view::{self, AlignError};

const MOTIONS: [(f64, f64, f64); 6] = [
    (0.04, -0.03, 0.0),
    (0.0, 0.0, 15.0),
    (-0.06, 0.05, -25.0),
    (0.08, 0.02, 35.0),
    (0.02, 0.07, -10.0),
    (-0.05, -0.05, 5.0),
];

fn median(v: Vec<f64>) -> f64 {
    node::stats::median(v).unwrap_or(f64::NAN)
}

/// The first apple at the table centre in the bottleneck, moved by (dx, dy, yaw) in the live
/// view.
fn apple_moved(dx: f64, dy: f64, yaw_deg: f64) -> scenario::Trial {
    let (_, image, _, width) = scenario::OBJECTS[0];
    let motion = Motion { dx, dy, yaw_deg };
    scenario::trial(image, image, width, (0.0, 0.0, 0.0), motion).unwrap()
}

/// Median (translation mm, rotation deg) over [`MOTIONS`] for object class `index`.
fn errors(index: usize, same: bool) -> (f64, f64, usize) {
    let (_, first, other, width) = scenario::OBJECTS[index];
    let live_image = if same { first } else { other };
    let mut p = perception();
    let (mut t, mut r, mut failures) = (Vec::new(), Vec::new(), 0);
    for (dx, dy, yaw_deg) in MOTIONS {
        let trial = scenario::trial(
            first,
            live_image,
            width,
            (0.0, 0.0, 0.0),
            Motion { dx, dy, yaw_deg },
        )
        .unwrap();
        let b = p.bottleneck_from_image(trial.bottleneck.clone()).unwrap();
        let out = p.step(
            Some(&b),
            &view_of(&trial.live),
            trial.live.world_from_camera.as_ref(),
        );
        match out.alignment {
            Ok(a) => {
                let (te, re) =
                    scenario::errors(&a.camera_delta, &trial.truth, &trial.object_in_bottleneck);
                t.push(te * 1e3);
                r.push(re);
            }
            Err(_) => failures += 1,
        }
    }
    assert!(
        t.len() >= 4,
        "too many failures: {failures} of {}",
        MOTIONS.len()
    );
    (median(t), median(r), failures)
}

#[test]
fn same_apple_is_recovered_within_a_centimetre() {
    let (t, r, f) = errors(0, true);
    eprintln!("same apple: median {t:.1} mm, {r:.1} deg, {f} failures");
    assert!(t < 10.0 && r < 15.0, "median {t:.1} mm, {r:.1} deg");
}

#[test]
fn another_apple_moves_the_right_way() {
    let (t, r, f) = errors(0, false);
    eprintln!("other apple: median {t:.1} mm, {r:.1} deg, {f} failures");
    assert!(t < 33.0 && r < 25.0, "median {t:.1} mm, {r:.1} deg");
}

#[test]
fn same_mug_is_recovered_within_a_centimetre() {
    let (t, r, f) = errors(1, true);
    eprintln!("same mug: median {t:.1} mm, {r:.1} deg, {f} failures");
    assert!(t < 10.0 && r < 15.0, "median {t:.1} mm, {r:.1} deg");
}

/// An object moved towards the frame's side edge lies partly outside the centred square
/// (frame half-width 22 cm at 0.43 m, the square's 17 cm): the coarse window follows it, so
/// it is still matched whole and recovered as closely as in the middle of the view.
#[test]
fn an_object_near_the_side_edge_of_the_frame_is_still_aligned() {
    let mut p = perception();
    for (dx, yaw_deg) in [(0.15, 10.0), (-0.15, -10.0)] {
        let t = apple_moved(dx, 0.02, yaw_deg);
        let live = view_of(&t.live);
        let window = p.coarse_window(&live);
        let centred = perception_proc::preprocess::CropMap::centred(640, 480, 224);
        assert_ne!(
            window, centred,
            "dx {dx}: the window should follow the object"
        );
        let b = p.bottleneck_from_image(t.bottleneck.clone()).unwrap();
        let out = p.step(Some(&b), &live, t.live.world_from_camera.as_ref());
        let a = out.alignment.expect("an estimate near the edge");
        let (te, re) = scenario::errors(&a.camera_delta, &t.truth, &t.object_in_bottleneck);
        eprintln!(
            "dx {dx}: window x0 {}, {:.1} mm, {re:.1} deg",
            window.x0,
            te * 1e3
        );
        assert!(
            te < 0.01 && re < 15.0,
            "dx {dx}: {:.1} mm, {re:.1} deg",
            te * 1e3
        );
    }
}

/// The convention, checked by moving the camera instead of the object: with the live camera
/// at `C_b * D`, the bottleneck camera sits at `D⁻¹` in the live frame.
#[test]
fn camera_motion_gives_its_inverse_as_camera_delta() {
    let (_, image, _, width) = scenario::OBJECTS[0];
    let scene = scenario::tabletop(image, width, 0.0, 0.0, 0.0, 1).unwrap();
    let c_b = scene.start_camera_pose();
    let mut p = perception();
    for (dof, d) in [
        (
            Dof::Four,
            scenario::camera_motion(0.03, -0.02, 0.0, 0.0, 0.0, 12.0),
        ),
        (
            Dof::Six,
            scenario::camera_motion(0.02, 0.03, -0.03, 4.0, -3.0, 8.0),
        ),
    ] {
        let bottleneck = scenario::render(&scene, &c_b).unwrap();
        let live = scenario::render(&scene, &(c_b * d)).unwrap();
        p.config.dof = dof;
        let b = p.bottleneck_from_image(bottleneck).unwrap();
        let out = p.step(Some(&b), &view_of(&live), live.world_from_camera.as_ref());
        p.config.dof = Dof::Four;
        let a = out.alignment.expect("an estimate");
        let object = c_b.inverse() * nalgebra::Point3::origin();
        let (t, r) = scenario::errors(&a.camera_delta, &d.inverse(), &object);
        eprintln!(
            "{dof:?}: {t:.4} m, {r:.2} deg off; estimate {}",
            a.camera_delta
        );
        assert!(t < 0.011 && r < 15.0, "{dof:?}: {t:.4} m, {r:.2} deg off");
        // The sign is what the test is about: the estimate must undo D, not repeat it.
        let wrong = scenario::errors(&a.camera_delta, &d, &object).0;
        assert!(wrong > t, "camera_delta looks like D rather than D⁻¹");
    }
}

fn view_err(p: &mut Perception, live: &shm_types::RgbdImage) -> PerceptionError {
    let t = apple_moved(0.0, 0.0, 0.0);
    let b = p.bottleneck_from_image(t.bottleneck).unwrap();
    p.step(Some(&b), &view_of(live), live.world_from_camera.as_ref())
        .alignment
        .expect_err("no transform may come out of degenerate input")
}

#[test]
fn degenerate_inputs_give_typed_errors_and_no_transform() {
    let (_, image, _, width) = scenario::OBJECTS[0];
    let scene = scenario::tabletop(image, width, 0.0, 0.0, 0.0, 1).unwrap();
    let base = scenario::render(&scene, &scene.start_camera_pose()).unwrap();
    let mut p = perception();

    // Blank image over a flat table, seen from the search height: nothing rises above the
    // plane, and looking from higher up is not possible. (From lower down the same view is
    // a search: `an_object_wholly_out_of_view_is_searched_for_from_higher_up`.)
    let mut blank = base.clone();
    blank.rgb.fill(128);
    let search_mm = (p.config.search_height_m * 1e3) as u16;
    blank.depth.fill(search_mm);
    let e = view_err(&mut p, &blank);
    assert!(
        matches!(e, PerceptionError::Align(AlignError::NoForeground("live"))),
        "{e}"
    );

    // No depth at all.
    let mut no_depth = base.clone();
    no_depth.depth.fill(0);
    let e = view_err(&mut p, &no_depth);
    assert!(
        matches!(e, PerceptionError::Align(AlignError::NoDepth("live"))),
        "{e}"
    );
}

/// Only a sliver of the object left in view (about one patch of overlap at the frame's
/// edge; the offsets are a little larger since objects are prisms, whose wall widens the
/// sliver): too little to match, but depth shows where the object is, so the estimate is a
/// seek towards it. It must be a move the servo cannot claim convergence on (stage 0, no
/// pairs, confidence 0), without rotation, and it must bring the camera closer to the
/// bottleneck pose (falling short, never past it).
#[test]
fn a_sliver_of_the_object_at_the_frame_edge_is_sought_not_matched() {
    let mut p = perception();
    for (dx, dy) in [(0.0, 0.19), (0.0, -0.19), (0.245, 0.0)] {
        let t = apple_moved(dx, dy, 0.0);
        let b = p.bottleneck_from_image(t.bottleneck.clone()).unwrap();
        let live = view_of(&t.live);
        let seen = p.foreground(&live).expect("the sliver is above the table");
        assert!(
            seen.at_edge,
            "({dx}, {dy}): the frame's edge cuts the object off"
        );
        let out = p.step(Some(&b), &live, t.live.world_from_camera.as_ref());
        let a = out.alignment.expect("a seek towards the sliver");
        assert!(
            a.pairs.is_empty() && a.inliers == 0,
            "({dx}, {dy}): matched {a:?}"
        );
        assert_eq!((a.stage, a.confidence()), (0, 0.0));
        assert!(a.camera_delta.rotation.angle() < 1e-12);
        let start = scenario::errors(&Isometry3::identity(), &t.truth, &t.object_in_bottleneck).0;
        let left = scenario::errors(&a.camera_delta, &t.truth, &t.object_in_bottleneck).0;
        eprintln!(
            "({dx}, {dy}): {:.1} mm off before the seek, {:.1} mm after",
            start * 1e3,
            left * 1e3
        );
        assert!(
            left < 0.5 * start,
            "({dx}, {dy}): {left:.3} m left of {start:.3} m"
        );
    }
}

/// The object moved out of view altogether (30 cm sideways, 24 cm forwards; at the table the
/// view reaches about 21 and 16 cm from its centre): depth shows the table and nothing on it,
/// so the estimate raises the camera straight up to the search height (stage 0, no pairs,
/// confidence 0, no rotation, no sideways move). The wider view from there shows the object,
/// and the next estimate (a seek while the frame's edge still cuts it, else a match) takes
/// the camera most of the way back over it.
#[test]
fn an_object_wholly_out_of_view_is_searched_for_from_higher_up() {
    let mut p = perception();
    let height = p.config.search_height_m;
    for (dx, dy) in [(0.30, 0.0), (0.0, -0.24)] {
        let t = apple_moved(dx, dy, 0.0);
        let b = p.bottleneck_from_image(t.bottleneck.clone()).unwrap();
        let live = view_of(&t.live);
        assert_eq!(
            p.foreground(&live),
            None,
            "({dx}, {dy}): the object is in view"
        );
        let out = p.step(Some(&b), &live, t.live.world_from_camera.as_ref());
        let a = out.alignment.expect("a search");
        assert_eq!((a.stage, a.confidence(), a.pairs.len()), (0, 0.0, 0));
        assert!(a.camera_delta.rotation.angle() < 1e-12);
        // Straight up, to the search height (the table is at z = 0).
        let camera = t.live.world_from_camera.unwrap();
        let raised = camera * a.camera_delta;
        assert!(
            (raised.translation.z - height).abs() < 0.01,
            "({dx}, {dy}): rose to {:.3} m",
            raised.translation.z
        );
        let sideways = (raised.translation.vector - camera.translation.vector)
            .xy()
            .norm();
        assert!(sideways < 0.005, "({dx}, {dy}): {sideways:.4} m sideways");

        let (_, image, _, width) = scenario::OBJECTS[0];
        let scene = scenario::tabletop(image, width, dx, dy, 0.0, 1).unwrap();
        let high = scenario::render(&scene, &raised).unwrap();
        let high_view = view_of(&high);
        assert!(
            p.foreground(&high_view).is_some(),
            "({dx}, {dy}): the wider view shows nothing either"
        );
        let truth = a.camera_delta.inverse() * t.truth;
        let start = scenario::errors(&Isometry3::identity(), &truth, &t.object_in_bottleneck).0;
        let out = p.step(Some(&b), &high_view, Some(&raised));
        let next = out.alignment.expect("an estimate from higher up");
        let left = scenario::errors(&next.camera_delta, &truth, &t.object_in_bottleneck).0;
        eprintln!(
            "({dx}, {dy}): from {height:.2} m up, {:.0} mm off, {:.0} mm after one estimate (stage {}, {} pairs)",
            start * 1e3,
            left * 1e3,
            next.stage,
            next.pairs.len()
        );
        assert!(
            left < 0.5 * start,
            "({dx}, {dy}): {left:.3} m left of {start:.3} m"
        );
    }
}

#[test]
fn all_zero_depth_bottleneck_is_an_error() {
    let (_, image, _, width) = scenario::OBJECTS[0];
    let scene = scenario::tabletop(image, width, 0.0, 0.0, 0.0, 1).unwrap();
    let mut img = scenario::render(&scene, &scene.start_camera_pose()).unwrap();
    img.depth.fill(0);
    let err = perception().bottleneck_from_image(img).unwrap_err();
    assert!(
        matches!(
            err,
            PerceptionError::Align(AlignError::NoDepth("bottleneck"))
        ),
        "{err}"
    );
}

#[test]
fn bottleneck_features_are_cached_next_to_the_demo() {
    let dir = tempfile::tempdir().unwrap();
    let (_, image, _, width) = scenario::OBJECTS[0];
    let scene = scenario::tabletop(image, width, 0.0, 0.0, 0.0, 1).unwrap();
    let img = scenario::render(&scene, &scene.start_camera_pose()).unwrap();
    shm_types::save_rgbd(dir.path(), "bottleneck", &img).unwrap();
    let mut p = perception();
    let first = p.load_bottleneck(dir.path()).unwrap();
    let cache = p.cache_path(dir.path());
    assert!(cache.is_file(), "cache written at {}", cache.display());
    let name = cache.file_name().unwrap().to_string_lossy().to_string();
    assert!(name.contains("-224.bin"), "keyed by input size: {name}");
    let second = p.load_bottleneck(dir.path()).unwrap();
    assert_eq!(
        first.view.features.descriptors,
        second.view.features.descriptors
    );
    // A corrupt cache is recomputed, not trusted.
    std::fs::write(&cache, b"junk").unwrap();
    let third = p.load_bottleneck(dir.path()).unwrap();
    assert_eq!(first.view.mask, third.view.mask);
    let missing = p.load_bottleneck(&dir.path().join("nope")).unwrap_err();
    assert!(missing.to_string().contains("nope"), "{missing}");
}

#[test]
fn estimate_is_finite_and_planar_in_4dof() {
    let t = apple_moved(0.03, 0.01, 10.0);
    let mut p = perception();
    let b = p.bottleneck_from_image(t.bottleneck).unwrap();
    let live = view::prepare_view(
        p.features(&view_of(&t.live)).unwrap().0,
        &view_of(&t.live),
        t.live.world_from_camera.as_ref(),
        &p.config,
        "live",
    )
    .unwrap();
    let a = align::align(&b.view, &live, &p.config).unwrap();
    // 4-DOF: the rotation axis is the world vertical seen from the camera (its optical axis).
    let axis = a
        .camera_delta
        .rotation
        .axis()
        .map_or(Vector3::z(), |ax| ax.into_inner());
    assert!(axis.x.abs() < 1e-9 && axis.y.abs() < 1e-9, "{axis}");
    assert!(a.residual_m.is_finite() && a.inliers >= 3 && a.inliers <= a.pairs.len());
    let _: Isometry3<f64> = a.camera_delta;
}
