//! The tabletop trials' tests: judging, teaching and the estimate handed to control.

use super::*;
use crate::tabletop::{BenchObject, BenchObjects, Symmetry};
use dinobot::showcase;
use nalgebra::{UnitQuaternion, Vector3};
use perception_proc::pipeline::Bottleneck;
use shm_types::RgbdImage;
use sim::Scene;
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn empty_trial() -> Trial {
    Trial {
        success: true,
        ..Trial::pending(Method::Dinobot, 0)
    }
}

/// The demo's own motion replayed from the right start succeeds; from a start 3 cm off
/// (the object moved, the arm not aligned) or rotated 8 degrees it fails: the judgement
/// looks at where the simulated arm really closed the gripper.
#[test]
fn success_is_judged_from_the_simulated_grasp() {
    let scene_path = repo().join("scenes/tabletop.toml");
    let text = std::fs::read_to_string(&scene_path).unwrap();
    let scene = Scene::load(&scene_path).unwrap();
    let arm = control_proc::config::parse_arm(&scene_path, &text).unwrap();
    let mut world = Rig::new(scene, &arm, &control_proc::ControlConfig::default()).unwrap();
    let params = TeacherParams::default();
    let demo_pose = place_object(&mut world, (0.0, 0.0, 0.0)).unwrap();
    world
        .reset_arm(&teacher::bottleneck_pose(&demo_pose, &params))
        .unwrap();
    let mut motion = Motion::default();
    assert_eq!(
        teach(&mut world, &params, &demo_pose, &mut motion).unwrap(),
        JobState::Done
    );
    let want = teacher::object_relative_pose(&demo_pose, motion.gripper.closed_at).unwrap();
    let traj = tempfile::NamedTempFile::new().unwrap();
    rig::trajectory(&motion).save(traj.path()).unwrap();

    let mut run = |object: (f64, f64, f64), start_of: (f64, f64, f64), symmetry: Symmetry| {
        let live = place_object(&mut world, object).unwrap();
        let start = Isometry3::new(
            Vector3::new(start_of.0, start_of.1, live.translation.z),
            Vector3::z() * start_of.2.to_radians(),
        );
        world
            .reset_arm(&teacher::bottleneck_pose(&start, &params))
            .unwrap();
        let mut m = Motion::default();
        let state = world.replay(traj.path(), Some(&mut m)).unwrap();
        let mut t = empty_trial();
        let tolerance = Skill::Grasp.tolerance();
        judge_trial(
            &mut t,
            &want,
            (&live, symmetry),
            tolerance,
            m.gripper.closed_at,
            state,
        );
        t
    };
    let right = run((0.1, -0.05, 20.0), (0.1, -0.05, 20.0), Symmetry::None);
    assert!(right.success, "{right:?}");
    assert!(right.grasp_error_mm.unwrap() < 1.0);
    let shifted = run((0.1, -0.05, 20.0), (0.13, -0.05, 20.0), Symmetry::None);
    assert!(!shifted.success, "{shifted:?}");
    assert!(
        (shifted.grasp_error_mm.unwrap() - 30.0).abs() < 2.0,
        "{shifted:?}"
    );
    let turned = run((0.1, -0.05, 20.0), (0.1, -0.05, 28.0), Symmetry::None);
    assert!(!turned.success, "{turned:?}");
    assert!(
        (turned.grasp_error_deg.unwrap() - 8.0).abs() < 0.5,
        "{turned:?}"
    );
    // Symmetry: the nearest symmetric pose judges. A round object's yaw does not count, an
    // n-fold one's counts modulo 360/n; a shift counts under every symmetry.
    let round = run((0.1, -0.05, 20.0), (0.1, -0.05, 28.0), Symmetry::Continuous);
    assert!(
        round.success && round.grasp_error_deg.unwrap() < 0.1,
        "{round:?}"
    );
    let half_turn = run((0.1, -0.05, 20.0), (0.1, -0.05, 200.0), Symmetry::Fold(2));
    assert!(half_turn.success, "{half_turn:?}");
    let half_turn_plain = run((0.1, -0.05, 20.0), (0.1, -0.05, 200.0), Symmetry::None);
    assert!(!half_turn_plain.success, "{half_turn_plain:?}");
    let quarter = run((0.1, -0.05, 20.0), (0.1, -0.05, 110.0), Symmetry::Fold(2));
    assert!(!quarter.success, "{quarter:?}");
    let round_shifted = run(
        (0.1, -0.05, 20.0),
        (0.13, -0.05, 20.0),
        Symmetry::Continuous,
    );
    assert!(!round_shifted.success, "{round_shifted:?}");
    // A gripper that never closed is a failure, whatever the state.
    let mut never = empty_trial();
    let tolerance = Skill::Grasp.tolerance();
    let frame = (&demo_pose, Symmetry::None);
    judge_trial(&mut never, &want, frame, tolerance, None, JobState::Done);
    assert!(!never.success && never.outcome.contains("never closed"));
}

