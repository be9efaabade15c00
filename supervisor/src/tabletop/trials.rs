//! Demonstrations and trials of both methods, over the in-process [`World`].

use super::frame;
use super::objects::{BenchObject, BenchObjects, Role};
use super::report::{self, Method, Report, Settings, Trial};
use super::vinn::{self, Vinn};
use super::world::{self, Motion, World};
use super::{Options, TabletopError};
use crate::memory::{Demo, DemoStore, NewDemo};
use crate::retrieval;
use crate::showcase;
use crate::teacher::{self, Skill, TeacherParams};
use camera_proc::{RgbdImage, Scene};
use control_proc::Settings as ControlSettings;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use perception_proc::object_crop::Embedded;
use perception_proc::pacing::{Pacing, PacingConfig};
use perception_proc::pipeline::{Bottleneck, Perception, view_of};
use rand::{Rng, SeedableRng, rngs::StdRng};
use shm_types::{AlignmentEstimate, EmbeddingKind, EstimateStatus, JobState, Pose};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The task the protocol teaches.
const TASK: &str = "grasp";
/// Points must stand this far above the table plane to count as the object (m).
const LOCATE_MIN_HEIGHT_M: f64 = 0.01;
/// Fewer object points than this in the overview: the object is not in view.
const LOCATE_MIN_POINTS: usize = 50;
/// The overview camera height above the table (m): a 40 cm area plus a 12 cm object fits in
/// the 43° vertical field of view of the default camera from here.
const OVERVIEW_CAMERA_HEIGHT_M: f64 = 0.68;

/// One training demo as DINOBot keeps it.
struct DinoDemo {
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
struct Bench<'a> {
    opts: &'a Options,
    objects: Vec<BenchObject>,
    base_scene: toml::Table,
    scene_path: std::path::PathBuf,
    control: ControlSettings,
    perception: Perception,
    /// Which frames a servo perceives (`[perception] pacing`).
    pacing: PacingConfig,
    params: TeacherParams,
    perception_ms: Vec<f64>,
    bar: ProgressBar,
}

/// What every tabletop bench starts from: the objects kept, the base scene, control's
/// settings and a perception session.
pub(crate) struct BenchSetup {
    /// The bench object file as read.
    pub(crate) bench_file: BenchObjects,
    /// Its objects, the first `--max-objects` of them (at least one training object).
    pub(crate) objects: Vec<BenchObject>,
    /// The scene file the config names.
    pub(crate) scene_path: PathBuf,
    /// That scene, whose table, camera and arm every trial's world shares.
    pub(crate) base_scene: toml::Table,
    /// Control's settings.
    pub(crate) control: ControlSettings,
    /// Perception's settings...
    pub(crate) pcfg: perception_proc::config::PerceptionConfig,
    /// ...and a session opened with them.
    pub(crate) perception: Perception,
}

impl BenchSetup {
    /// Loads the objects, the scene and the settings of `config_path`, and opens the model.
    pub(crate) fn load(
        config_path: &Path,
        objects_path: &Path,
        max_objects: Option<usize>,
    ) -> Result<Self, TabletopError> {
        let bench_file = BenchObjects::load(objects_path)?;
        let mut objects = bench_file.objects.clone();
        if let Some(n) = max_objects {
            objects.truncate(n);
        }
        if !objects.iter().any(|o| o.role == Role::Train) {
            return Err(TabletopError::Invalid(
                "the objects kept (--max-objects) include no training object".into(),
            ));
        }
        let (base_scene, scene_path) = base_scene(config_path)?;
        let control = control_proc::config::load(config_path)?;
        let pcfg = perception_proc::config::PerceptionConfig::load(config_path)?;
        let perception = Perception::new(pcfg.dino(), pcfg.align())?;
        Ok(Self {
            bench_file,
            objects,
            scene_path,
            base_scene,
            control,
            pcfg,
            perception,
        })
    }
}

/// The config's simulator scene as TOML, with its path (both tabletop benches replace its
/// objects).
pub(crate) fn base_scene(config_path: &Path) -> Result<(toml::Table, PathBuf), TabletopError> {
    let path =
        showcase::scene_path(config_path).map_err(|e| TabletopError::Invalid(format!("{e:#}")))?;
    let text = std::fs::read_to_string(&path).map_err(|e| {
        TabletopError::Invalid(format!("reading the scene {}: {e}", path.display()))
    })?;
    let table = toml::from_str(&text).map_err(|e| {
        TabletopError::Invalid(format!("parsing the scene {}: {e}", path.display()))
    })?;
    Ok((table, path))
}

