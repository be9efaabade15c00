//! Demonstrations and trials of both methods, over the in-process [`Rig`]; the protocol
//! that runs them is in `protocol`.

use super::clutter::{self, Episode};
use super::frame;
use super::objects::{BenchObject, Role};
use super::report::{Method, Trial};
use super::rig::{self, Motion, Rig};
use super::setup::*;
use super::start;
use super::vinn::{self, Vinn};
use super::{Options, TabletopError};
use control_proc::Settings as ControlSettings;
use dinobot::memory::{Demo, DemoStore, NewDemo};
use dinobot::retrieval;
use indicatif::ProgressBar;
use nalgebra::Isometry3;
use perception_proc::object_crop::Embedded;
use perception_proc::pacing::{Pacing, PacingConfig};
use perception_proc::pipeline::{Bottleneck, Perception, view_of};
use perception_proc::turns::Turned;
use rand::{SeedableRng, rngs::StdRng};
use shm_types::RgbdImage;
use shm_types::{AlignmentEstimate, EmbeddingKind, JobState, Pose};
use sim::scene::SceneObject;
use sim::teacher::{self, Skill, TeacherParams};
use std::time::Instant;

/// One training demo as DINOBot keeps it.
pub(super) struct DinoDemo {
    demo: Demo,
    object: usize,
    class: String,
    bottleneck: Bottleneck,
    object_pose: Isometry3<f64>,
    /// The drawn object's own frame at the demo (`frame`): the ground truth's reference.
    frame: Isometry3<f64>,
    /// The demo's grasp relative to `frame`.
    grasp_relative: Isometry3<f64>,
}

/// Everything the trials share.
pub(super) struct Bench<'a> {
    pub(super) opts: &'a Options,
    pub(super) objects: Vec<BenchObject>,
    pub(super) base_scene: toml::Table,
    pub(super) scene_path: std::path::PathBuf,
    pub(super) control: ControlSettings,
    pub(super) perception: Perception,
    /// Which frames a servo perceives (`[perception] pacing`).
    pub(super) pacing: PacingConfig,
    /// The retrieval embedding (`[perception] embedding`, as `supervisor task` ranks by).
    pub(super) kind: EmbeddingKind,
    /// Turns of a demo's crop retrieval compares at (`[perception] retrieval_turns`).
    pub(super) retrieval_turns: usize,
    pub(super) params: TeacherParams,
    /// Every object of the split as its own world holds it: distractors are drawn from these.
    pub(super) pieces: Vec<SceneObject>,
    pub(super) perception_ms: Vec<f64>,
    pub(super) bar: ProgressBar,
}