/// What the at-truth diagnoses share: the default config's scene, control and a session.
struct AtTruth {
    base: toml::Table,
    scene_path: PathBuf,
    control: control_proc::Settings,
    perception: perception_proc::pipeline::Perception,
    params: TeacherParams,
}

impl AtTruth {
    fn open() -> Self {
        let config = repo().join("dinobot.toml");
        let scene_path = showcase::scene_path(&config).unwrap();
        let text = std::fs::read_to_string(&scene_path).unwrap();
        let pcfg = perception_proc::config::PerceptionConfig::load(&config).unwrap();
        Self {
            base: toml::from_str(&text).unwrap(),
            control: control_proc::config::load(&config).unwrap(),
            perception: pcfg.open_session().unwrap(),
            scene_path,
            params: TeacherParams::default(),
        }
    }

    fn world(&self, o: &BenchObject) -> Rig {
        object_world(&self.base, &self.scene_path, &self.control, o).unwrap()
    }

    /// `t`'s demo at the table centre: its object frame, the bottleneck camera pose and the
    /// bottleneck.
    fn demo(&mut self, t: &BenchObject) -> (Isometry3<f64>, Isometry3<f64>, Bottleneck) {
        let mut wt = self.world(t);
        let card_t = place_object(&mut wt, (0.0, 0.0, 0.0)).unwrap();
        let frame_t = frame::object_frame(&wt.sim.scene.objects[0], t);
        let cam_pose = teacher::bottleneck_pose(&card_t, &self.params);
        wt.reset_arm(&cam_pose).unwrap();
        let b = self
            .perception
            .bottleneck_from_image(wt.capture().unwrap())
            .unwrap();
        (frame_t, cam_pose, b)
    }

    /// `u` placed with its frame on `frame_t` turned by `turn_deg`, seen from `cam_pose`.
    fn live(
        &self,
        u: &BenchObject,
        frame_t: &Isometry3<f64>,
        turn_deg: f64,
        cam_pose: &Isometry3<f64>,
    ) -> RgbdImage {
        let mut wu = self.world(u);
        place_object(&mut wu, (0.0, 0.0, 0.0)).unwrap();
        let offset = frame::object_frame(&wu.sim.scene.objects[0], u);
        let spun = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn_deg.to_radians());
        let want = Isometry3::from_parts(frame_t.translation, spun * frame_t.rotation);
        let card = want * offset.inverse();
        let yaw = card.rotation.euler_angles().2.to_degrees();
        place_object(&mut wu, (card.translation.x, card.translation.y, yaw)).unwrap();
        wu.reset_arm(cam_pose).unwrap();
        wu.capture().unwrap()
    }
}

