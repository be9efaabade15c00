//! `supervisor bench alignment --closed-loop`: does the servo converge, and is it honest when
//! it says so? Each trial puts the arm at the goal's bottleneck pose offset by up to ±10 cm
//! and ±45° of yaw and servos until the controller claims convergence or gives up.
//!
//! It runs in simulated time through the tabletop bench's [`Rig`]: the renderer for the
//! wrist view, the real perception (DINOv2 through ONNX Runtime, every stage) for each
//! estimate, and the same `Controller` and `SimArm` control_proc runs; the clock advances by
//! the measured perception time before an estimate reaches the controller. Ground truth is
//! the objects' drawn frames ([`crate::tabletop::frame`]): for another object of the class the
//! goal is where the demo's bottleneck sits relative to its object, put on the live object.
//!
//! Variants cap the stages perception runs (`perception.max_stage`); each converges on the
//! configured `control.servo.converge_min_stage`, lowered to its cap (so `coarse` converges
//! on patch-level estimates, as the loop did before refinement). `final` is the configured
//! pipeline and convergence rule as `supervisor run` uses them; a variant whose settings equal
//! an earlier one's reuses its trials.

pub mod report;

use crate::bench::perception::ClosedLoopVariant;
use crate::tabletop::clutter;
use crate::tabletop::conditions::Condition;
use crate::tabletop::frame;
use crate::tabletop::rig::Rig;
use crate::tabletop::setup::progress_bar;
use crate::tabletop::trials::estimate;
use crate::tabletop::{BenchObject, BenchObjects, SplitChoice, TabletopError};
use control_proc::Settings as ControlSettings;
use control_proc::config::UnsureCount;
use control_proc::laws;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use perception_proc::pacing::{Pacing, PacingConfig};
use perception_proc::pipeline::{Bottleneck, Perception, RefineConfig, view_of};
use rand::{Rng, SeedableRng, rngs::StdRng};
use report::{Case, Report, Settings, TrialRecord};
use shm_types::{EstimateStatus, JobFailure, JobState};
use sim::Scene;
use sim::scene::SceneObject;
use sim::teacher::{self, TeacherParams};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Largest start offset from the bottleneck pose along world x and y, metres.
const MAX_OFFSET_M: f64 = 0.10;
/// Largest start yaw away from the bottleneck pose, degrees.
const MAX_YAW_DEG: f64 = 45.0;
/// The live object is placed uniformly within this of the table centre (x and y), metres,
/// and turned uniformly within ±[`OBJECT_YAW_DEG`]: the table around it differs per trial.
const OBJECT_SPREAD_M: f64 = 0.05;
/// See [`OBJECT_SPREAD_M`].
const OBJECT_YAW_DEG: f64 = 30.0;
/// The table texture is shifted uniformly within this (x and y) per trial, metres.
const TABLE_SHIFT_M: f64 = 0.25;
/// Side of the square the distractors lie in around the table centre, metres (the object
/// moves within ±5 cm of the centre; the wrist view at the bottleneck covers about 25 cm).
const CLUTTER_AREA_M: f64 = 0.30;
/// Goal ids of the servo jobs: this plus the demo's index.
const GOAL_ID_BASE: u64 = 1000;

/// Settings of the closed-loop bench.
#[derive(Debug, Clone)]
pub struct Options {
    /// Bench object file; the first two objects of each class are used.
    pub objects: PathBuf,
    /// Classes to run.
    pub classes: Vec<String>,
    /// Trials per object and case.
    pub trials: usize,
    /// Seed of starts, object placements and table shifts.
    pub seed: u64,
    /// Pipeline variants, in table order.
    pub variants: Vec<ClosedLoopVariant>,
    /// Show a progress bar.
    pub progress: bool,
    /// Sensor noise and distractors of every scene (demos and trials).
    pub condition: Condition,
}

impl Options {
    /// From the shared alignment bench flags (`trials` None: 20).
    pub fn from_args(
        trials: Option<usize>,
        args: &crate::bench::perception::ClosedLoopArgs,
    ) -> Self {
        Self {
            objects: args.objects.clone(),
            classes: args.classes.clone(),
            trials: trials.unwrap_or(20),
            seed: args.seed,
            variants: args.variants.clone(),
            progress: !args.quiet,
            condition: args.scene.condition(),
        }
    }
}