/// Runs the whole protocol (demos, DINOBot trials, VINN demos and trials) and reports.
pub fn run(config_path: &Path, opts: &Options) -> Result<Report, TabletopError> {
    let t0 = Instant::now();
    let load_average = crate::bench::load_average();
    check_options(opts)?;
    let BenchSetup {
        bench_file,
        objects,
        scene_path,
        base_scene,
        control,
        pcfg,
        perception,
    } = BenchSetup::load(config_path, &opts.objects, opts.max_objects)?;
    let train = objects.iter().filter(|o| o.role == Role::Train).count();
    let vinn_units = if opts.vinn {
        train * opts.vinn_demos + objects.len() * opts.trials
    } else {
        0
    };
    let bar = progress_bar(
        opts.progress,
        (train + objects.len() * opts.trials + vinn_units) as u64,
    );
    let bench = Bench {
        opts,
        objects,
        base_scene,
        scene_path,
        control,
        perception,
        pacing: pcfg.pacing(),
        params: TeacherParams::default(),
        perception_ms: Vec::new(),
        bar,
    };
    let store_dir = tempfile::Builder::new()
        .prefix("dinobot-tabletop-")
        .tempdir()
        .map_err(|e| TabletopError::Invalid(format!("creating a demo folder: {e}")))?;
    let store = DemoStore::open(store_dir.path())?;

    let mut lanes = vec![Lane::of(bench)?];
    if opts.lanes > 1 {
        let second = lanes[0]
            .bench
            .beside(Perception::new(pcfg.dino(), pcfg.align())?);
        lanes.push(Lane::of(second)?);
    }
    let mut demos = Vec::new();
    let train_objects: Vec<usize> = (0..lanes[0].bench.objects.len())
        .filter(|&i| lanes[0].bench.objects[i].role == Role::Train)
        .collect();
    for i in train_objects {
        let Lane { bench, worlds } = &mut lanes[0];
        bench
            .bar
            .set_message(format!("DINOBot demo: {}", bench.objects[i].name()));
        demos.push(bench.record_dino_demo(&mut worlds[i], i, &store)?);
        bench.bar.inc(1);
    }
    let mut rng = StdRng::seed_from_u64(opts.seed);
    let poses: Vec<Vec<(f64, f64, f64)>> = (0..lanes[0].bench.objects.len())
        .map(|_| {
            (0..opts.trials)
                .map(|_| sample_pose(&mut rng, opts))
                .collect()
        })
        .collect();
    let (mut trials, memory) = first_half(&mut lanes, &poses, &demos)?;
    if let Some(memory) = memory {
        trials.extend(vinn_trials(&mut lanes, &poses, &memory, &demos)?);
    }
    let bench = &mut lanes[0].bench;
    bench.bar.finish_and_clear();
    let names: Vec<(String, String, Role)> = bench
        .objects
        .iter()
        .map(|o| (o.name(), o.class.clone(), o.role))
        .collect();
    Ok(Report {
        dinobot: report::method_report(&trials, Method::Dinobot, &names),
        vinn: opts
            .vinn
            .then(|| report::method_report(&trials, Method::Vinn, &names)),
        retrieval_accuracy: report::retrieval_accuracy(&trials),
        settings: Settings {
            objects_file: bench_file.path.display().to_string(),
            trials: opts.trials,
            seed: opts.seed,
            vinn_demos: opts.vinn_demos,
            vinn_k: opts.vinn_k,
            input_size: pcfg.input_size,
            provider: bench.perception.dino().provider().name(),
            start: START.into(),
            tolerance_mm: Skill::Grasp.tolerance().0 * 1e3,
            tolerance_deg: Skill::Grasp.tolerance().1,
        },
        perception_ms_median: report::median(bench.perception_ms.iter().copied()),
        wall_s: t0.elapsed().as_secs_f64(),
        load_average,
        trials,
    })
}

/// One lane of trials: a bench (its own model session) and its worlds, one per object.
struct Lane<'a> {
    bench: Bench<'a>,
    worlds: Vec<World>,
}

impl<'a> Lane<'a> {
    fn of(bench: Bench<'a>) -> Result<Self, TabletopError> {
        let worlds = (0..bench.objects.len())
            .map(|i| bench.world_for(i))
            .collect::<Result<_, _>>()?;
        Ok(Self { bench, worlds })
    }
}

