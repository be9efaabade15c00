//! Retrieval on the real model over a small fixed set of rendered demos.

use dinobot::memory::Demo;
use dinobot::retrieval::{DEFAULT_KIND, Embedder, RetrievalError, demo_embedding, rank};
use perception_proc::config::PerceptionConfig;
use perception_proc::turns::Turned;
use shm_types::EmbeddingKind;

/// The real model on a small fixed set: the tabletop bench's training demos (two per
/// class: apple, pear, mug; bottlenecks as the bench records them) and each class's
/// unseen object moved and turned in the live view, the arm where a trial starts. The default embedding
/// ranks the same-class demo first for each; the demos were stored without it (as a
/// demo from before embedding kinds), so it is computed from the bottleneck and cached.
#[test]
fn retrieval_picks_the_same_class_demo_of_a_small_fixed_set() {
    use evaluation::tabletop::{BenchObjects, Role, setup, start};
    use sim::teacher::{self, TeacherParams};
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let config = repo.join("dinobot.toml");
    let scene_path = dinobot::showcase::scene_path(&config).unwrap();
    let base: toml::Table = toml::from_str(&std::fs::read_to_string(&scene_path).unwrap()).unwrap();
    let control = control_proc::config::load(&config).unwrap();
    // The file's first three classes (apple, pear, mug): the small fixed set.
    let objects: Vec<_> = BenchObjects::load(&repo.join("bench/tabletop_objects.toml"))
        .unwrap()
        .objects
        .into_iter()
        .take(9)
        .collect();
    let params = TeacherParams::default();
    let store_dir = tempfile::tempdir().unwrap();
    let store = dinobot::memory::DemoStore::open(store_dir.path()).unwrap();
    let trajectory = motion::trajectory::Trajectory {
        samples: vec![motion::trajectory::TrajectorySample {
            t: 0.0,
            twist: [0.0; 6],
            gripper: 0.0,
        }],
    };
    for o in objects.iter().filter(|o| o.role == Role::Train) {
        let mut world = setup::object_world(&base, &scene_path, &control, o).unwrap();
        let pose = world.sim.scene.objects[0].world_pose();
        world
            .reset_arm(&teacher::bottleneck_pose(&pose, &params))
            .unwrap();
        let image = world.capture().unwrap();
        store
            .save(&dinobot::memory::NewDemo {
                task: "grasp",
                object_class: Some(&o.class),
                bottleneck: &image,
                trajectory: &trajectory,
                control_rate_hz: 500.0,
            })
            .unwrap();
    }
    let pcfg = PerceptionConfig::load(&config).unwrap();
    let mut embedder = Embedder::with(pcfg.open_session().unwrap());
    let tag = embedder.perception().unwrap().model_tag();
    let (demos, _) = store.for_task("grasp").unwrap();
    assert_eq!(demos.len(), 6);
    for o in objects.iter().filter(|o| o.role == Role::Unseen) {
        let mut world = setup::object_world(&base, &scene_path, &control, o).unwrap();
        world
            .sim
            .scene
            .set_object_pose(0, 0.07, -0.05, 0.5)
            .unwrap();
        start::coarse_start(&mut world, &params).unwrap().unwrap();
        let live = embedder
            .embed(&world.capture().unwrap(), DEFAULT_KIND)
            .unwrap();
        assert_eq!(live.kind, DEFAULT_KIND, "{}: {:?}", o.name(), live.fallback);
        let with: Vec<(Demo, Turned)> = demos
            .iter()
            .map(|d| {
                let (e, _) = demo_embedding(d, tag, live.kind, &mut embedder).unwrap();
                (d.clone(), e)
            })
            .collect();
        let ranked = rank(&live.values, live.kind, with);
        let got = ranked[0].demo.meta.object_class.as_deref();
        assert_eq!(
            got,
            Some(o.class.as_str()),
            "{} retrieved {got:?}: {:?}",
            o.name(),
            ranked.iter().map(|r| r.score).collect::<Vec<_>>()
        );
    }
    // Computed once, at every turn of the config, then cached under the model, kind and
    // turns.
    let turns = pcfg.retrieval_turns;
    for d in &demos {
        let cached = d.cached_turned(tag, DEFAULT_KIND, turns).unwrap();
        assert_eq!(cached.parts.len(), turns);
        let (_, computed) = demo_embedding(d, tag, DEFAULT_KIND, &mut embedder).unwrap();
        assert!(!computed);
    }
    // Another model's embedding is refused with the fix, not compared.
    let err =
        demo_embedding(&demos[0], tag ^ 1, EmbeddingKind::ObjectCrop, &mut embedder).unwrap_err();
    assert!(matches!(err, RetrievalError::OtherModel { .. }), "{err}");
    assert!(err.to_string().contains("same config"), "{err}");
}

/// The real model on one object: its demo crop turned by the yaw the live object lies at
/// agrees with the live view best, by every kind made of the crop's patches (their turned
/// foreground matches the turned pixels) and by more than the crop as it lay.
#[test]
fn a_demo_crop_turned_by_the_live_yaw_agrees_best() {
    use evaluation::tabletop::{BenchObjects, setup};
    use sim::teacher::{self, TeacherParams};
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let config = repo.join("dinobot.toml");
    let scene_path = dinobot::showcase::scene_path(&config).unwrap();
    let base: toml::Table = toml::from_str(&std::fs::read_to_string(&scene_path).unwrap()).unwrap();
    let control = control_proc::config::load(&config).unwrap();
    // The bench file's first mug: a handle, so no turn of it looks like another.
    let objects = BenchObjects::load(&repo.join("bench/tabletop_objects.toml")).unwrap();
    let mug = objects.objects.iter().find(|o| o.class == "mug").unwrap();
    let mut world = setup::object_world(&base, &scene_path, &control, mug).unwrap();
    let params = TeacherParams::default();
    let pose = world.sim.scene.objects[0].world_pose();
    world
        .reset_arm(&teacher::bottleneck_pose(&pose, &params))
        .unwrap();
    let demo = world.capture().unwrap();
    world
        .sim
        .scene
        .set_object_pose(0, 0.0, 0.0, 60f64.to_radians())
        .unwrap();
    let live = world.capture().unwrap();
    let pcfg = PerceptionConfig::load(&config).unwrap();
    let mut perception = pcfg.open_session().unwrap();
    let kinds = [EmbeddingKind::ObjectPatches, EmbeddingKind::ObjectPatchSet];
    let turned = dinobot::retrieval::embed_turned(&mut perception, &demo, &kinds, 12).unwrap();
    let mut best_turns = Vec::new();
    for (kind, t) in kinds.iter().zip(&turned) {
        assert_eq!(
            (t.kind, t.fallback, t.turned.parts.len()),
            (*kind, None, 12)
        );
        let live = dinobot::retrieval::embed_image(&mut perception, &live, *kind).unwrap();
        let scores: Vec<f32> = (t.turned.parts.iter())
            .map(|p| perception_proc::object_crop::similarity(*kind, &live.values, p))
            .collect();
        let best = (0..scores.len())
            .max_by(|&a, &b| scores[a].total_cmp(&scores[b]))
            .unwrap();
        // 60° one way or the other, as the camera is mounted.
        assert!([2, 10].contains(&best), "{kind:?}: {scores:?}");
        assert!(scores[best] > scores[0] + 0.01, "{kind:?}: {scores:?}");
        best_turns.push(best);
    }
    assert_eq!(best_turns[0], best_turns[1]);
}