/// One demo: the bottleneck image's features and where the bottleneck is.
struct Demo {
    name: String,
    bottleneck: Bottleneck,
    bottleneck_pose: Isometry3<f64>,
    /// The drawn object's frame when the demo was taken.
    frame: Isometry3<f64>,
}

/// A bench object with its scene (only it on the table) and its demo.
struct Subject {
    object: BenchObject,
    scene: Scene,
    demo: Demo,
    /// Index of the other object of its class (the same-class goal).
    partner: usize,
    /// What stands around it and how the camera sees it.
    clutter: Clutter,
}

/// Where one trial starts; shared by every variant and both cases (paired comparison).
#[derive(Debug, Clone, Copy)]
struct Start {
    object: (f64, f64, f64),
    table_offset: [f64; 2],
    arm: (f64, f64, f64),
    /// Seed of the trial's distractors and sensor noise.
    table_seed: u64,
}

/// What stands around a subject's object and how the camera sees it.
struct Clutter {
    /// The objects its distractors are drawn from (its split's).
    pool: Vec<SceneObject>,
    /// The run's noise and distractors.
    condition: Condition,
}

impl Clutter {
    /// Sets `world`'s distractors and noise for one episode seeded `seed`.
    fn set_table(&self, world: &mut Rig, seed: u64) -> Result<(), TabletopError> {
        clutter::set_table(world, &self.pool, self.condition, CLUTTER_AREA_M, seed)
    }
}

/// What a variant runs and may converge on.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Plan {
    max_stage: u8,
    converge_min_stage: u32,
}