/// The DINOBot trials and, beside them on a second lane, the VINN demos (on the one lane,
/// one after the other). VINN's memory is None without VINN.
fn first_half(
    lanes: &mut [Lane<'_>],
    poses: &[Vec<(f64, f64, f64)>],
    demos: &[DinoDemo],
) -> Result<(Vec<Trial>, Option<Vinn>), TabletopError> {
    let vinn = lanes[0].bench.opts.vinn;
    match lanes {
        [one] => {
            let trials = one.dinobot_trials(poses, demos)?;
            let memory = if vinn {
                Some(one.record_vinn_demos()?)
            } else {
                None
            };
            Ok((trials, memory))
        }
        [a, b, ..] => std::thread::scope(|s| {
            let memory = s.spawn(|| vinn.then(|| b.record_vinn_demos()).transpose());
            let trials = a.dinobot_trials(poses, demos);
            let memory = memory.join().map_err(|_| lane_panicked())?;
            Ok((trials?, memory?))
        }),
        [] => Ok((Vec::new(), None)),
    }
}

/// VINN's trials, the objects dealt out to the lanes in turn, in object order.
fn vinn_trials(
    lanes: &mut [Lane<'_>],
    poses: &[Vec<(f64, f64, f64)>],
    memory: &Vinn,
    demos: &[DinoDemo],
) -> Result<Vec<Trial>, TabletopError> {
    let count = lanes.len();
    let mut trials = std::thread::scope(|s| {
        let running: Vec<_> = lanes
            .iter_mut()
            .enumerate()
            .map(|(k, lane)| {
                s.spawn(move || {
                    let mine = (0..poses.len()).filter(|i| i % count == k);
                    let mut trials = Vec::new();
                    for i in mine {
                        trials.extend(lane.vinn_trials_on(i, &poses[i], memory, demos)?);
                    }
                    Ok::<_, TabletopError>(trials)
                })
            })
            .collect();
        let mut all = Vec::new();
        for lane in running {
            all.extend(lane.join().map_err(|_| lane_panicked())??);
        }
        Ok::<_, TabletopError>(all)
    })?;
    trials.sort_by_key(|t| t.object);
    Ok(trials)
}

fn lane_panicked() -> TabletopError {
    TabletopError::Invalid("a lane of trials panicked (see its message above)".into())
}

impl Lane<'_> {
    fn dinobot_trials(
        &mut self,
        poses: &[Vec<(f64, f64, f64)>],
        demos: &[DinoDemo],
    ) -> Result<Vec<Trial>, TabletopError> {
        let mut trials = Vec::new();
        for (i, world) in self.worlds.iter_mut().enumerate() {
            for (n, pose) in poses[i].iter().enumerate() {
                self.bench.bar.set_message(format!(
                    "DINOBot trial {}/{} on {}",
                    n + 1,
                    poses[i].len(),
                    self.bench.objects[i].name()
                ));
                trials.push(self.bench.dinobot_trial(world, i, *pose, demos)?);
                self.bench.bar.inc(1);
            }
        }
        Ok(trials)
    }

    fn record_vinn_demos(&mut self) -> Result<Vinn, TabletopError> {
        self.bench.record_vinn_demos(&mut self.worlds)
    }

    fn vinn_trials_on(
        &mut self,
        i: usize,
        poses: &[(f64, f64, f64)],
        memory: &Vinn,
        demos: &[DinoDemo],
    ) -> Result<Vec<Trial>, TabletopError> {
        let mut trials = Vec::new();
        for (n, pose) in poses.iter().enumerate() {
            self.bench.bar.set_message(format!(
                "VINN trial {}/{} on {}",
                n + 1,
                poses.len(),
                self.bench.objects[i].name()
            ));
            trials.push(
                self.bench
                    .vinn_trial(&mut self.worlds[i], i, *pose, memory, demos)?,
            );
            self.bench.bar.inc(1);
        }
        Ok(trials)
    }
}

/// How trials start, as printed with the figures.
const START: &str = "arm high above the area centre (whole area in view); one depth image \
    locates the object (points above the table); arm moves to the demo's start height over \
    that point with the demo's tool yaw; then the method runs on wrist images only";

fn check_options(o: &Options) -> Result<(), TabletopError> {
    let bad = |m: &str| Err(TabletopError::Invalid(m.into()));
    if o.trials == 0 {
        return bad("--trials must be at least 1");
    }
    if !(o.area_m.is_finite() && o.area_m > 0.0 && o.area_m <= 0.6) {
        return bad("the area side must be in (0, 0.6] m");
    }
    if !(o.max_yaw_deg.is_finite() && (0.0..=90.0).contains(&o.max_yaw_deg)) {
        return bad("the yaw range must be in [0, 90] degrees");
    }
    if o.dof != 4 && o.dof != 6 {
        return bad("--dof must be 4 or 6");
    }
    if !(1..=2).contains(&o.lanes) {
        return bad("--lanes must be 1 or 2");
    }
    if o.vinn && (o.vinn_demos == 0 || o.vinn_k == 0) {
        return bad("--vinn-demos and --vinn-k must be at least 1 (or pass --no-vinn)");
    }
    if !(o.vinn_period_s.is_finite() && o.vinn_period_s >= 0.01) {
        return bad("--vinn-period-ms must be at least 10");
    }
    Ok(())
}

/// The benches' progress bar (hidden when `show` is false).
pub(crate) fn progress_bar(show: bool, total: u64) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    if let Ok(style) =
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} eta {eta} {msg}")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// Tool pointing down with yaw `yaw` about world z.
fn tool_down(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
}