impl Bench<'_> {
    /// A bench like this one with its own model session, for a second lane.
    pub(super) fn beside(&self, perception: Perception) -> Self {
        Bench {
            objects: self.objects.clone(),
            base_scene: self.base_scene.clone(),
            scene_path: self.scene_path.clone(),
            control: self.control.clone(),
            pieces: self.pieces.clone(),
            perception,
            perception_ms: Vec::new(),
            bar: self.bar.clone(),
            ..*self
        }
    }

    /// A scene with the base scene's table, camera and arm and only bench object `i`.
    pub(super) fn world_for(&self, i: usize) -> Result<Rig, TabletopError> {
        object_world(
            &self.base_scene,
            &self.scene_path,
            &self.control,
            &self.objects[i],
        )
    }

    /// Object position uniform in the area around the table centre, yaw uniform in range
    /// around the demo's (0).
    fn sample_pose(&self, rng: &mut StdRng) -> (f64, f64, f64) {
        sample_pose(rng, self.opts)
    }

    /// Sets up `world` for `episode` of object `i`: the object at `(x, y, yaw_deg)`, the
    /// episode's distractors around it and its sensor noise (the run's condition). Returns
    /// the object's pose.
    fn place(
        &self,
        world: &mut Rig,
        i: usize,
        (x, y, yaw_deg): (f64, f64, f64),
        episode: Episode,
    ) -> Result<Isometry3<f64>, TabletopError> {
        place_object(world, (x, y, yaw_deg))?;
        let seed = episode.seed(self.opts.seed, i);
        clutter::set_table(
            world,
            &self.pieces,
            self.opts.condition,
            self.opts.area_m,
            seed,
        )?;
        Ok(world.sim.scene.objects[0].world_pose())
    }

    /// The trial start ([`start`]): over the overview's blob, or with several, over the one
    /// whose wrist view is most like a training demo's bottleneck. False when nothing is
    /// located or the arm gets nowhere.
    fn start(&mut self, world: &mut Rig, demos: &[DinoDemo]) -> Result<bool, TabletopError> {
        let params = self.params;
        // Which blob is the object: by the embedding perception publishes (a patch set's
        // mean), as perception picks the live object among several, against the demos at
        // their turns. A patch set ranks the demos better but also finds more in a
        // distractor (dev split: 11 starts over one in 72 trials against 4); turned demos
        // start over a distractor about as often as unturned ones (README).
        let kind = self.kind.published();
        // A view that fell back to the whole frame has no score: it is looked at wider.
        let start = start::start_most_like(world, &params, |image| {
            let live = retrieval::embed_image(&mut self.perception, image, kind).ok()?;
            (live.kind == kind).then(|| self.best_similarity(&live, demos))
        })?;
        Ok(start.is_some())
    }

    /// The highest similarity of `live` to a demo's bottleneck embedding of its kind, at
    /// the demo's best turn.
    fn best_similarity(&mut self, live: &Embedded, demos: &[DinoDemo]) -> f32 {
        demos
            .iter()
            .filter_map(|d| self.demo_turned(d, live.kind))
            .map(|e| e.similarity(live.kind, &live.values))
            .fold(f32::MIN, f32::max)
    }

    /// The demonstrator's start for VINN's demos: over the overview's blob nearest the
    /// object (the teacher knows which object it demonstrates, as its script does).
    fn teacher_start(
        &self,
        world: &mut Rig,
        object_pose: &Isometry3<f64>,
    ) -> Result<bool, TabletopError> {
        let at = object_pose.translation.vector;
        let starts = start::start_poses(world, &self.params)?;
        let nearest = starts.into_iter().min_by(|a, b| {
            let d = |p: &Isometry3<f64>| (p.translation.vector - at).xy().norm();
            d(a).total_cmp(&d(b))
        });
        Ok(nearest.is_some_and(|pose| world.go_to(pose, None) == JobState::Done))
    }

    /// `demo`'s bottleneck embedding of `kind` at the bench's turns of its crop, as
    /// `supervisor task` ranks demos by: cached, or computed from its bottleneck (with the
    /// other kind the trials ask for, retrieval's or the start's, in the same crop passes).
    fn demo_turned(&mut self, demo: &DinoDemo, kind: EmbeddingKind) -> Option<Turned> {
        let (tag, turns) = (self.perception.model_tag(), self.retrieval_turns);
        if let Some(e) = demo.demo.cached_turned(tag, kind, turns) {
            return Some(e);
        }
        let mut kinds = vec![kind];
        for k in [self.kind, self.kind.published()] {
            if !kinds.contains(&k) {
                kinds.push(k);
            }
        }
        let image = &demo.bottleneck.image;
        let all = retrieval::embed_turned(&mut self.perception, image, &kinds, turns).ok()?;
        for (k, e) in kinds.iter().zip(&all) {
            demo.demo.cache_turned(tag, *k, turns, &e.turned).ok()?;
        }
        all.into_iter().next().map(|e| e.turned)
    }

    /// The drawn object's frame of bench object `i` where `world` has it now.
    fn frame_of(&self, world: &Rig, i: usize) -> Isometry3<f64> {
        frame::object_frame(&world.sim.scene.objects[0], &self.objects[i])
    }

    /// The retrieval embedding both methods use (`[perception] embedding`, as `supervisor
    /// task` ranks by); None when the model failed on the image.
    fn perceive_embedding(&mut self, image: &RgbdImage) -> Option<Embedded> {
        retrieval::embed_image(&mut self.perception, image, self.kind).ok()
    }

    /// The teacher's demo at the area centre, yaw 0: bottleneck image, features, the
    /// recorded motion (stored in the memory buffer) and the ground-truth grasp.
    pub(super) fn record_dino_demo(
        &mut self,
        world: &mut Rig,
        i: usize,
        store: &DemoStore,
    ) -> Result<DinoDemo, TabletopError> {
        let object_pose = self.place(world, i, (0.0, 0.0, 0.0), Episode::Demo)?;
        let bottleneck_pose = teacher::bottleneck_pose(&object_pose, &self.params);
        world.reset_arm(&bottleneck_pose)?;
        let image = world.capture()?;
        let embedded = self.perceive_embedding(&image).ok_or_else(|| {
            TabletopError::Invalid("the model gave no embedding for a bottleneck".into())
        })?;
        let mut motion = Motion::default();
        let state = self.teach(world, &object_pose, &mut motion)?;
        let frame = self.frame_of(world, i);
        let grasp_relative = teacher::object_relative_pose(&frame, motion.gripper.closed_at)
            .filter(|_| state == JobState::Done)
            .ok_or_else(|| {
                TabletopError::Invalid(format!(
                    "the teacher's grasp on {} ended {state:?} without closing the gripper",
                    self.objects[i].name()
                ))
            })?;
        let o = &self.objects[i];
        let demo = store.save(&NewDemo {
            task: TASK,
            object_class: Some(&o.class),
            bottleneck: &image,
            trajectory: &rig::trajectory(&motion),
            control_rate_hz: self.control.control.rate_hz,
        })?;
        demo.cache_embedding(self.perception.model_tag(), embedded.kind, &embedded.values)?;
        let bottleneck = self.perception.bottleneck_from_image(image)?;
        Ok(DinoDemo {
            demo,
            object: i,
            class: o.class.clone(),
            bottleneck,
            object_pose,
            frame,
            grasp_relative,
        })
    }

    fn teach(
        &self,
        world: &mut Rig,
        object_pose: &Isometry3<f64>,
        motion: &mut Motion,
    ) -> Result<JobState, TabletopError> {
        teach(world, &self.params, object_pose, motion)
    }

    pub(super) fn dinobot_trial(
        &mut self,
        world: &mut Rig,
        (i, n): (usize, usize),
        pose: (f64, f64, f64),
        demos: &[DinoDemo],
    ) -> Result<Trial, TabletopError> {
        self.place(world, i, pose, Episode::Trial(n))?;
        let live_frame = self.frame_of(world, i);
        let mut trial = Trial::pending(Method::Dinobot, i);
        if !self.start(world, demos)? {
            trial.outcome = "object not located in the overview".into();
            return Ok(trial);
        }
        // Retrieval: the live view against every training demo's bottleneck embedding.
        let live = world.capture()?;
        let Some(embedded) = self.perceive_embedding(&live) else {
            trial.outcome = "no embedding for the live view".into();
            return Ok(trial);
        };
        let candidates: Vec<(Demo, Turned)> = demos
            .iter()
            .filter_map(|d| Some((d.demo.clone(), self.demo_turned(d, embedded.kind)?)))
            .collect();
        let ranked = retrieval::rank(&embedded.values, embedded.kind, candidates);
        let Some(best) = ranked.first() else {
            trial.outcome = "no demo with an embedding".into();
            return Ok(trial);
        };
        let Some(demo) = demos.iter().find(|d| d.demo.meta.id == best.demo.meta.id) else {
            trial.outcome = "retrieved an unknown demo".into();
            return Ok(trial);
        };
        trial.retrieval_correct = Some(demo.class == self.objects[i].class);
        trial.retrieved_class = Some(demo.class.clone());

        // Alignment: servo on estimates from rendered frames, perception latency modelled.
        let servo_start = world.sim.now_ns();
        let goal = 1000 + demo.object as u64;
        world.start_servo(goal, self.opts.dof);
        // As perception does on a new goal: nothing remembered from the last trial's servo.
        self.perception.forget();
        let mut pacing = Pacing::new(self.pacing);
        while world.wait_for_view(&pacing) {
            let captured_ns = world.sim.now_ns();
            let image = world.capture()?;
            let t = Instant::now();
            let out = self.perception.step(
                Some(&demo.bottleneck),
                &view_of(&image),
                image.world_from_camera.as_ref(),
            );
            let took = t.elapsed().as_secs_f64();
            self.perception_ms.push(took * 1e3);
            world.advance(self.opts.latency_s.unwrap_or(took), None);
            world.deliver_estimate(estimate(&out.alignment, goal, &image), captured_ns);
            let latency = self.opts.latency_s;
            world.paced(
                &mut pacing,
                (&image, &out),
                latency,
                self.perception.next_passes(),
            );
        }
        let servo_state = world.job().state;
        trial.iterations = world.job().steps;
        trial.servo_time_s = (world.sim.now_ns() - servo_start) as f64 * 1e-9;
        // Where the demo's bottleneck is relative to the drawn object, on the live object
        // (the nearest of its symmetric poses).
        let relative =
            demo.frame.inverse() * teacher::bottleneck_pose(&demo.object_pose, &self.params);
        let symmetry = self.objects[i].symmetry;
        let ee = world.sim.ee_pose();
        let (t_err, r_err) = frame::nearest_pose_error(&live_frame, symmetry, &relative, &ee);
        trial.align_error_mm = Some(t_err * 1e3);
        trial.align_error_deg = Some(r_err.to_degrees());
        if !servo_state.went_through() {
            world.halt();
            trial.outcome = format!("servo {servo_state:?}");
            return Ok(trial);
        }
        trial.settled = servo_state == JobState::Settled;
        trial.claimed = servo_state == JobState::Done;
        // Replay the retrieved demo's recorded motion.
        let mut motion = Motion::default();
        let replay = world.replay(&demo.demo.trajectory_path(), Some(&mut motion))?;
        trial.outcome = format!("replay {replay:?}");
        trial.grasped_distractor = grasped_distractor(world, motion.gripper.closed_at);
        self.judge(
            &mut trial,
            &live_frame,
            motion.gripper.closed_at,
            replay,
            demos,
            Some(demo.object),
        );
        Ok(trial)
    }

    /// Success from ground truth: the tool pose relative to the drawn object's frame when
    /// the gripper closed, against a demo grasp of the object's class (see [`reference_demo`]).
    fn judge(
        &self,
        trial: &mut Trial,
        live_frame: &Isometry3<f64>,
        ee_at_close: Option<Isometry3<f64>>,
        state: JobState,
        demos: &[DinoDemo],
        retrieved: Option<usize>,
    ) {
        let object = &self.objects[trial.object];
        let class = &object.class;
        let classes: Vec<(usize, &str)> =
            demos.iter().map(|d| (d.object, d.class.as_str())).collect();
        if let Some(k) = reference_demo(&classes, trial.object, class, retrieved) {
            judge_trial(
                trial,
                &demos[k].grasp_relative,
                (live_frame, object.symmetry),
                object.tolerance(Skill::Grasp.tolerance()),
                ee_at_close,
                state,
            );
        }
    }

    /// VINN's memory: for each training object, `vinn_demos` teacher demos from random object
    /// poses, each starting where a trial starts (after the coarse move) and going to the
    /// bottleneck then through the task; frames embedded every `vinn_period_s`.
    pub(super) fn record_vinn_demos(&mut self, worlds: &mut [Rig]) -> Result<Vinn, TabletopError> {
        let mut memory = Vinn::new();
        let mut rng = StdRng::seed_from_u64(self.opts.seed ^ 0x5649_4e4e);
        let train: Vec<usize> = (0..self.objects.len())
            .filter(|&i| self.objects[i].role == Role::Train)
            .collect();
        for i in train {
            for n in 0..self.opts.vinn_demos {
                self.bar.set_message(format!(
                    "VINN demo {}/{} on {}",
                    n + 1,
                    self.opts.vinn_demos,
                    self.objects[i].name()
                ));
                let world = &mut worlds[i];
                let pose = self.sample_pose(&mut rng);
                let object_pose = self.place(world, i, pose, Episode::VinnDemo(n))?;
                if !self.teacher_start(world, &object_pose)? {
                    self.bar.inc(1);
                    continue;
                }
                world.record_frames(self.opts.vinn_period_s);
                let mut motion = Motion::default();
                let to_bottleneck = teacher::bottleneck_pose(&object_pose, &self.params);
                let approach = world.go_to(to_bottleneck, Some(&mut motion));
                // One motion for approach and task, so frame indices stay in step with it.
                let state = if approach == JobState::Done {
                    self.teach(world, &object_pose, &mut motion)?
                } else {
                    approach
                };
                let frames = world.take_frames();
                if state == JobState::Done {
                    let cut = lift_start(&motion.samples);
                    let frames: Vec<_> = frames.into_iter().filter(|f| f.1 < cut).collect();
                    for (k, (image, at)) in frames.iter().enumerate() {
                        let end = frames.get(k + 1).map_or(motion.samples.len(), |f| f.1);
                        let Some(embedded) = self.perceive_embedding(image) else {
                            continue;
                        };
                        let (twist, gripper) = mean_action(&motion.samples[(*at).min(end)..end]);
                        memory.push(vinn::Frame {
                            embedding: embedded.values,
                            kind: embedded.kind,
                            twist,
                            gripper,
                        });
                    }
                }
                self.bar.inc(1);
            }
        }
        if memory.is_empty() {
            return Err(TabletopError::Invalid(
                "VINN has no usable demonstration frame (every VINN demo failed)".into(),
            ));
        }
        Ok(memory)
    }

    pub(super) fn vinn_trial(
        &mut self,
        world: &mut Rig,
        (i, n): (usize, usize),
        pose: (f64, f64, f64),
        memory: &Vinn,
        demos: &[DinoDemo],
    ) -> Result<Trial, TabletopError> {
        self.place(world, i, pose, Episode::Trial(n))?;
        let live_frame = self.frame_of(world, i);
        let mut trial = Trial::pending(Method::Vinn, i);
        if !self.start(world, demos)? {
            trial.outcome = "object not located in the overview".into();
            return Ok(trial);
        }
        // As long as the longest VINN demo plus a margin: VINN has no stop signal of its own.
        let horizon_s = 1.5 * (self.vinn_horizon_s());
        let start = world.sim.now_ns();
        let end = start + (horizon_s * 1e9) as u64;
        world.start_velocity();
        let mut motion = Motion::default();
        let mut action = ([0.0; 6], 0.0f32);
        let period_ns = (self.opts.vinn_period_s * 1e9) as u64;
        while world.sim.now_ns() < end {
            let query_at = world.sim.now_ns();
            let image = world.capture()?;
            let t = Instant::now();
            let live = self.perceive_embedding(&image);
            let took_ns = (t.elapsed().as_secs_f64() * 1e9) as u64;
            trial.iterations += 1;
            // The previous action is held (streamed) while perception works on this frame.
            while world.sim.now_ns() < query_at + took_ns {
                world.send_twist(&action.0, action.1);
                world.tick(Some(&mut motion));
            }
            action = match live.and_then(|e| memory.act(&e.values, e.kind, self.opts.vinn_k)) {
                Some(a) => (a.twist, a.gripper),
                // Unsure: zero velocity, gripper as it was.
                None => ([0.0; 6], action.1),
            };
            while world.sim.now_ns() < (query_at + period_ns).max(query_at + took_ns) {
                world.send_twist(&action.0, action.1);
                world.tick(Some(&mut motion));
            }
        }
        world.halt();
        world.advance(0.5, Some(&mut motion));
        trial.servo_time_s = (world.sim.now_ns() - start) as f64 * 1e-9;
        trial.outcome = "policy ran its horizon".into();
        trial.grasped_distractor = grasped_distractor(world, motion.gripper.closed_at);
        self.judge(
            &mut trial,
            &live_frame,
            motion.gripper.closed_at,
            JobState::Done,
            demos,
            None,
        );
        Ok(trial)
    }

    /// The teacher's approach and task take about this long (the script plus a typical
    /// approach of 2 s).
    fn vinn_horizon_s(&self) -> f64 {
        let script = teacher::script(Skill::Grasp, 0.03, &self.params);
        script.duration() + 2.0
    }
}