/// Runs every variant over every subject, case and start; reports per variant and case.
pub fn run(config_path: &Path, opts: &Options) -> Result<Report, TabletopError> {
    let t0 = Instant::now();
    let load_average = crate::machine::load_average();
    check(opts)?;
    // Bad flags and files fail before the model loads.
    let objects = pick_objects(&opts.objects, &opts.classes)?;
    let control = control_proc::config::load(config_path)?;
    let pcfg = perception_proc::config::PerceptionConfig::load(config_path)?;
    if pcfg.dof != 4 {
        return Err(TabletopError::Invalid(format!(
            "the closed-loop bench is 4-DOF (dense and photometric stages are 4-DOF only); \
             {} sets perception.dof = {}",
            config_path.display(),
            pcfg.dof
        )));
    }
    let mut perception = pcfg.open_session()?;
    let provider = perception.dino().provider().name();
    let configured = Plan {
        max_stage: perception.refine.max_stage,
        converge_min_stage: control.control.servo.converge_min_stage,
    };
    let base = crate::tabletop::setup::base_scene(config_path)?;
    let params = TeacherParams::default();
    let total = (opts.variants.len() * objects.len() * 2 * opts.trials) as u64;
    let bar = progress_bar(opts.progress, objects.len() as u64 + total);
    let file = BenchObjects::load(&opts.objects)?;
    let mut subjects = Vec::new();
    for (k, (object, partner)) in objects.into_iter().enumerate() {
        bar.set_message(format!("demo: {}", object.name()));
        let clutter = Clutter {
            pool: clutter::pool(&base.0, &base.1, &file.objects, |s| s == object.split)?,
            condition: opts.condition,
        };
        let demo_seed = opts.seed ^ 0xD370_0000 ^ k as u64;
        subjects.push(subject(
            &base,
            object,
            partner,
            &control,
            &params,
            &mut perception,
            (clutter, demo_seed),
        )?);
        bar.inc(1);
    }
    let starts = sample_starts(opts.seed, subjects.len(), opts.trials);
    let refine_configured = perception.refine;
    let mut records: Vec<TrialRecord> = Vec::new();
    let mut done: Vec<(Plan, String)> = Vec::new();
    for &variant in &opts.variants {
        let plan = plan_of(variant, configured);
        // Identical settings give identical trials (perception is deterministic per frame).
        if let Some((_, same)) = done.iter().find(|(p, _)| *p == plan) {
            let copies: Vec<TrialRecord> = records
                .iter()
                .filter(|r| &r.variant == same)
                .map(|r| TrialRecord {
                    variant: variant.name().into(),
                    ..r.clone()
                })
                .collect();
            records.extend(copies);
            bar.inc((subjects.len() * 2 * opts.trials) as u64);
            continue;
        }
        perception.refine = RefineConfig {
            max_stage: plan.max_stage,
            ..refine_configured
        };
        let mut cfg = control.control.clone();
        cfg.servo.converge_min_stage = plan.converge_min_stage;
        for i in 0..subjects.len() {
            let mut world = Rig::new(subjects[i].scene.clone(), &control.arm, &cfg)?;
            for case in [Case::SameObject, Case::SameClass] {
                let goal = match case {
                    Case::SameObject => i,
                    Case::SameClass => subjects[i].partner,
                };
                for (n, start) in starts[i].iter().enumerate() {
                    bar.set_message(format!(
                        "{} {} trial {}/{} on {}",
                        variant.name(),
                        case.name(),
                        n + 1,
                        opts.trials,
                        subjects[i].object.name()
                    ));
                    let mut r = trial(
                        &mut world,
                        &mut perception,
                        &subjects[i],
                        (goal, &subjects[goal].demo),
                        start,
                        &cfg.servo,
                        pcfg.pacing(),
                    )?;
                    r.variant = variant.name().into();
                    r.case = case;
                    r.trial = n;
                    records.push(r);
                    bar.inc(1);
                }
            }
        }
        done.push((plan, variant.name().into()));
    }
    bar.finish_and_clear();
    let names: Vec<&'static str> = opts.variants.iter().map(|v| v.name()).collect();
    let plans: Vec<(u8, u32)> = opts
        .variants
        .iter()
        .map(|&v| {
            let p = plan_of(v, configured);
            (p.max_stage, p.converge_min_stage)
        })
        .collect();
    Ok(Report::new(
        &names,
        &plans,
        records,
        Settings {
            objects_file: opts.objects.display().to_string(),
            objects: subjects.iter().map(|s| s.object.name()).collect(),
            trials: opts.trials,
            seed: opts.seed,
            input_size: pcfg.input_size,
            threads: pcfg.threads,
            provider,
            max_offset_mm: MAX_OFFSET_M * 1e3,
            max_yaw_deg: MAX_YAW_DEG,
            converge_mm: control.control.servo.converge_mm,
            converge_deg: control.control.servo.converge_deg,
            noise: opts.condition.noise,
            distractors: opts.condition.distractors,
        },
        t0.elapsed().as_secs_f64(),
        load_average,
    ))
}

fn check(opts: &Options) -> Result<(), TabletopError> {
    let bad = |m: &str| Err(TabletopError::Invalid(m.into()));
    if opts.trials == 0 {
        return bad("--trials must be at least 1");
    }
    if opts.variants.is_empty() {
        return bad("--variants needs at least one of coarse, crop, dense, photometric, final");
    }
    if opts.classes.is_empty() {
        return bad("--classes needs at least one class of the bench object file");
    }
    Ok(())
}

/// The stages a variant runs and converges on; `final` is the configured pair.
fn plan_of(variant: ClosedLoopVariant, configured: Plan) -> Plan {
    match variant.stage() {
        None => configured,
        Some(stage) => Plan {
            max_stage: stage,
            converge_min_stage: u32::from(stage).min(configured.converge_min_stage),
        },
    }
}

/// The first two objects of each class, each with its partner's index in the result.
fn pick_objects(
    path: &Path,
    classes: &[String],
) -> Result<Vec<(BenchObject, usize)>, TabletopError> {
    let file = BenchObjects::load(path)?;
    let mut out = Vec::new();
    for class in &expand_classes(&file, classes) {
        let pair: Vec<&BenchObject> = file
            .objects
            .iter()
            .filter(|o| &o.class == class && o.role != crate::tabletop::Role::Distractor)
            .take(2)
            .collect();
        if pair.len() < 2 {
            return Err(TabletopError::Invalid(format!(
                "class `{class}` has {} object(s) in {}; the same-class case needs 2 \
                 (pick classes with --classes)",
                pair.len(),
                file.path.display()
            )));
        }
        let at = out.len();
        out.push((pair[0].clone(), at + 1));
        out.push((pair[1].clone(), at));
    }
    Ok(out)
}

