//! The whole tabletop protocol: DINOBot's demos, then lanes of trials side by side (each lane
//! its own model session and worlds): the DINOBot trials beside the VINN demos, then the VINN
//! trials dealt out by object.

use super::clutter;
use super::objects::Role;
use super::report::{self, ConditionReport, Method, Report, Settings, Trial};
use super::rig::Rig;
use super::setup::{BenchSetup, START, check_options, progress_bar, sample_pose};
use super::trials::{Bench, DinoDemo};
use super::vinn::Vinn;
use super::{Options, TabletopError};
use dinobot::memory::DemoStore;
use rand::{SeedableRng, rngs::StdRng};
use sim::teacher::{Skill, TeacherParams};
use std::path::Path;
use std::time::Instant;

/// Runs the whole protocol (demos, DINOBot trials, VINN demos and trials) under each
/// condition asked for, one after the other on the same object poses, and reports the last
/// with every condition's figures beside it.
pub fn run(config_path: &Path, opts: &Options) -> Result<Report, TabletopError> {
    let mut per_condition = Vec::new();
    let mut last = None;
    for condition in opts.conditions.list(opts.condition) {
        let report = run_condition(
            config_path,
            &Options {
                condition,
                ..opts.clone()
            },
        )?;
        per_condition.push(ConditionReport::of(condition, &report));
        last = Some(report);
    }
    let mut report = last.expect("a run has at least one condition");
    report.per_condition = per_condition;
    Ok(report)
}

/// The protocol under `opts.condition`.
fn run_condition(config_path: &Path, opts: &Options) -> Result<Report, TabletopError> {
    let t0 = Instant::now();
    let load_average = crate::machine::load_average();
    check_options(opts)?;
    let BenchSetup {
        bench_file,
        objects,
        scene_path,
        base_scene,
        control,
        pcfg,
        perception,
    } = BenchSetup::load(config_path, &opts.objects, opts.split, opts.max_objects)?;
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
    // Distractors come from the whole split, not only the objects kept (--max-objects).
    let pieces = clutter::pool(&base_scene, &scene_path, &bench_file.objects, |s| {
        opts.split.takes(s)
    })?;
    let bench = Bench {
        opts,
        pieces,
        objects,
        base_scene,
        scene_path,
        control,
        perception,
        pacing: pcfg.pacing(),
        kind: pcfg.embedding.kind(),
        retrieval_turns: pcfg.retrieval_turns,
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
        let second = lanes[0].bench.beside(pcfg.open_session()?);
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
        retrieval_per_class: report::retrieval_per_class(&trials, &names),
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
            noise: opts.condition.noise,
            distractors: opts.condition.distractors,
        },
        perception_ms_median: report::median(bench.perception_ms.iter().copied()),
        wall_s: t0.elapsed().as_secs_f64(),
        load_average,
        trials,
        per_condition: Vec::new(),
    })
}

/// One lane of trials: a bench (its own model session) and its worlds, one per object.
struct Lane<'a> {
    bench: Bench<'a>,
    worlds: Vec<Rig>,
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
                trials.push(self.bench.dinobot_trial(world, (i, n), *pose, demos)?);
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
            trials.push(self.bench.vinn_trial(
                &mut self.worlds[i],
                (i, n),
                *pose,
                memory,
                demos,
            )?);
            self.bench.bar.inc(1);
        }
        Ok(trials)
    }
}