/// Puts `world`'s object (index 0) at `(x, y, yaw_deg)` and returns its pose.
pub(super) fn place_object(
    world: &mut Rig,
    (x, y, yaw_deg): (f64, f64, f64),
) -> Result<Isometry3<f64>, TabletopError> {
    world
        .sim
        .scene
        .set_object_pose(0, x, y, yaw_deg.to_radians())?;
    Ok(world.sim.scene.objects[0].world_pose())
}

/// Whether the gripper closed over a distractor rather than the object (ground truth).
fn grasped_distractor(world: &Rig, closed_at: Option<Isometry3<f64>>) -> bool {
    closed_at.is_some_and(|ee| {
        let t = ee.translation.vector;
        sim::clutter::on_distractor(&world.sim.scene.objects, [t.x, t.y])
    })
}

/// Index of the first sample that lifts with the gripper closed (the samples' length when
/// none does). The simulator does not carry a grasped object, so on the way up the wrist sees
/// exactly what it saw on the way down: frames of the lift would teach VINN "close and go up"
/// for the descent's views. VINN's memory therefore ends at the grasp, which is where the
/// task is judged.
fn lift_start(samples: &[motion::TrajectorySample]) -> usize {
    samples
        .iter()
        .position(|s| s.gripper > 0.5 && s.twist[2] < -1e-4)
        .unwrap_or(samples.len())
}

/// Mean twist and gripper of a run of samples (zero for none).
fn mean_action(samples: &[motion::TrajectorySample]) -> ([f64; 6], f32) {
    if samples.is_empty() {
        return ([0.0; 6], 0.0);
    }
    let n = samples.len() as f64;
    let mut twist = [0.0; 6];
    let mut gripper = 0.0;
    for s in samples {
        for (t, v) in twist.iter_mut().zip(s.twist) {
            *t += v / n;
        }
        gripper += f64::from(s.gripper) / n;
    }
    (twist, gripper as f32)
}

/// The estimate perception would publish for this result (as perception_proc does).
pub(crate) fn estimate(
    alignment: &Result<
        perception_proc::align::Alignment,
        perception_proc::pipeline::PerceptionError,
    >,
    goal_id: u64,
    image: &RgbdImage,
) -> AlignmentEstimate {
    AlignmentEstimate {
        goal_id,
        world_from_camera: image
            .world_from_camera
            .map(Pose::from)
            .unwrap_or(Pose::IDENTITY),
        ..perception_proc::align::estimate_of(alignment.as_ref().map_err(|e| e.status()))
    }
}

#[cfg(test)]
#[path = "trials_tests.rs"]
mod tests;