/// `classes` with the split names `dev`, `test` and `all` replaced by every class of that
/// part of the object set, in file order.
fn expand_classes(file: &BenchObjects, classes: &[String]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for asked in classes {
        let split = match asked.as_str() {
            "dev" => Some(SplitChoice::Dev),
            "test" => Some(SplitChoice::Test),
            "all" => Some(SplitChoice::All),
            _ => None,
        };
        let named: Vec<String> = match split {
            Some(split) => (file.objects.iter())
                .filter(|o| split.takes(o.split) && o.role != crate::tabletop::Role::Distractor)
                .map(|o| o.class.clone())
                .collect(),
            None => vec![asked.clone()],
        };
        for class in named {
            if !out.contains(&class) {
                out.push(class);
            }
        }
    }
    out
}

/// The base scene with `o` as its only object, at the table centre.
fn scene_with(base: &(toml::Table, PathBuf), o: &BenchObject) -> Result<Scene, TabletopError> {
    crate::tabletop::setup::object_scene(&base.0, &base.1, o)
}

/// The object's scene and its demo: the bottleneck view above it at the table centre.
fn subject(
    base: &(toml::Table, PathBuf),
    object: BenchObject,
    partner: usize,
    control: &ControlSettings,
    params: &TeacherParams,
    perception: &mut Perception,
    (clutter, demo_seed): (Clutter, u64),
) -> Result<Subject, TabletopError> {
    let scene = scene_with(base, &object)?;
    let mut world = Rig::new(scene.clone(), &control.arm, &control.control)?;
    clutter.set_table(&mut world, demo_seed)?;
    let object_pose = world.sim.scene.objects[0].world_pose();
    let bottleneck_pose = teacher::bottleneck_pose(&object_pose, params);
    world.reset_arm(&bottleneck_pose)?;
    let image = world.capture()?;
    let bottleneck = perception.bottleneck_from_image(image)?;
    let frame = frame::object_frame(&world.sim.scene.objects[0], &object);
    Ok(Subject {
        demo: Demo {
            name: object.name(),
            bottleneck,
            bottleneck_pose,
            frame,
        },
        object,
        scene,
        partner,
        clutter,
    })
}

/// `trials` starts per subject, from one seed.
fn sample_starts(seed: u64, subjects: usize, trials: usize) -> Vec<Vec<Start>> {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut sym = |h: f64| rng.random_range(-h..=h);
    (0..subjects)
        .map(|i| {
            (0..trials)
                .map(|n| Start {
                    object: (
                        sym(OBJECT_SPREAD_M),
                        sym(OBJECT_SPREAD_M),
                        sym(OBJECT_YAW_DEG),
                    ),
                    table_offset: [sym(TABLE_SHIFT_M), sym(TABLE_SHIFT_M)],
                    arm: (sym(MAX_OFFSET_M), sym(MAX_OFFSET_M), sym(MAX_YAW_DEG)),
                    // Apart from the stream above, so the poses stay what they were.
                    table_seed: seed ^ ((i as u64) << 32 | n as u64),
                })
                .collect()
        })
        .collect()
}

/// `pose` moved by (dx, dy) in the world and turned by `yaw_deg` about the world vertical
/// through its own origin.
fn offset_pose(pose: &Isometry3<f64>, (dx, dy, yaw_deg): (f64, f64, f64)) -> Isometry3<f64> {
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians());
    let t = pose.translation.vector + Vector3::new(dx, dy, 0.0);
    Isometry3::from_parts(Translation3::from(t), turn * pose.rotation)
}

/// The refined estimates too unsure to converge on that came in a row, as the controller's
/// `unsure_s` rule counts them: how long such a run lasted before a confident estimate.
#[derive(Default)]
struct UnsureRun {
    since_ns: Option<u64>,
    longest_s: f64,
}