impl Bench<'_> {
    /// A bench like this one with its own model session, for a second lane.
    fn beside(&self, perception: Perception) -> Self {
        Bench {
            objects: self.objects.clone(),
            base_scene: self.base_scene.clone(),
            scene_path: self.scene_path.clone(),
            control: self.control.clone(),
            perception,
            perception_ms: Vec::new(),
            bar: self.bar.clone(),
            ..*self
        }
    }

    /// A scene with the base scene's table, camera and arm and only bench object `i`.
    fn world_for(&self, i: usize) -> Result<World, TabletopError> {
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

    fn place(
        world: &mut World,
        (x, y, yaw_deg): (f64, f64, f64),
    ) -> Result<Isometry3<f64>, TabletopError> {
        world.scene.set_object_pose(0, x, y, yaw_deg.to_radians())?;
        Ok(world.scene.objects[0].world_pose())
    }

    /// The drawn object's frame of bench object `i` where `world` has it now.
    fn frame_of(&self, world: &World, i: usize) -> Isometry3<f64> {
        frame::object_frame(&world.scene.objects[0], self.objects[i].upright_deg)
    }

    /// The retrieval embedding both methods use ([`retrieval::DEFAULT_KIND`], as
    /// `supervisor task` ranks by); None when the model failed on the image.
    fn perceive_embedding(&mut self, image: &RgbdImage) -> Option<Embedded> {
        retrieval::embed_image(&mut self.perception, image, retrieval::DEFAULT_KIND).ok()
    }

    /// `demo`'s bottleneck embedding of `kind`: cached, or computed from its bottleneck.
    fn demo_embedding(&mut self, demo: &DinoDemo, kind: EmbeddingKind) -> Option<Vec<f32>> {
        let tag = self.perception.model_tag();
        if let Some(e) = demo.demo.cached_embedding(tag, kind) {
            return Some(e);
        }
        let e = retrieval::embed_image(&mut self.perception, &demo.bottleneck.image, kind).ok()?;
        demo.demo.cache_embedding(tag, kind, &e.values).ok()?;
        Some(e.values)
    }

    /// The teacher's demo at the area centre, yaw 0: bottleneck image, features, the
    /// recorded motion (stored in the memory buffer) and the ground-truth grasp.
    fn record_dino_demo(
        &mut self,
        world: &mut World,
        i: usize,
        store: &DemoStore,
    ) -> Result<DinoDemo, TabletopError> {
        let object_pose = Self::place(world, (0.0, 0.0, 0.0))?;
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
            trajectory: &world::trajectory(&motion),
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
        world: &mut World,
        object_pose: &Isometry3<f64>,
        motion: &mut Motion,
    ) -> Result<JobState, TabletopError> {
        teach(world, &self.params, object_pose, motion)
    }

    /// The trial start: overview above the area centre, coarse localisation from depth, move
    /// to the demo's start height over the object with the demo's tool yaw.
    fn coarse_start(&self, world: &mut World) -> Result<Option<Isometry3<f64>>, TabletopError> {
        coarse_start(world, &self.params)
    }

    fn dinobot_trial(
        &mut self,
        world: &mut World,
        i: usize,
        pose: (f64, f64, f64),
        demos: &[DinoDemo],
    ) -> Result<Trial, TabletopError> {
        Self::place(world, pose)?;
        let live_frame = self.frame_of(world, i);
        let mut trial = Trial::pending(Method::Dinobot, i);
        if self.coarse_start(world)?.is_none() {
            trial.outcome = "object not located in the overview".into();
            return Ok(trial);
        }
        // Retrieval: the live view against every training demo's bottleneck embedding.
        let live = world.capture()?;
        let Some(embedded) = self.perceive_embedding(&live) else {
            trial.outcome = "no embedding for the live view".into();
            return Ok(trial);
        };
        let candidates: Vec<(Demo, Vec<f32>)> = demos
            .iter()
            .filter_map(|d| Some((d.demo.clone(), self.demo_embedding(d, embedded.kind)?)))
            .collect();
        let ranked = retrieval::rank(&embedded.values, candidates);
        let Some(best) = ranked.first() else {
            trial.outcome = "no demo with an embedding".into();
            return Ok(trial);
        };
        let Some(demo) = demos.iter().find(|d| d.demo.meta.id == best.demo.meta.id) else {
            trial.outcome = "retrieved an unknown demo".into();
            return Ok(trial);
        };
        trial.retrieval_correct = Some(demo.class == self.objects[i].class);

        // Alignment: servo on estimates from rendered frames, perception latency modelled.
        let servo_start = world.now_ns();
        let goal = 1000 + demo.object as u64;
        world.start_servo(goal, self.opts.dof);
        let mut pacing = Pacing::new(self.pacing);
        while world.wait_for_view(&pacing) {
            let captured_ns = world.now_ns();
            let image = world.capture()?;
            let t = Instant::now();
            let out = self.perception.step(
                Some(&demo.bottleneck),
                &view_of(&image),
                image.world_from_camera.as_ref(),
            );
            let took = t.elapsed().as_secs_f64();
            self.perception_ms.push(took * 1e3);
            world.advance(took, None);
            world.deliver_estimate(estimate(&out.alignment, goal, &image), captured_ns);
            world.paced(&mut pacing, &image, &out, self.perception.next_passes());
        }
        let servo_state = world.job().state;
        trial.iterations = world.job().steps;
        trial.servo_time_s = (world.now_ns() - servo_start) as f64 * 1e-9;
        // Where the demo's bottleneck is relative to the drawn object, on the live object.
        let want_bottleneck = live_frame
            * (demo.frame.inverse() * teacher::bottleneck_pose(&demo.object_pose, &self.params));
        let (t_err, r_err) = teacher::pose_difference(&want_bottleneck, &world.ee_pose());
        trial.align_error_mm = Some(t_err * 1e3);
        trial.align_error_deg = Some(r_err.to_degrees());
        if servo_state != JobState::Done {
            world.halt();
            trial.outcome = format!("servo {servo_state:?}");
            return Ok(trial);
        }
        // Replay the retrieved demo's recorded motion.
        let mut motion = Motion::default();
        let replay = world.replay(&demo.demo.trajectory_path(), Some(&mut motion))?;
        trial.outcome = format!("replay {replay:?}");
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
        let class = &self.objects[trial.object].class;
        let classes: Vec<(usize, &str)> =
            demos.iter().map(|d| (d.object, d.class.as_str())).collect();
        if let Some(k) = reference_demo(&classes, trial.object, class, retrieved) {
            judge_trial(
                trial,
                &demos[k].grasp_relative,
                live_frame,
                ee_at_close,
                state,
            );
        }
    }

    /// VINN's memory: for each training object, `vinn_demos` teacher demos from random object
    /// poses, each starting where a trial starts (after the coarse move) and going to the
    /// bottleneck then through the task; frames embedded every `vinn_period_s`.
    fn record_vinn_demos(&mut self, worlds: &mut [World]) -> Result<Vinn, TabletopError> {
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
                let object_pose = Self::place(world, pose)?;
                if self.coarse_start(world)?.is_none() {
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

    fn vinn_trial(
        &mut self,
        world: &mut World,
        i: usize,
        pose: (f64, f64, f64),
        memory: &Vinn,
        demos: &[DinoDemo],
    ) -> Result<Trial, TabletopError> {
        Self::place(world, pose)?;
        let live_frame = self.frame_of(world, i);
        let mut trial = Trial::pending(Method::Vinn, i);
        if self.coarse_start(world)?.is_none() {
            trial.outcome = "object not located in the overview".into();
            return Ok(trial);
        }
        // As long as the longest VINN demo plus a margin: VINN has no stop signal of its own.
        let horizon_s = 1.5 * (self.vinn_horizon_s());
        let start = world.now_ns();
        let end = start + (horizon_s * 1e9) as u64;
        world.start_velocity();
        let mut motion = Motion::default();
        let mut action = ([0.0; 6], 0.0f32);
        let period_ns = (self.opts.vinn_period_s * 1e9) as u64;
        while world.now_ns() < end {
            let query_at = world.now_ns();
            let image = world.capture()?;
            let t = Instant::now();
            let live = self.perceive_embedding(&image);
            let took_ns = (t.elapsed().as_secs_f64() * 1e9) as u64;
            trial.iterations += 1;
            // The previous action is held (streamed) while perception works on this frame.
            while world.now_ns() < query_at + took_ns {
                world.send_twist(&action.0, action.1);
                world.tick(Some(&mut motion));
            }
            action = match live.and_then(|e| memory.act(&e.values, e.kind, self.opts.vinn_k)) {
                Some(a) => (a.twist, a.gripper),
                // Unsure: zero velocity, gripper as it was.
                None => ([0.0; 6], action.1),
            };
            while world.now_ns() < (query_at + period_ns).max(query_at + took_ns) {
                world.send_twist(&action.0, action.1);
                world.tick(Some(&mut motion));
            }
        }
        world.halt();
        world.advance(0.5, Some(&mut motion));
        trial.servo_time_s = (world.now_ns() - start) as f64 * 1e-9;
        trial.outcome = "policy ran its horizon".into();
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

/// Object position uniform in the area around the table centre, yaw uniform in range
/// around the demo's (0).
pub(crate) fn sample_pose(rng: &mut StdRng, opts: &Options) -> (f64, f64, f64) {
    let h = opts.area_m / 2.0;
    let y = opts.max_yaw_deg;
    (
        rng.random_range(-h..=h),
        rng.random_range(-h..=h),
        if y > 0.0 {
            rng.random_range(-y..=y)
        } else {
            0.0
        },
    )
}

/// The trial start: overview above the area centre, coarse localisation from depth, move
/// to the demo's start height over the object with the demo's tool yaw. None when the
/// object is not located or the arm does not get there.
pub(crate) fn coarse_start(
    world: &mut World,
    params: &TeacherParams,
) -> Result<Option<Isometry3<f64>>, TabletopError> {
    let rot = tool_down(0.0);
    let cam_offset = rot * world.ee_from_camera().translation.vector;
    let overview = Isometry3::from_parts(
        Translation3::new(
            -cam_offset.x,
            -cam_offset.y,
            OVERVIEW_CAMERA_HEIGHT_M - cam_offset.z,
        ),
        rot,
    );
    world.reset_arm(&overview)?;
    let image = world.capture()?;
    let Some((x, y)) = locate(&image) else {
        return Ok(None);
    };
    let start = Isometry3::from_parts(Translation3::new(x, y, params.bottleneck_height), rot);
    if world.go_to(start, None) != JobState::Done {
        return Ok(None);
    }
    Ok(Some(start))
}

/// A world with `base_scene`'s table, camera and arm (from the file `scene_path`) and only
/// object `o`, at the table centre.
pub fn object_world(
    base_scene: &toml::Table,
    scene_path: &Path,
    control: &ControlSettings,
    o: &BenchObject,
) -> Result<World, TabletopError> {
    let scene = object_scene(base_scene, scene_path, o)?;
    World::new(scene, &control.arm, &control.control)
}

/// The base scene (its table, camera and arm) with `o` as its only object, at the table
/// centre; relative paths resolve against `scene_path`.
pub(crate) fn object_scene(
    base_scene: &toml::Table,
    scene_path: &Path,
    o: &BenchObject,
) -> Result<Scene, TabletopError> {
    let mut table = base_scene.clone();
    let mut obj = toml::Table::new();
    obj.insert("class".into(), o.class.clone().into());
    obj.insert("image".into(), o.image.clone().into());
    obj.insert("width".into(), o.width.into());
    obj.insert("height".into(), o.height.into());
    let mut pose = toml::Table::new();
    for key in ["x", "y", "yaw_deg"] {
        pose.insert(key.into(), 0.0.into());
    }
    obj.insert("pose".into(), pose.into());
    table.insert("object".into(), toml::Value::Array(vec![obj.into()]));
    let text = toml::to_string(&table)
        .map_err(|e| TabletopError::Invalid(format!("writing the bench scene: {e}")))?;
    Ok(Scene::from_toml(&text, scene_path)?)
}

/// Index of the demo (in `demos`: each demo's object index and class) whose grasp judges a
/// trial on `object` of `class`: a training object's own demo; else the retrieved demo
/// (`retrieved`: its object index) when it is of the class (demos of one class grasp their
/// objects alike, but not to the millimetre: each drawing's centroid sits differently under
/// the teacher's card-centred grasp); else the class's first demo.
pub fn reference_demo(
    demos: &[(usize, &str)],
    object: usize,
    class: &str,
    retrieved: Option<usize>,
) -> Option<usize> {
    let by_object = |o: usize| demos.iter().position(|d| d.0 == o && d.1 == class);
    by_object(object)
        .or_else(|| retrieved.and_then(by_object))
        .or_else(|| demos.iter().position(|d| d.1 == class))
}

/// Plays the teacher's grasp script from where the arm is, recording what the arm did into
/// `motion`; returns how the replay ended.
pub fn teach(
    world: &mut World,
    params: &TeacherParams,
    object_pose: &Isometry3<f64>,
    motion: &mut Motion,
) -> Result<JobState, TabletopError> {
    let skill = Skill::from_task(TASK).expect("the protocol's task is a teacher skill");
    let script = teacher::script(skill, object_pose.translation.z, params);
    let file = tempfile::Builder::new()
        .prefix("teacher-")
        .suffix(".traj")
        .tempfile()
        .map_err(|e| TabletopError::Invalid(format!("creating a trajectory file: {e}")))?;
    script.save(file.path())?;
    world.replay(file.path(), Some(motion))
}

/// Judges `trial` from ground truth: success when the run ended `Done` and the tool pose
/// relative to the object at the gripper's closing edge is within the demo's tolerance of
/// `want` (the demo's object-relative grasp).
pub fn judge_trial(
    trial: &mut Trial,
    want: &Isometry3<f64>,
    object_pose: &Isometry3<f64>,
    ee_at_close: Option<Isometry3<f64>>,
    state: JobState,
) {
    let Some(got) = teacher::object_relative_pose(object_pose, ee_at_close) else {
        trial.outcome += ", gripper never closed";
        trial.success = false;
        return;
    };
    let g = showcase::judge(want, &got, Skill::Grasp.tolerance());
    trial.grasp_error_mm = Some(g.translation_m * 1e3);
    trial.grasp_error_deg = Some(g.rotation_deg);
    trial.success = state == JobState::Done && g.within_tolerance;
}

/// Index of the first sample that lifts with the gripper closed (the samples' length when
/// none does). The simulator does not carry a grasped object, so on the way up the wrist sees
/// exactly what it saw on the way down: frames of the lift would teach VINN "close and go up"
/// for the descent's views. VINN's memory therefore ends at the grasp, which is where the
/// task is judged.
fn lift_start(samples: &[control_proc::TrajectorySample]) -> usize {
    samples
        .iter()
        .position(|s| s.gripper > 0.5 && s.twist[2] < -1e-4)
        .unwrap_or(samples.len())
}

/// Mean twist and gripper of a run of samples (zero for none).
fn mean_action(samples: &[control_proc::TrajectorySample]) -> ([f64; 6], f32) {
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
    let mut est = AlignmentEstimate {
        goal_id,
        world_from_camera: image
            .world_from_camera
            .map(Pose::from)
            .unwrap_or(Pose::IDENTITY),
        ..AlignmentEstimate::default()
    };
    match alignment {
        Ok(a) => {
            est.status = EstimateStatus::Valid;
            est.camera_delta = Pose::from(&a.camera_delta);
            est.residual_m = a.residual_m as f32;
            est.inliers = a.inliers as u32;
            est.pairs = a.pairs.len() as u32;
            est.confidence = a.confidence();
            // Only refined, confident estimates may end the servo (control.servo.converge_*).
            est.stage = a.stage;
        }
        Err(e) => {
            est.status = e.status();
            est.camera_delta = Pose::IDENTITY;
        }
    }
    est
}

/// World (x, y) of the centroid of the depth points standing above the table plane (z = 0)
/// by more than [`LOCATE_MIN_HEIGHT_M`]; None when too few (object not in view).
pub fn locate(image: &RgbdImage) -> Option<(f64, f64)> {
    let wfc = image.world_from_camera?;
    let k = image.intrinsics;
    let (w, h) = (image.width as usize, image.height as usize);
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
    for v in 0..h {
        for u in 0..w {
            let d = f64::from(image.depth[v * w + u]) * image.depth_scale;
            if d <= 0.0 {
                continue;
            }
            let p = wfc
                * nalgebra::Point3::new(
                    (u as f64 - k.cx) / k.fx * d,
                    (v as f64 - k.cy) / k.fy * d,
                    d,
                );
            if p.z > LOCATE_MIN_HEIGHT_M {
                sx += p.x;
                sy += p.y;
                n += 1;
            }
        }
    }
    (n >= LOCATE_MIN_POINTS).then(|| (sx / n as f64, sy / n as f64))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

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
        let mut world = World::new(scene, &arm, &control_proc::ControlConfig::default()).unwrap();
        let params = TeacherParams::default();
        let demo_pose = Bench::place(&mut world, (0.0, 0.0, 0.0)).unwrap();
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
        world::trajectory(&motion).save(traj.path()).unwrap();

        let mut run = |object: (f64, f64, f64), start_of: (f64, f64, f64)| {
            let live = Bench::place(&mut world, object).unwrap();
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
            judge_trial(&mut t, &want, &live, m.gripper.closed_at, state);
            t
        };
        let right = run((0.1, -0.05, 20.0), (0.1, -0.05, 20.0));
        assert!(right.success, "{right:?}");
        assert!(right.grasp_error_mm.unwrap() < 1.0);
        let shifted = run((0.1, -0.05, 20.0), (0.13, -0.05, 20.0));
        assert!(!shifted.success, "{shifted:?}");
        assert!(
            (shifted.grasp_error_mm.unwrap() - 30.0).abs() < 2.0,
            "{shifted:?}"
        );
        let turned = run((0.1, -0.05, 20.0), (0.1, -0.05, 28.0));
        assert!(!turned.success, "{turned:?}");
        assert!(
            (turned.grasp_error_deg.unwrap() - 8.0).abs() < 0.5,
            "{turned:?}"
        );
        // A gripper that never closed is a failure, whatever the state.
        let mut never = empty_trial();
        judge_trial(&mut never, &want, &demo_pose, None, JobState::Done);
        assert!(!never.success && never.outcome.contains("never closed"));
    }

    /// Diagnosis (`cargo test -p supervisor --release bias_at_truth -- --ignored
    /// --nocapture`): with the live object's frame exactly where the demo object's was and the
    /// arm at the demo's bottleneck pose, the alignment should report no motion; what it
    /// reports instead, per highest stage, is the bias the closed loop settles on.
    #[test]
    #[ignore]
    fn bias_at_truth() {
        let config = repo().join("dinobot.toml");
        let scene_path = showcase::scene_path(&config).unwrap();
        let base: toml::Table =
            toml::from_str(&std::fs::read_to_string(&scene_path).unwrap()).unwrap();
        let control = control_proc::config::load(&config).unwrap();
        let pcfg = perception_proc::config::PerceptionConfig::load(&config).unwrap();
        let mut perception = Perception::new(pcfg.dino(), pcfg.align()).unwrap();
        let objects = BenchObjects::load(&repo().join("bench/tabletop_objects.toml"))
            .unwrap()
            .objects;
        let params = TeacherParams::default();
        let only = std::env::var("BIAS_ONLY").ok();
        for (ti, t) in objects.iter().enumerate() {
            if t.role != Role::Train {
                continue;
            }
            let mut wt = object_world(&base, &scene_path, &control, t).unwrap();
            let card_t = Bench::place(&mut wt, (0.0, 0.0, 0.0)).unwrap();
            let frame_t = frame::object_frame(&wt.scene.objects[0], t.upright_deg);
            let cam_pose = teacher::bottleneck_pose(&card_t, &params);
            wt.reset_arm(&cam_pose).unwrap();
            let b = perception
                .bottleneck_from_image(wt.capture().unwrap())
                .unwrap();
            for (ui, u) in objects.iter().enumerate() {
                if u.class != t.class || ui == ti {
                    continue;
                }
                if only.as_deref().is_some_and(|n| !u.name().contains(n)) {
                    continue;
                }
                let mut wu = object_world(&base, &scene_path, &control, u).unwrap();
                Bench::place(&mut wu, (0.0, 0.0, 0.0)).unwrap();
                let offset = frame::object_frame(&wu.scene.objects[0], u.upright_deg);
                for turn in [0.0f64, 10.0, -10.0, 20.0] {
                    let spun =
                        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn.to_radians());
                    let want = Isometry3::from_parts(frame_t.translation, spun * frame_t.rotation);
                    let card = want * offset.inverse();
                    let yaw = card.rotation.euler_angles().2.to_degrees();
                    Bench::place(&mut wu, (card.translation.x, card.translation.y, yaw)).unwrap();
                    wu.reset_arm(&cam_pose).unwrap();
                    let live = wu.capture().unwrap();
                    let wfc = live.world_from_camera.unwrap();
                    let centre = wfc.inverse() * nalgebra::Point3::from(frame_t.translation.vector);
                    let vertical = wfc.rotation.inverse() * Vector3::z();
                    let mut line = format!("{} -> {} turned {turn}:", u.name(), t.name());
                    for (stage, shape) in [(0u8, false), (1, false), (2, false), (3, true)] {
                        perception.refine.max_stage = stage;
                        perception.shape_cue = shape;
                        let out = perception.step(Some(&b), &view_of(&live), Some(&wfc));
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
                                    if shape { "+shape" } else { "" },
                                    a.stage
                                );
                                if let Some(c) = a.shape {
                                    line += &format!(" [turn {:?}]", c.turn);
                                }
                            }
                            Err(e) => line += &format!("  s{stage} err {e}"),
                        }
                    }
                    perception.refine.max_stage = 3;
                    perception.shape_cue = true;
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
        let mut world = World::new(scene, &arm, &control_proc::ControlConfig::default()).unwrap();
        let start = world.ee_pose();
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

    #[test]
    fn locate_finds_the_object_from_depth_alone() {
        let scene_path = repo().join("scenes/tabletop.toml");
        let mut scene = Scene::load(&scene_path).unwrap();
        scene.objects.truncate(1);
        scene.set_object_pose(0, 0.15, -0.12, 0.3).unwrap();
        let cam = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, OVERVIEW_CAMERA_HEIGHT_M),
            tool_down(0.0),
        );
        let image = perception_proc::scenario::render(&scene, &cam).unwrap();
        let (x, y) = locate(&image).unwrap();
        let c = scene.objects[0].footprint_centroid().unwrap();
        assert!((x - c[0]).hypot(y - c[1]) < 0.01, "({x}, {y}) vs {c:?}");
        // Nothing above the table: nothing located.
        scene.set_object_pose(0, 5.0, 5.0, 0.0).unwrap();
        let empty = perception_proc::scenario::render(&scene, &cam).unwrap();
        assert_eq!(locate(&empty), None);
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
            ..Options::default()
        };
        let report = run(&repo().join("dinobot.toml"), &opts).unwrap();
        let json = serde_json::to_value(&report).unwrap();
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
}
