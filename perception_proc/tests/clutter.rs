//! The demonstrated object picked out of the clutter (real ONNX Runtime, rendered scenes
//! with two distractors of other classes): the bottleneck's object is the one it looks at,
//! a live frame's is the one DINO agrees with, judged by the simulator's ground truth (the
//! chosen component lies on the target's footprint); retrieval ranks demos by their best
//! live component; one object alone is aligned as without the choice.

mod common;

use common::perception;
use evaluation::scenario;
use nalgebra::{Isometry3, Point3};
use perception_proc::object_crop::{self, DEFAULT_KIND, Embedded};
use perception_proc::pipeline::{Perception, view_of};
use shm_types::RgbdImage;
use sim::Scene;
use sim::scene::SceneObject;

const PEAR: (&str, f64) = ("food/fruit/pear.png", 0.10);
const MUG: (&str, f64) = ("food/beverages/mug.png", 0.11);
const SCISSORS: (&str, f64) = ("education/scissors.png", 0.12);
const BANANA: (&str, f64) = ("food/fruit/banana.png", 0.14);

/// One object of a scene: image and width, pose (x, y metres, yaw degrees).
type Placed = ((&'static str, f64), f64, f64, f64);

/// A wooden table with `objects` on it (the first is the target), seen from the scenario's
/// camera 43 cm above the table centre.
fn scene(objects: &[Placed]) -> Scene {
    let mut text = String::from("[table]\nsize = [1.2, 0.8]\npattern = \"wood\"\nseed = 3\n");
    for (i, ((image, width), x, y, yaw)) in objects.iter().enumerate() {
        text += &format!(
            "\n[[object]]\nclass = \"o{i}\"\nimage = \"openclipart:{image}\"\nwidth = {width}\n\
             height = 0.03\npose = {{ x = {x}, y = {y}, yaw_deg = {yaw} }}\n"
        );
    }
    text += "\n[camera]\nfx = 615.0\nfy = 615.0\ncx = 319.5\ncy = 239.5\n\n[arm]\n\
             start_pose = { xyz = [0.0, 0.0, 0.43], rpy_deg = [180.0, 0.0, 0.0] }\n\
             ee_from_camera = { xyz = [0.0, 0.0, 0.0], rpy_deg = [0.0, 0.0, 0.0] }\n";
    Scene::from_toml(&text, std::path::Path::new("clutter.toml")).unwrap()
}

fn render(scene: &Scene) -> RgbdImage {
    scenario::render(scene, &scene.start_camera_pose()).unwrap()
}

/// Whether world point `p` lies on `object`'s footprint (its image's opaque texels).
fn on_footprint(object: &SceneObject, p: &Point3<f64>) -> bool {
    let (s, c) = object.yaw.sin_cos();
    let (dx, dy) = (p.x - object.x, p.y - object.y);
    let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
    let (w, h) = (object.texture.width(), object.texture.height());
    let tx = (lx / object.width + 0.5) * w as f64;
    let ty = (0.5 - ly / object.length) * h as f64;
    (0.0..w as f64).contains(&tx)
        && (0.0..h as f64).contains(&ty)
        && object.texture.alpha_at(tx as usize, ty as usize) > 0.5
}

/// Where `object`'s footprint centroid shows in an image from `camera`.
fn seen_at(image: &RgbdImage, camera: &Isometry3<f64>, object: &SceneObject) -> (f64, f64) {
    let [x, y] = object.footprint_centroid().unwrap();
    let p = camera.inverse() * Point3::new(x, y, object.height);
    image.intrinsics.project(&p).unwrap()
}

/// The pear at the centre of the demo, the two distractors beside it; in the live scene the
/// pear moved and turned and the distractors reshuffled (one swapped sides, one near it).
fn pear_among_distractors() -> (Scene, Scene) {
    let demo = scene(&[
        (PEAR, 0.0, 0.0, 0.0),
        (MUG, 0.13, 0.06, 20.0),
        (SCISSORS, -0.13, -0.05, -30.0),
    ]);
    let live = scene(&[
        (PEAR, 0.03, -0.02, 15.0),
        (MUG, -0.11, 0.07, 70.0),
        (SCISSORS, 0.14, -0.02, 10.0),
    ]);
    (demo, live)
}

#[test]
fn the_demonstrated_object_is_picked_out_of_two_distractors() {
    let (demo, live) = pear_among_distractors();
    let camera = demo.start_camera_pose();
    let mut p = perception();
    let b = p.bottleneck_from_image(render(&demo)).unwrap();
    let object = b.object.as_ref().expect("three objects: one is picked");
    let at = camera * object.foreground.centroid;
    assert!(on_footprint(&demo.objects[0], &at), "demo object at {at}");
    let image = render(&live);
    let t0 = std::time::Instant::now();
    let out = p.step(Some(&b), &view_of(&image), image.world_from_camera.as_ref());
    eprintln!(
        "live step with 3 objects: {:.0} ms, pick {:.0} ms, {} passes",
        t0.elapsed().as_secs_f64() * 1e3,
        out.timing.pick_ms,
        out.timing.passes
    );
    let chosen = p.live_object().expect("three live objects: one is chosen");
    let (u, v) = seen_at(&image, &camera, &live.objects[0]);
    assert!(
        chosen.contains(u, v),
        "the pear at ({u:.0}, {v:.0}) is not the chosen one"
    );
    for distractor in &live.objects[1..] {
        let (u, v) = seen_at(&image, &camera, distractor);
        assert!(
            !chosen.contains(u, v),
            "a distractor at ({u:.0}, {v:.0}) is chosen"
        );
    }
    // The estimate moves the camera after the pear, not the clutter's mean.
    let a = out.alignment.expect("an estimate");
    let before = demo.object_world_poses()[0];
    let truth = camera.inverse() * live.object_world_poses()[0] * before.inverse() * camera;
    let object_in_b = camera.inverse() * Point3::from(before.translation.vector);
    let (t, r) = scenario::errors(&a.camera_delta, &truth, &object_in_b);
    eprintln!("pear among distractors: {:.1} mm, {r:.1} deg", t * 1e3);
    assert!(t < 0.02 && r < 20.0, "{:.1} mm, {r:.1} deg", t * 1e3);
}

fn embed_each(p: &mut Perception, image: &RgbdImage) -> Vec<Embedded> {
    let view = view_of(image);
    let (features, _) = p.features(&view).unwrap();
    let wfc = image.world_from_camera.as_ref();
    object_crop::embed_each(p, &features, &view, wfc, DEFAULT_KIND).unwrap()
}

#[test]
fn retrieval_ranks_the_demo_of_the_object_first_among_distractors() {
    let (pear_demo, _) = pear_among_distractors();
    let mug_demo = scene(&[
        (MUG, 0.0, 0.0, 0.0),
        (BANANA, 0.13, 0.07, 0.0),
        (SCISSORS, -0.12, -0.06, 45.0),
    ]);
    let mut p = perception();
    // A demo's bottleneck embeds the object it looks at (the one nearest the image centre).
    let demos: Vec<Vec<f32>> = [&pear_demo, &mug_demo]
        .iter()
        .map(|s| {
            let image = render(s);
            let view = view_of(&image);
            let (features, _) = p.features(&view).unwrap();
            let wfc = image.world_from_camera;
            let e = object_crop::embed(&mut p, &features, &view, wfc.as_ref(), DEFAULT_KIND);
            e.unwrap().values
        })
        .collect();
    // The live frame shows the pear beside the mug demo's own distractors.
    let live_scene = scene(&[
        (PEAR, 0.03, -0.02, 15.0),
        (BANANA, -0.11, 0.07, 70.0),
        (SCISSORS, 0.14, -0.02, 10.0),
    ]);
    let objects = embed_each(&mut p, &render(&live_scene));
    assert_eq!(objects.len(), 3);
    let scores: Vec<(usize, f32)> = demos
        .iter()
        .map(|d| object_crop::best_of(&objects, d, DEFAULT_KIND).unwrap())
        .collect();
    eprintln!("best live object and cosine per demo (pear, mug): {scores:?}");
    assert!(scores[0].1 > scores[1].1, "{scores:?}");
}

#[test]
fn one_object_alone_is_aligned_as_without_the_choice() {
    let demo = scene(&[(PEAR, 0.0, 0.0, 0.0)]);
    let live = scene(&[(PEAR, 0.03, -0.02, 15.0)]);
    let (bi, li) = (render(&demo), render(&live));
    let mut p = perception();
    let mut estimate = |pick: bool| {
        p.pick_objects = pick;
        let b = p.bottleneck_from_image(bi.clone()).unwrap();
        assert!(b.object.is_none());
        let out = p.step(Some(&b), &view_of(&li), li.world_from_camera.as_ref());
        assert!(p.live_object().is_none());
        out.alignment.expect("an estimate").camera_delta
    };
    let (with, without) = (estimate(true), estimate(false));
    p.pick_objects = true;
    assert_eq!(with, without);
}

#[test]
fn a_cluttered_demo_keeps_its_object_and_its_object_features_cached() {
    let (demo, _) = pear_among_distractors();
    let dir = tempfile::tempdir().unwrap();
    shm_types::save_rgbd(dir.path(), "bottleneck", &render(&demo)).unwrap();
    let mut p = perception();
    let first = p.load_bottleneck(dir.path()).unwrap();
    let object_cache = p.cache_path(dir.path()).with_extension("object.bin");
    assert!(object_cache.is_file(), "{}", object_cache.display());
    let second = p.load_bottleneck(dir.path()).unwrap();
    assert_eq!(first.object, second.object);
    assert_eq!(first.object_embedding, second.object_embedding);
    assert_eq!(first.view.mask, second.view.mask);
    // Only the pear's patches are the bottleneck's foreground.
    let object = first.object.expect("three objects");
    let map = first.view.features.map;
    let grid = first.view.features.grid;
    for i in (0..first.view.mask.len()).filter(|&i| first.view.mask[i]) {
        let (u, v) = map.patch_centre(i / grid, i % grid);
        assert!(
            object.cells.near(u, v, map.patch_pixels() / 4.0),
            "patch {i}"
        );
    }
}

/// The pear with the mug a centimetre or two beside it in the demo, inside the pear's crop;
/// live, the pear moved a little and the mug went elsewhere. Only the pear's pixels are the
/// photometric stage's, so the same pear's intensities agree and the estimate is pixel
/// aligned (stage 3); with the mug's pixels in, they disagreed (ZNCC about 0.75).
#[test]
fn a_distractor_beside_the_demo_object_leaves_the_photometric_stage_to_it() {
    let demo = scene(&[(PEAR, 0.0, 0.0, 0.0), (MUG, 0.1, 0.0, 0.0)]);
    let live = scene(&[(PEAR, 0.004, -0.003, 2.0), (MUG, -0.14, 0.08, 60.0)]);
    let mut p = perception();
    let b = p.bottleneck_from_image(render(&demo)).unwrap();
    assert!(b.object.is_some(), "two objects: one is picked");
    let image = render(&live);
    let out = p.step(Some(&b), &view_of(&image), image.world_from_camera.as_ref());
    let a = out.alignment.expect("an estimate");
    eprintln!(
        "stage {}, confidence {:.3}, photometric {:?}",
        a.stage,
        a.confidence(),
        a.photometric.as_ref().map(|f| f.zncc)
    );
    assert_eq!(a.stage, 3, "the same pear is aligned by its pixels");
    assert!(a.confidence() >= 0.9, "{}", a.confidence());
}

/// A demo scene's other objects are embedded as what the task's object is not: the pear
/// demo's mug and scissors, each of them more like the same thing live (moved and turned)
/// than like the pear there.
#[test]
fn a_demo_scenes_other_objects_are_known_not_to_be_its_object() {
    let (demo, live) = pear_among_distractors();
    let mut p = perception();
    let image = render(&demo);
    let view = view_of(&image);
    let (features, _) = p.features(&view).unwrap();
    let wfc = image.world_from_camera;
    let aim = perception_proc::pick::grasp_px(&image, p.sight(&view).plane);
    let others =
        object_crop::embed_others(&mut p, &features, &view, wfc.as_ref(), DEFAULT_KIND, aim)
            .unwrap();
    assert_eq!(others.len(), 2, "the mug and the scissors");
    // Live, one object at a time: the pear, then each distractor.
    let alone = |o: usize| scene(&[live_object(&live, o)]);
    let pear = embed_each(&mut p, &render(&alone(0))).remove(0);
    for o in 1..3 {
        let thing = embed_each(&mut p, &render(&alone(o))).remove(0);
        let best = |e: &Embedded| {
            (others.iter())
                .map(|n| object_crop::similarity(DEFAULT_KIND, &e.values, &n.values))
                .fold(f32::MIN, f32::max)
        };
        eprintln!(
            "distractor {o}: {:.3}, the pear {:.3}",
            best(&thing),
            best(&pear)
        );
        assert!(best(&thing) > best(&pear) + 0.02);
    }
}

/// `scene`'s object `o` as it lies there.
fn live_object(scene: &Scene, o: usize) -> Placed {
    let images = [PEAR, MUG, SCISSORS];
    let ob = &scene.objects[o];
    (images[o], ob.x, ob.y, ob.yaw.to_degrees())
}

/// The live object is remembered where it was chosen, so that the next frames of a servo
/// keep to it while the camera moves; a new servo forgets it (the worker on every new
/// goal), else it would take whatever stands there now: here the mug, where the pear was.
#[test]
fn a_new_servo_chooses_the_live_object_afresh() {
    let (demo, live) = pear_among_distractors();
    let mut p = perception();
    let b = p.bottleneck_from_image(render(&demo)).unwrap();
    let first = render(&live);
    p.step(Some(&b), &view_of(&first), first.world_from_camera.as_ref());
    let pear = &live.objects[0];
    let (x, y) = (pear.x, pear.y);
    // The pear moved away; the mug stands where it was.
    let after = scene(&[
        (PEAR, -0.12, -0.08, 40.0),
        (MUG, x, y, 70.0),
        (SCISSORS, 0.14, -0.02, 10.0),
    ]);
    let image = render(&after);
    let camera = after.start_camera_pose();
    let chosen_is = |p: &Perception, o: usize| {
        let (u, v) = seen_at(&image, &camera, &after.objects[o]);
        p.live_object().is_some_and(|c| c.contains(u, v))
    };
    p.step(Some(&b), &view_of(&image), image.world_from_camera.as_ref());
    assert!(
        chosen_is(&p, 1),
        "remembered: the object where the pear was"
    );
    p.forget();
    p.step(Some(&b), &view_of(&image), image.world_from_camera.as_ref());
    assert!(chosen_is(&p, 0), "afresh: the pear, by DINO agreement");
}