impl UnsureRun {
    fn see(
        &mut self,
        servo: &control_proc::config::ServoConfig,
        (stage, confidence): (u32, f32),
        now_ns: u64,
    ) {
        match servo.unsure_count(stage, confidence) {
            UnsureCount::Restart => {
                if let Some(since) = self.since_ns.take() {
                    let lasted_s = now_ns.saturating_sub(since) as f64 * 1e-9;
                    self.longest_s = self.longest_s.max(lasted_s);
                }
            }
            UnsureCount::Run => {
                self.since_ns.get_or_insert(now_ns);
            }
            UnsureCount::Keep => {}
        }
    }
}

/// One servo run on `subject`'s object towards `goal`'s demo, from `start`.
fn trial(
    world: &mut Rig,
    perception: &mut Perception,
    subject: &Subject,
    (goal_index, goal): (usize, &Demo),
    start: &Start,
    servo: &control_proc::config::ServoConfig,
    pacing: PacingConfig,
) -> Result<TrialRecord, TabletopError> {
    let (x, y, yaw_deg) = start.object;
    world
        .sim
        .scene
        .set_object_pose(0, x, y, yaw_deg.to_radians())?;
    world.sim.scene.set_table_texture_offset(start.table_offset);
    subject.clutter.set_table(world, start.table_seed)?;
    let live_frame = frame::object_frame(&world.sim.scene.objects[0], &subject.object);
    let want = live_frame * (goal.frame.inverse() * goal.bottleneck_pose);
    world.reset_arm(&offset_pose(&want, start.arm))?;
    let (t0_mm, t0_deg) = teacher::pose_difference(&want, &world.sim.ee_pose());
    let goal_id = GOAL_ID_BASE + goal_index as u64;
    let servo_start = world.sim.now_ns();
    world.start_servo(goal_id, 4);
    // As perception does on a new goal: nothing remembered from the last trial's servo.
    perception.forget();
    let mut rec = TrialRecord {
        object: subject.object.name(),
        class: subject.object.class.clone(),
        goal: goal.name.clone(),
        start_error_mm: t0_mm * 1e3,
        start_error_deg: t0_deg.to_degrees(),
        start_in_view: world.sim.object_in_view(0),
        ..TrialRecord::default()
    };
    let mut unsure = UnsureRun::default();
    let mut pacing = Pacing::new(pacing);
    let mut last_delivered_ns = None;
    while world.wait_for_view(&pacing) {
        let captured_ns = world.sim.now_ns();
        let image = world.capture()?;
        let (cpu0, t) = (process_cpu_s(), Instant::now());
        let out = perception.step(
            Some(&goal.bottleneck),
            &view_of(&image),
            image.world_from_camera.as_ref(),
        );
        let took = t.elapsed().as_secs_f64();
        rec.perception_cpu_s += process_cpu_s() - cpu0;
        rec.perception_wall_s += took;
        rec.perception_frames += 1;
        rec.stage_ms.add(&out.timing);
        world.advance(took, None);
        if world.job().state != JobState::Running {
            // Ended while this frame was being perceived: the claim was made on earlier ones.
            break;
        }
        let est = estimate(&out.alignment, goal_id, &image);
        if est.status == EstimateStatus::Valid {
            let stage = (est.stage as usize).min(rec.estimates_per_stage.len() - 1);
            rec.estimates_per_stage[stage] += 1;
            let (m, rad) =
                teacher::pose_difference(&Isometry3::identity(), &est.camera_delta.to_isometry());
            rec.last_stage = Some(est.stage);
            rec.last_confidence = Some(est.confidence);
            rec.last_estimate_mm = Some(m * 1e3);
            rec.last_estimate_deg = Some(rad.to_degrees());
            unsure.see(servo, (est.stage, est.confidence), world.sim.now_ns());
        } else {
            *rec.invalid_estimates
                .entry(format!("{:?}", est.status))
                .or_default() += 1;
        }
        tracing::debug!(
            "frame {}: {:?} stage {} conf {:.2}, estimate {:.1} mm {:.1} deg, true {:.1} mm \
             {:.1} deg, {:.0} ms, {} passes (next {}), t {:.2} s",
            rec.perception_frames,
            est.status,
            est.stage,
            est.confidence,
            rec.last_estimate_mm.unwrap_or(f64::NAN),
            rec.last_estimate_deg.unwrap_or(f64::NAN),
            teacher::pose_difference(&want, &world.sim.ee_pose()).0 * 1e3,
            teacher::pose_difference(&want, &world.sim.ee_pose())
                .1
                .to_degrees(),
            took * 1e3,
            out.timing.passes,
            perception.next_passes(),
            (world.sim.now_ns() - servo_start) as f64 * 1e-9,
        );
        if let Some(then) = last_delivered_ns.replace(world.sim.now_ns()) {
            let gap_s = (world.sim.now_ns() - then) as f64 * 1e-9;
            rec.longest_estimate_gap_s = rec.longest_estimate_gap_s.max(gap_s);
            rec.late_estimates += u32::from(gap_s * 1e3 >= servo.estimate_timeout_ms as f64);
        }
        world.deliver_estimate(est, captured_ns);
        world.paced(&mut pacing, (&image, &out), None, perception.next_passes());
        crate::bench::check_interrupt().map_err(|e| TabletopError::Invalid(e.to_string()))?;
    }
    let state = world.job().state;
    rec.claimed_convergence = state == JobState::Done;
    rec.settled = state == JobState::Settled;
    rec.longest_unsure_s = rec.claimed_convergence.then_some(unsure.longest_s);
    rec.outcome = format!("{state:?}");
    let failure = world.job().failure;
    rec.failure = (failure != JobFailure::None).then(|| failure.name().to_string());
    rec.steps = world.job().steps;
    rec.servo_s = (world.sim.now_ns() - servo_start) as f64 * 1e-9;
    // Judged against the nearest of the live object's symmetric poses.
    let relative = goal.frame.inverse() * goal.bottleneck_pose;
    let (t_err, r_err) = frame::nearest_pose_error(
        &live_frame,
        subject.object.symmetry,
        &relative,
        &world.sim.ee_pose(),
    );
    rec.translation_mm = t_err * 1e3;
    rec.yaw_deg = r_err.to_degrees();
    world.halt();
    if rec.claimed_convergence {
        rec.confirmed = Some(confirm(world, perception, goal, servo)?);
    }
    Ok(rec)
}