/// Diagnosis (`cargo test -p supervisor --release bias_at_truth -- --ignored
/// --nocapture`): with the live object's frame exactly where the demo object's was and the
/// arm at the demo's bottleneck pose, the alignment should report no motion; what it
/// reports instead, per highest stage, is the bias the closed loop settles on.
#[test]
#[ignore]
fn bias_at_truth() {
    let mut at = AtTruth::open();
    let objects = BenchObjects::load(&repo().join("bench/tabletop_objects.toml"))
        .unwrap()
        .objects;
    let only = std::env::var("BIAS_ONLY").ok();
    let split = match std::env::var("BIAS_SPLIT").as_deref() {
        Ok("test") => crate::tabletop::Split::Test,
        _ => crate::tabletop::Split::Dev,
    };
    let cues = std::env::var("BIAS_CUES").as_deref() != Ok("off");
    let turns: Vec<f64> = match std::env::var("BIAS_TURNS") {
        Ok(list) => list.split(',').map(|t| t.trim().parse().unwrap()).collect(),
        Err(_) => vec![0.0, 10.0, -10.0, 20.0],
    };
    for (ti, t) in objects.iter().enumerate() {
        if t.role != Role::Train || t.split != split {
            continue;
        }
        let (frame_t, cam_pose, b) = at.demo(t);
        for (ui, u) in objects.iter().enumerate() {
            if u.class != t.class || ui == ti {
                continue;
            }
            if only.as_deref().is_some_and(|n| !u.name().contains(n)) {
                continue;
            }
            for &turn in &turns {
                let live = at.live(u, &frame_t, turn, &cam_pose);
                let wfc = live.world_from_camera.unwrap();
                let centre = wfc.inverse() * nalgebra::Point3::from(frame_t.translation.vector);
                let vertical = wfc.rotation.inverse() * Vector3::z();
                let mut line = format!("{} -> {} turned {turn}:", u.name(), t.name());
                for (stage, shape) in [(0u8, false), (1, false), (2, false), (3, true)] {
                    at.perception.refine.max_stage = stage;
                    at.perception.shape_cue = shape && cues;
                    let out = at.perception.step(Some(&b), &view_of(&live), Some(&wfc));
                    match out.alignment {
                        Ok(a) => {
                            let moved = (a.camera_delta * centre - centre).norm() * 1e3;
                            let turned = a
                                .camera_delta
                                .rotation
                                .scaled_axis()
                                .dot(&vertical)
                                .to_degrees();
                            line += &format!(
                                "  s{stage}{}->{} {moved:.1}mm {turned:.1}deg",
                                if shape { "+cues" } else { "" },
                                a.stage
                            );
                            if let Some(c) = a.shape
                                && let Some(t) = c.turn
                            {
                                line += &format!(" [{t:?}]");
                            }
                            if shape {
                                line += &format!(
                                    " conf {:.2} inl {}/{}",
                                    a.confidence(),
                                    a.inliers,
                                    a.pairs.len()
                                );
                                if let Some(d) = &a.dense {
                                    line += &format!(
                                        " agree {:.3} eig {:.4} n {}",
                                        d.agreement, d.min_eigen, d.samples
                                    );
                                }
                            }
                        }
                        Err(e) => line += &format!("  s{stage} err {e}"),
                    }
                }
                at.perception.refine.max_stage = 3;
                at.perception.shape_cue = true;
                eprintln!("{line}");
            }
        }
    }
}

#[test]
fn trials_are_judged_against_the_right_demo() {
    let demos = [(0, "apple"), (1, "apple"), (3, "pear")];
    // A training object: its own demo, whatever was retrieved.
    assert_eq!(reference_demo(&demos, 1, "apple", Some(0)), Some(1));
    // Unseen: the retrieved demo when it is of the class ...
    assert_eq!(reference_demo(&demos, 2, "apple", Some(1)), Some(1));
    // ... else (wrong class retrieved, or VINN) the class's first.
    assert_eq!(reference_demo(&demos, 5, "pear", Some(0)), Some(2));
    assert_eq!(reference_demo(&demos, 2, "apple", None), Some(0));
    assert_eq!(reference_demo(&demos, 7, "mug", None), None);
}

/// Settings out of range are refused with the flag's name, before any work.
#[test]
fn options_out_of_range_are_refused() {
    assert!(check_options(&Options::default()).is_ok());
    for (opts, flag) in [
        (
            Options {
                lanes: 0,
                ..Options::default()
            },
            "--lanes",
        ),
        (
            Options {
                lanes: 3,
                ..Options::default()
            },
            "--lanes",
        ),
        (
            Options {
                trials: 0,
                ..Options::default()
            },
            "--trials",
        ),
    ] {
        let e = check_options(&opts).unwrap_err().to_string();
        assert!(e.contains(flag), "{e}");
    }
}

#[test]
fn reset_opens_a_gripper_left_closed() {
    let scene_path = repo().join("scenes/tabletop.toml");
    let text = std::fs::read_to_string(&scene_path).unwrap();
    let arm = control_proc::config::parse_arm(&scene_path, &text).unwrap();
    let scene = Scene::load(&scene_path).unwrap();
    let mut world = Rig::new(scene, &arm, &control_proc::ControlConfig::default()).unwrap();
    let start = world.sim.ee_pose();
    world.start_velocity();
    for _ in 0..500 {
        world.send_twist(&[0.0; 6], 1.0);
        world.tick(None);
    }
    assert!(world.tick(None).1 > 0.5, "the gripper should be closed now");
    world.reset_arm(&start).unwrap();
    assert_eq!(
        world.tick(None).1,
        0.0,
        "reset must leave the gripper commanded open"
    );
}