/// Whether one more frame, taken where the arm settled after the claim, would also pass the
/// controller's convergence test (the rule a confirming controller would apply; see
/// [`report::TrialRecord::confirmed`]). Its perception time is not part of the trial's.
fn confirm(
    world: &mut Rig,
    perception: &mut Perception,
    goal: &Demo,
    servo: &control_proc::config::ServoConfig,
) -> Result<bool, TabletopError> {
    let image = world.capture()?;
    let out = perception.step(
        Some(&goal.bottleneck),
        &view_of(&image),
        image.world_from_camera.as_ref(),
    );
    let Ok(a) = out.alignment else {
        return Ok(false);
    };
    let Some(world_from_camera) = image.world_from_camera else {
        return Ok(false);
    };
    let ee_from_camera = world.sim.ee_from_camera();
    let target = laws::servo_target(
        &world_from_camera,
        &a.camera_delta,
        &ee_from_camera,
        laws::Dof::Four,
    );
    let captured_ee = world_from_camera * ee_from_camera.inverse();
    let (m, rad) = laws::correction_size(&(captured_ee.inverse() * target));
    Ok(servo.claims_convergence(a.stage, a.confidence(), m, rad, a.residual_m))
}

/// CPU seconds this process has used, all threads (ONNX Runtime's included).
fn process_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec for the call's duration.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .expect("workspace root")
            .to_path_buf()
    }

    #[test]
    fn variants_cap_the_stage_and_never_converge_above_it() {
        let configured = Plan {
            max_stage: 3,
            converge_min_stage: 1,
        };
        let p = |v| plan_of(v, configured);
        assert_eq!(p(ClosedLoopVariant::Coarse).converge_min_stage, 0);
        assert_eq!(p(ClosedLoopVariant::Crop).max_stage, 1);
        assert_eq!(p(ClosedLoopVariant::Dense).converge_min_stage, 1);
        assert_eq!(p(ClosedLoopVariant::Final), configured);
    }

    #[test]
    fn objects_come_in_class_pairs_and_a_lone_class_is_an_error() {
        let file = repo().join("bench/tabletop_objects.toml");
        let picked = pick_objects(&file, &["pear".into(), "apple".into()]).unwrap();
        assert_eq!(picked.len(), 4);
        assert!(
            picked
                .iter()
                .all(|(o, _)| o.class == picked[0].0.class || o.class == picked[2].0.class)
        );
        for (i, (o, partner)) in picked.iter().enumerate() {
            assert_ne!(i, *partner);
            assert_eq!(o.class, picked[*partner].0.class);
        }
        let test = pick_objects(&file, &["test".into()]).unwrap();
        let bench = BenchObjects::load(&file).unwrap();
        let test_classes = bench
            .objects
            .iter()
            .filter(|o| o.split == crate::tabletop::Split::Test)
            .filter(|o| o.role != crate::tabletop::Role::Distractor);
        let mut want: Vec<&str> = test_classes.map(|o| o.class.as_str()).collect();
        want.dedup();
        assert_eq!(test.len(), 2 * want.len());
        assert!(test.iter().all(|(o, _)| want.contains(&o.class.as_str())));
        let err = pick_objects(&file, &["teapot".into()]).unwrap_err();
        assert!(err.to_string().contains("teapot"), "{err}");
    }

    #[test]
    fn start_offsets_stay_in_range_and_keep_the_tool_vertical() {
        let starts = sample_starts(3, 2, 50);
        let want = teacher::bottleneck_pose(&Isometry3::identity(), &TeacherParams::default());
        for s in starts.iter().flatten() {
            let (dx, dy, yaw) = s.arm;
            assert!(dx.abs() <= MAX_OFFSET_M && dy.abs() <= MAX_OFFSET_M);
            assert!(yaw.abs() <= MAX_YAW_DEG);
            let p = offset_pose(&want, s.arm);
            let (m, rad) = teacher::pose_difference(&want, &p);
            assert!((m - dx.hypot(dy)).abs() < 1e-9);
            assert!((rad.to_degrees() - yaw.abs()).abs() < 1e-6);
            // Still pointing down: the turn is about the world vertical.
            let z = p.rotation * Vector3::z();
            assert!((z.z + 1.0).abs() < 1e-9, "{z:?}");
        }
    }

    /// A small run through the real model and controller: the JSON's documented shape, and
    /// the final pipeline brings a same-object start to within 5 mm / 2° without a false claim.
    #[test]
    fn smoke_run_reports_in_the_documented_shape() {
        let opts = Options {
            objects: repo().join("bench/tabletop_objects.toml"),
            classes: vec!["apple".into()],
            trials: 1,
            seed: 1,
            variants: vec![ClosedLoopVariant::Final],
            progress: false,
            condition: Condition {
                noise: false,
                distractors: 0,
            },
        };
        let report = run(&repo().join("dinobot.toml"), &opts).unwrap();
        let json = serde_json::to_value(&report).unwrap();
        for case in ["same_object", "same_class"] {
            let c = &json["final"][case];
            assert!(c["success_5mm_2deg"].is_f64(), "final.{case}: {c}");
            assert!(c["success_1cm_5deg"].is_f64(), "final.{case}: {c}");
            assert!(c["false_convergence"].is_u64(), "final.{case}: {c}");
            assert_eq!(c["trials"], 2, "final.{case}: {c}");
        }
        assert_eq!(report.trials.len(), 4);
        let same = &report.variants["final"].same_object;
        assert!(
            same.success_5mm_2deg > 0.0,
            "no same-object success: {same:?}"
        );
        assert_eq!(same.false_convergence, 0, "{same:?}");
        for t in &report.trials {
            assert!(t.steps > 0 && t.perception_cpu_s > 0.0, "{t:?}");
            if t.success(report::TIGHT) {
                assert!(t.translation_mm < 5.0 && t.yaw_deg < 2.0);
            }
        }
        assert!(report.table().contains("targets (final)"));
    }
}