/// A whole (short) run through the real model: JSON figures in the documented shape.
#[test]
fn smoke_run_reports_in_the_documented_shape() {
    let opts = Options {
        objects: repo().join("bench/tabletop_objects.toml"),
        trials: 1,
        max_objects: Some(1),
        vinn_demos: 1,
        vinn_period_s: 0.4,
        progress: false,
        // The targets' condition: noise and a distractor (of the split's other classes).
        condition: crate::tabletop::conditions::Condition {
            noise: true,
            distractors: 1,
        },
        ..Options::default()
    };
    let report = crate::tabletop::run(&repo().join("dinobot.toml"), &opts).unwrap();
    let json = serde_json::to_value(&report).unwrap();
    assert_eq!(json["settings"]["distractors"], 1);
    assert_eq!(
        json["per_condition"]["both"]["dinobot"]["train"]["trials"],
        1
    );
    assert!(json["dinobot"]["train"]["distractor_grasps"].is_u64());
    for method in ["dinobot", "vinn"] {
        for group in ["train", "unseen"] {
            let g = &json[method][group];
            assert!(g["success_rate"].is_f64(), "{method}.{group}: {g}");
            assert!(g["trials"].is_u64(), "{method}.{group}: {g}");
        }
        assert_eq!(json[method]["train"]["trials"], 1);
    }
    let acc = json["retrieval_accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&acc));
    assert_eq!(report.trials.len(), 2);
    for t in &report.trials {
        // Success only ever comes with a measured grasp inside the tolerance.
        if t.success {
            assert!(t.grasp_error_mm.unwrap() < 10.0 && t.grasp_error_deg.unwrap() < 5.0);
        }
    }
    assert!(report.perception_ms_median.unwrap() > 0.0);
}

/// Diagnosis (`cargo test -p evaluation --lib yaw_check_at_truth -- --ignored --nocapture`,
/// `YAW_SPLIT=test` for the test classes): with another object of the class placed where the
/// demo object's frame was, turned by a known yaw, and the arm at the demo's bottleneck pose,
/// which candidate turn of the live crop agrees best with the bottleneck crop
/// (`perception_proc::yaw_check`), and by what margin. `YAW_FINE=1`: turns of 3° over ±24°
/// around the truth instead of the whole circle (where the agreement peaks on another object
/// of the class against the hand-placed frames).
#[test]
#[ignore]
fn yaw_check_at_truth() {
    use perception_proc::yaw_check;
    let mut at = AtTruth::open();
    let split = match std::env::var("YAW_SPLIT").as_deref() {
        Ok("test") => crate::tabletop::Split::Test,
        _ => crate::tabletop::Split::Dev,
    };
    let objects: Vec<_> = BenchObjects::load(&repo().join("bench/tabletop_objects.toml"))
        .unwrap()
        .objects
        .into_iter()
        .filter(|o| o.split == split)
        .collect();
    let fine_turns = std::env::var("YAW_FINE").is_ok();
    let turns: Vec<f64> = if fine_turns {
        (-8..=8).map(|k| f64::from(k) * 3.0).collect()
    } else {
        (0..12).map(|k| f64::from(k) * 30.0).collect()
    };
    let placed: &[f64] = if fine_turns {
        &[0.0, 10.0]
    } else {
        &[0.0, 60.0, 120.0, 180.0, -90.0]
    };
    let only = std::env::var("YAW_CLASSES").ok();
    for (ti, t) in objects.iter().enumerate() {
        if t.role != Role::Train || only.as_deref().is_some_and(|c| !c.contains(&t.class)) {
            continue;
        }
        let (frame_t, cam_pose, b) = at.demo(t);
        let Some(fine) = b.fine.as_ref() else {
            println!("{}: no crop", t.name());
            continue;
        };
        for (ui, u) in objects.iter().enumerate() {
            if u.class != t.class || (ui != ti && u.role == Role::Train && ui < ti) {
                continue;
            }
            for &turn in placed {
                let live = at.live(u, &frame_t, turn, &cam_pose);
                let size = (live.width as usize, live.height as usize);
                let s = yaw_check::score(
                    at.perception.dino(),
                    fine,
                    &live.rgb,
                    size,
                    fine.features.map,
                    &turns,
                )
                .unwrap();
                let (best, score) = s.best();
                let scores: Vec<String> = s.scores.iter().map(|v| format!("{v:.3}")).collect();
                println!(
                    "{} -> {} turned {turn:>5}: best {best:>5} ({score:.3}), margin(45) {:+.3} [{}]",
                    u.name(),
                    t.name(),
                    s.margin(45.0),
                    scores.join(" ")
                );
            }
        }
    }
}
