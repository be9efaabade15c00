//! `supervisor bench retrieval`: retrieval accuracy per embedding on the tabletop trials'
//! start frames. The same scenes, poses (same seed, same draw order), distractors, sensor
//! noise and trial start as `bench tabletop`; each training object's demo bottleneck is
//! embedded every way, each trial's live start frame too, and every embedding ranks the
//! demos by cosine: right when the best demo's class is the live object's (the target's:
//! a start over a distractor is wrong whatever it retrieves, and counted). No servoing:
//! only retrieval is measured.
//!
//! Embeddings ([`Variant`]): the whole frame's CLS (what retrieval used first), the CLS of
//! the object's crop (`object_crop`, the alignment's object window re-imaged), the crop with
//! its background painted grey, the crop's and the whole frame's CLS fused, and the mean of
//! the crop's foreground patch descriptors.

mod starts;
mod table;

pub use starts::{BlobRecord, START_VARIANTS, StartCheck, StartRecord, StartRule};
use starts::{
    START_KINDS, Seen, TurnedDemo, demo_similarities, start_record, start_rules, top_turned,
    turned_similarity,
};
pub use table::table;

use super::cli::SceneArgs;
use super::clutter::{self, Episode};
use super::objects::Role;
use super::rig::Rig;
use super::setup::{BenchSetup, object_world, progress_bar, sample_pose};
use super::start::survey;
use super::{Options, TabletopError};
use dinobot::retrieval::cosine;
use perception_proc::object_crop::{self, Fallback};
use perception_proc::pick;
use perception_proc::pipeline::{Bottleneck, Perception, view_of};
use rand::{SeedableRng, rngs::StdRng};
use serde::Serialize;
use shm_types::RgbdImage;
use shm_types::{EmbeddingKind, JobState};
use sim::teacher::{self, TeacherParams};
use std::path::Path;
use std::time::Instant;

/// Flags of `bench retrieval`: the tabletop benches' objects, trials and poses (the same
/// poses as `bench tabletop --seed S`), the sensor noise and the distractors.
#[derive(Debug, Clone, clap::Args)]
pub struct RetrievalArgs {
    /// Objects, trials, poses, output.
    #[command(flatten)]
    pub trials: super::cli::TrialArgs,
    /// Noise and distractors (as `bench tabletop --noise --distractors`).
    #[command(flatten)]
    pub scene: SceneArgs,
}

/// The tabletop options of `args`, without VINN (retrieval only).
pub fn options(args: &RetrievalArgs) -> Options {
    Options {
        vinn: false,
        condition: args.scene.condition(),
        ..args.trials.options()
    }
}

/// One way to embed a view for retrieval.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// CLS of the whole (centre-square) frame.
    Whole,
    /// CLS of the object's crop re-imaged at the input size.
    Crop,
    /// CLS of the crop with the non-object pixels painted grey.
    MaskedCrop,
    /// Crop CLS + whole CLS, normalised.
    CropPlusWhole,
    /// Mean of the crop's foreground patch descriptors, normalised.
    ForegroundMean,
    /// Mean of the whole frame's foreground patch descriptors (no second pass).
    WholeForegroundMean,
    /// Crop foreground mean + crop CLS, normalised.
    ForegroundMeanPlusCrop,
    /// Crop foreground mean + masked crop CLS, normalised.
    ForegroundMeanPlusMasked,
    /// The crop's object patch descriptors as a set, compared by their mean best match
    /// (each patch's highest cosine on the other side, averaged, both ways).
    PatchMatch,
    /// That set compared by best buddies: the share of patches whose nearest patch on the
    /// other side has them as its nearest too.
    BestBuddies,
    /// The patch match and the crop CLS's cosine, averaged (`[perception] embedding =
    /// "crop_patch_set"`).
    PatchMatchPlusCrop,
}

impl Variant {
    /// Every variant, in table order.
    pub const ALL: [Variant; 11] = [
        Variant::Whole,
        Variant::Crop,
        Variant::MaskedCrop,
        Variant::CropPlusWhole,
        Variant::ForegroundMean,
        Variant::WholeForegroundMean,
        Variant::ForegroundMeanPlusCrop,
        Variant::ForegroundMeanPlusMasked,
        Variant::PatchMatch,
        Variant::BestBuddies,
        Variant::PatchMatchPlusCrop,
    ];

    /// The index in [`Variant::ALL`] of the variant an embedding of `kind` is.
    pub fn of_kind(kind: EmbeddingKind) -> usize {
        let v = match kind {
            EmbeddingKind::Whole => Variant::Whole,
            EmbeddingKind::ObjectCrop => Variant::Crop,
            EmbeddingKind::ObjectPatches => Variant::ForegroundMean,
            EmbeddingKind::ObjectPatchSet => Variant::PatchMatchPlusCrop,
            EmbeddingKind::ObjectPatchesCls => Variant::ForegroundMeanPlusCrop,
        };
        Variant::ALL
            .iter()
            .position(|&a| a == v)
            .expect("every kind is a variant")
    }

    /// Column name.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Whole => "whole",
            Variant::Crop => "crop",
            Variant::MaskedCrop => "masked crop",
            Variant::CropPlusWhole => "crop+whole",
            Variant::ForegroundMean => "crop fg mean",
            Variant::WholeForegroundMean => "whole fg mean",
            Variant::ForegroundMeanPlusCrop => "fg mean+crop",
            Variant::ForegroundMeanPlusMasked => "fg+masked",
            Variant::PatchMatch => "patch match",
            Variant::BestBuddies => "best buddies",
            Variant::PatchMatchPlusCrop => "match+crop",
        }
    }

    /// How alike two of its embeddings are: the cosine, or for the patch sets (packed:
    /// `perception_proc::patch_sets::pack`) their set similarity.
    pub fn similarity(self, a: &[f32], b: &[f32]) -> f32 {
        match self {
            Variant::PatchMatch => perception_proc::patch_sets::mean_best_match(a, b),
            Variant::BestBuddies => perception_proc::patch_sets::best_buddies(a, b),
            Variant::PatchMatchPlusCrop => perception_proc::patch_sets::object_similarity(a, b),
            _ => cosine(a, b),
        }
    }
}

/// A view embedded every way (`Variant::ALL` order) and whether it fell back to the whole
/// frame (then every variant is the whole frame's CLS). Empty: not embedded (a start
/// with one blob is not looked at).
#[derive(Default)]
struct Views {
    values: Vec<Vec<f32>>,
    fallback: Option<Fallback>,
}

/// One object's figures.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectRow {
    /// Object name (its image).
    pub object: String,
    /// Class.
    pub class: String,
    /// Train or unseen.
    pub role: Role,
    /// Trials run (started: the object was located).
    pub trials: usize,
    /// Right retrievals per variant (`Variant::ALL` order).
    pub correct: Vec<usize>,
    /// Right retrievals per [`START_VARIANTS`] variant with the demos turned.
    pub correct_turned: Vec<usize>,
    /// Trials whose live view had no object crop (embedded whole by every variant).
    pub fallbacks: usize,
    /// Trials whose object was not located in the overview (not counted).
    pub not_started: usize,
    /// Trials (run) whose start was over a distractor, not the object: wrong for every
    /// variant, whatever they retrieve.
    pub on_distractor: usize,
    /// The class of the demo the default embedding retrieved, per trial run.
    pub retrieved: Vec<String>,
}

/// Accuracy of one variant.
#[derive(Debug, Clone, Serialize)]
pub struct VariantFigures {
    /// The variant.
    pub variant: Variant,
    /// Over every trial.
    pub overall: f64,
    /// Over the training objects' trials.
    pub train: f64,
    /// Over the unseen objects' trials.
    pub unseen: f64,
    /// Median over trials of (best same-class cosine - best other-class cosine): how far
    /// retrieval is from a wrong answer.
    pub margin_median: Option<f64>,
}

/// Accuracy of one variant with the demos turned.
#[derive(Debug, Clone, Serialize)]
pub struct TurnedFigures {
    /// The variant.
    pub variant: Variant,
    /// Over every trial.
    pub overall: f64,
    /// Over the training objects' trials.
    pub train: f64,
    /// Over the unseen objects' trials.
    pub unseen: f64,
}

/// The figures of a run.
#[derive(Debug, Clone, Serialize)]
pub struct RetrievalReport {
    /// Per object.
    pub objects: Vec<ObjectRow>,
    /// Per variant.
    pub variants: Vec<VariantFigures>,
    /// Per [`START_VARIANTS`] variant, with the demos turned.
    pub turned: Vec<TurnedFigures>,
    /// Turns of the demos' crops (`[perception] retrieval_turns`).
    pub turns: usize,
    /// Ways of choosing the trial start's blob, side by side on the same views.
    pub start_rules: Vec<StartRule>,
    /// The default embedding's accuracy per class of the live object, with the classes it
    /// retrieved instead.
    pub per_class: Vec<super::report::ClassRetrieval>,
    /// Trials per object asked for.
    pub trials: usize,
    /// Demos in memory (one per training object).
    pub demos: usize,
    /// Seed.
    pub seed: u64,
    /// Sensor noise on.
    pub noise: bool,
    /// Distractors on the table in every scene (demo and trial).
    pub distractors: usize,
    /// The demos whose bottleneck had no object crop, and why (embedded whole).
    pub demo_fallbacks: Vec<String>,
    /// Every trial start among several blobs: each blob's similarity to every demo.
    pub starts: Vec<StartRecord>,
    /// The demos' classes, in the order of the similarities.
    pub demo_classes: Vec<String>,
    /// For each known negative (an object of a demo's scene other than its demonstrated
    /// one, by the kind the start chooses by), the demo whose scene showed it: the order
    /// of each blob's `negatives`.
    pub negative_demos: Vec<usize>,
    /// Each of [`START_VARIANTS`]' demo-by-demo similarities: how alike the demos are
    /// among themselves (what a hubness correction reads).
    pub demo_similarities: Vec<Vec<Vec<f32>>>,
    /// The embedding retrieval ranks by (`[perception] embedding`): the per-class figures
    /// and the timed default (the trial start chooses among blobs by the kind perception
    /// publishes for it, as `bench tabletop` does).
    #[serde(skip)]
    pub kind: EmbeddingKind,
    /// Its name.
    pub embedding: &'static str,
    /// Model input size.
    pub input_size: usize,
    /// The execution provider the model ran on (`cpu` after a fallback).
    pub provider: &'static str,
    /// Median forward-pass-and-embed time of one view, every variant, ms.
    pub embed_ms_median: Option<f64>,
    /// Median time of one live view's default retrieval embedding alone, ms (what
    /// perception spends per frame without a goal).
    pub default_ms_median: Option<f64>,
    /// Median time of one live view's whole-frame CLS alone, ms.
    pub whole_ms_median: Option<f64>,
    /// Median time of ranking every demo by the default embedding, given the embeddings, ms
    /// (a patch set's similarity costs what a cosine does not).
    pub rank_ms_median: Option<f64>,
    /// Wall time, s.
    pub wall_s: f64,
    /// 1-minute load average at the start (other work on the machine).
    pub load_average: f64,
}

/// Runs the retrieval bench.
pub fn run(config_path: &Path, opts: &Options) -> Result<RetrievalReport, TabletopError> {
    let t0 = Instant::now();
    let load_average = crate::machine::load_average();
    if opts.trials == 0 {
        return Err(TabletopError::Invalid("--trials must be at least 1".into()));
    }
    let BenchSetup {
        bench_file,
        objects,
        scene_path,
        base_scene: base,
        control,
        pcfg,
        mut perception,
        ..
    } = BenchSetup::load(config_path, &opts.objects, opts.split, opts.max_objects)?;
    let params = TeacherParams::default();
    // What `supervisor task` ranks by: the config's `[perception] embedding`.
    let kind = pcfg.embedding.kind();
    let published = kind.published();
    // Distractors come from the whole split, as `bench tabletop` draws them.
    let pool = clutter::pool(&base, &scene_path, &bench_file.objects, |s| {
        opts.split.takes(s)
    })?;
    let train = objects.iter().filter(|o| o.role == Role::Train).count();
    let bar = progress_bar(opts.progress, (train + objects.len() * opts.trials) as u64);
    let mut worlds = objects
        .iter()
        .map(|o| object_world(&base, &scene_path, &control, o))
        .collect::<Result<Vec<_>, _>>()?;
    let mut embed_ms = Vec::new();
    let (mut default_ms, mut whole_ms, mut rank_ms) = (Vec::new(), Vec::new(), Vec::new());

    let mut demos: Vec<(String, Views)> = Vec::new();
    let mut turned: Vec<TurnedDemo> = Vec::new();
    let mut bottlenecks = Vec::new();
    let turns = pcfg.retrieval_turns;
    let mut demo_fallbacks = Vec::new();
    // What each demo scene shows besides its object: (demo, embedding by `published`).
    let mut negatives: Vec<(usize, Vec<f32>)> = Vec::new();
    for (k, (o, world)) in objects.iter().zip(&mut worlds).enumerate() {
        if o.role != Role::Train {
            continue;
        }
        bar.set_message(format!("demo bottleneck: {}", o.name()));
        // As `bench tabletop` records its demo: at the table centre, yaw 0, the demo
        // episode's distractors around it.
        world.sim.scene.set_object_pose(0, 0.0, 0.0, 0.0)?;
        clutter::set_table(
            world,
            &pool,
            opts.condition,
            opts.area_m,
            Episode::Demo.seed(opts.seed, k),
        )?;
        let image = bottleneck_image(world, &params)?;
        let views = timed(&mut embed_ms, || embed_all(&mut perception, &image))?;
        // As `bench tabletop` keeps such a demo: embedded whole (every variant its CLS).
        if let Some(why) = views.fallback {
            demo_fallbacks.push(format!("{}: {why}", o.name()));
        }
        demos.push((o.class.clone(), views));
        bottlenecks.push(perception.bottleneck_from_image(image.clone())?);
        let others = dinobot::retrieval::embed_others(&mut perception, &image, published)
            .map_err(|e| TabletopError::Invalid(e.to_string()))?;
        negatives.extend(others.into_iter().map(|e| (demos.len() - 1, e.values)));
        let t = dinobot::retrieval::embed_turned(&mut perception, &image, &START_KINDS, turns);
        turned.push(t.map_err(|e| TabletopError::Invalid(e.to_string()))?);
        bar.inc(1);
    }
    // The same draws in the same order as `bench tabletop`: the same trial poses.
    let mut rng = StdRng::seed_from_u64(opts.seed);
    let poses: Vec<Vec<(f64, f64, f64)>> = objects
        .iter()
        .map(|_| {
            (0..opts.trials)
                .map(|_| sample_pose(&mut rng, opts))
                .collect()
        })
        .collect();
    let mut rows = Vec::new();
    let mut margins: Vec<Vec<f64>> = vec![Vec::new(); Variant::ALL.len()];
    let mut starts = Vec::new();
    for (k, ((o, world), poses)) in objects.iter().zip(&mut worlds).zip(&poses).enumerate() {
        let mut row = ObjectRow {
            object: o.name(),
            class: o.class.clone(),
            role: o.role,
            trials: 0,
            correct: vec![0; Variant::ALL.len()],
            correct_turned: vec![0; START_KINDS.len()],
            fallbacks: 0,
            not_started: 0,
            on_distractor: 0,
            retrieved: Vec::new(),
        };
        for (n, &(x, y, yaw)) in poses.iter().enumerate() {
            bar.set_message(format!("trial {}/{} on {}", n + 1, opts.trials, o.name()));
            world.sim.scene.set_object_pose(0, x, y, yaw.to_radians())?;
            let seed = Episode::Trial(n).seed(opts.seed, k);
            clutter::set_table(world, &pool, opts.condition, opts.area_m, seed)?;
            // The tabletop's start: with distractors, over the blob most like a demo (at
            // its turns) by the embedding perception publishes. Every blob's view is
            // embedded every way, so the start rules compare on the same views (`starts`).
            // A view that fell back to the whole frame has no score there (as the tabletop's).
            // Each blob's view is also aligned to the demo it is most like (`check`).
            let p = Variant::of_kind(published);
            let k = START_KINDS.iter().position(|&k| k == published);
            // The demo a view is most like, and how much: at the demos' turns when the kind
            // is turned, as they lay otherwise.
            let nearest = |views: &Views| {
                let live = views.values.get(p)?;
                let score = |d: usize| match k {
                    Some(k) => turned_similarity(views, &turned[d], k),
                    None => Variant::ALL[p].similarity(live, &demos[d].1.values[p]),
                };
                (0..demos.len())
                    .map(|d| (d, score(d)))
                    .max_by(|a, b| a.1.total_cmp(&b.1))
            };
            let seen = survey(world, &params, |image| {
                let views = embed_all(&mut perception, image).ok()?;
                views.fallback.is_none().then_some(())?;
                let nearest = nearest(&views);
                let check =
                    nearest.map(|(d, _)| start_check(&mut perception, image, &bottlenecks, d));
                let live = &views.values[p];
                let negatives = (negatives.iter())
                    .map(|(_, n)| perception_proc::object_crop::similarity(published, live, n))
                    .collect();
                Some(Seen {
                    views,
                    likeness: nearest.map_or(f32::MIN, |(_, s)| s),
                    check,
                    negatives,
                })
            })?;
            let chosen = (seen.iter())
                .max_by(|a, b| a.1.likeness.total_cmp(&b.1.likeness))
                .map(|&(pose, _)| pose);
            if seen.len() > 1 {
                starts.push(start_record(
                    o,
                    n,
                    &seen,
                    &world.sim.scene.objects,
                    &demos,
                    &turned,
                ));
            }
            let start = chosen.filter(|&pose| world.go_to(pose, None) == JobState::Done);
            let Some(start) = start else {
                row.not_started += 1;
                bar.inc(1);
                continue;
            };
            let at = start.translation.vector;
            let on_distractor = sim::clutter::on_distractor(&world.sim.scene.objects, [at.x, at.y]);
            let live = world.capture()?;
            let views = timed(&mut embed_ms, || embed_all(&mut perception, &live))?;
            for (kind, times) in [
                (kind, &mut default_ms),
                (EmbeddingKind::Whole, &mut whole_ms),
            ] {
                timed(times, || {
                    dinobot::retrieval::embed_image(&mut perception, &live, kind)
                })
                .map_err(|e| TabletopError::Invalid(e.to_string()))?;
            }
            row.trials += 1;
            row.fallbacks += usize::from(views.fallback.is_some());
            row.on_distractor += usize::from(on_distractor);
            let v = Variant::of_kind(kind);
            // What `supervisor task` ranks by: the default kind at the demos' turns.
            let top = match START_KINDS.iter().position(|&k| k == kind) {
                Some(k) => timed(&mut rank_ms, || top_turned(&views, k, &demos, &turned)),
                None => timed(&mut rank_ms, || top_class(&views.values[v], v, &demos)),
            };
            for k in 0..START_KINDS.len() {
                let right = top_turned(&views, k, &demos, &turned) == Some(o.class.as_str());
                row.correct_turned[k] += usize::from(right && !on_distractor);
            }
            if on_distractor {
                row.retrieved.push(DISTRACTOR_START.to_string());
            } else if let Some(class) = top {
                row.retrieved.push(class.to_string());
            }
            for (v, values) in views.values.iter().enumerate() {
                let (right, margin) = judge(values, v, &o.class, &demos);
                row.correct[v] += usize::from(right && !on_distractor);
                margins[v].extend(margin.filter(|_| !on_distractor));
            }
            bar.inc(1);
        }
        rows.push(row);
    }
    bar.finish_and_clear();
    let demo_similarities = demo_similarities(&demos);
    let variants = Variant::ALL
        .iter()
        .enumerate()
        .map(|(v, &variant)| VariantFigures {
            variant,
            overall: accuracy(&rows, v, |_| true),
            train: accuracy(&rows, v, |r| r.role == Role::Train),
            unseen: accuracy(&rows, v, |r| r.role == Role::Unseen),
            margin_median: super::report::median(margins[v].iter().copied()),
        })
        .collect();
    let turned_figures = (0..START_KINDS.len())
        .map(|k| TurnedFigures {
            variant: START_VARIANTS[k],
            overall: accuracy_of(&rows, |r| r.correct_turned[k], |_| true),
            train: accuracy_of(&rows, |r| r.correct_turned[k], |r| r.role == Role::Train),
            unseen: accuracy_of(&rows, |r| r.correct_turned[k], |r| r.role == Role::Unseen),
        })
        .collect();
    let published_k = START_KINDS.iter().position(|&k| k == published);
    let start_rules = start_rules(&starts, published_k);
    let per_class = per_class(&rows);
    Ok(RetrievalReport {
        objects: rows,
        variants,
        turned: turned_figures,
        turns,
        start_rules,
        per_class,
        trials: opts.trials,
        demos: demos.len(),
        seed: opts.seed,
        noise: opts.condition.noise,
        distractors: opts.condition.distractors,
        demo_fallbacks,
        starts,
        demo_classes: demos.iter().map(|(c, _)| c.clone()).collect(),
        negative_demos: negatives.iter().map(|(d, _)| *d).collect(),
        demo_similarities,
        kind,
        embedding: kind.name(),
        input_size: pcfg.input_size,
        provider: perception.dino().provider().name(),
        embed_ms_median: super::report::median(embed_ms),
        default_ms_median: super::report::median(default_ms),
        whole_ms_median: super::report::median(whole_ms),
        rank_ms_median: super::report::median(rank_ms),
        wall_s: t0.elapsed().as_secs_f64(),
        load_average,
    })
}

/// What the per-class confusions list for a trial started over a distractor.
const DISTRACTOR_START: &str = "(a distractor)";

/// The demo's bottleneck view of the world's object where it is (as `bench tabletop`
/// records its demos: the teacher's bottleneck pose over it).
fn bottleneck_image(world: &mut Rig, params: &TeacherParams) -> Result<RgbdImage, TabletopError> {
    let pose = world.sim.scene.objects[0].world_pose();
    world.reset_arm(&teacher::bottleneck_pose(&pose, params))?;
    world.capture()
}

/// One alignment step from `image` to demo `demo`'s bottleneck, from a fresh start.
fn start_check(
    perception: &mut Perception,
    image: &RgbdImage,
    bottlenecks: &[Bottleneck],
    demo: usize,
) -> StartCheck {
    perception.forget();
    let out = perception.step(
        Some(&bottlenecks[demo]),
        &view_of(image),
        image.world_from_camera.as_ref(),
    );
    perception.forget();
    match out.alignment {
        Ok(a) => {
            let (m, rad) = a.motion_size();
            StartCheck {
                demo,
                stage: Some(a.stage),
                candidates: a.candidates,
                pairs: a.pairs.len(),
                inliers: a.inliers,
                residual_mm: a.residual_m * 1e3,
                confidence: a.confidence(),
                motion: (m * 1e3, rad.to_degrees()),
                error: None,
            }
        }
        Err(e) => StartCheck {
            demo,
            stage: None,
            candidates: 0,
            pairs: 0,
            inliers: 0,
            residual_mm: 0.0,
            confidence: 0.0,
            motion: (0.0, 0.0),
            error: Some(e.to_string()),
        },
    }
}

fn timed<T>(times: &mut Vec<f64>, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let out = f();
    times.push(t.elapsed().as_secs_f64() * 1e3);
    out
}

/// Every variant's embedding of `image` (three forward passes: whole, crop, masked crop),
/// of the object under the gripper when it shows several (as [`dinobot::retrieval::embed_image`]).
fn embed_all(perception: &mut Perception, image: &RgbdImage) -> Result<Views, TabletopError> {
    let view = view_of(image);
    let wfc = image.world_from_camera;
    let (features, _) = perception.features(&view)?;
    let whole = features.cls.clone();
    let sight = perception.sight(&view);
    let aim = pick::grasp_px(image, sight.plane);
    let object = pick::demo_object(&sight, aim).map(|c| &c.cells);
    let window = object_crop::find_window_of(perception, &features, &view, wfc.as_ref(), object)?;
    let window = match window {
        Ok(w) => w,
        Err(why) => {
            return Ok(Views {
                values: vec![whole; Variant::ALL.len()],
                fallback: Some(why),
            });
        }
    };
    let crop = object_crop::crop_features(perception, &view, &window)?;
    let masked = object_crop::masked_crop_cls(perception, &view, &window)?;
    let mask = object_crop::foreground_mask(perception, &crop, &view, wfc.as_ref(), &window);
    let fg = (mask.as_ref())
        .and_then(|m| object_crop::mean_descriptor(&crop, m))
        .unwrap_or_else(|| crop.cls.clone());
    let rows = (mask.as_ref()).map_or_else(Vec::new, |m| object_crop::object_rows(&crop, m));
    let patches = perception_proc::patch_sets::pack(&rows, crop.dim);
    // Exactly as `[perception] embedding = "crop_patch_set"` embeds it.
    let set_crop = (mask.as_ref())
        .and_then(|m| object_crop::patch_set(&crop, m))
        .unwrap_or_default();
    let fused = object_crop::fused(&crop.cls, &whole);
    let whole_fg =
        object_crop::mean_descriptor(&features, &window.mask).unwrap_or_else(|| whole.clone());
    let fg_crop = object_crop::fused(&fg, &crop.cls);
    let fg_masked = object_crop::fused(&fg, &masked);
    Ok(Views {
        values: vec![
            whole,
            crop.cls,
            masked,
            fused,
            fg,
            whole_fg,
            fg_crop,
            fg_masked,
            patches.clone(),
            patches,
            set_crop,
        ],
        fallback: None,
    })
}

/// The class of the demo nearest to `live` by variant `v`.
fn top_class<'a>(live: &[f32], v: usize, demos: &'a [(String, Views)]) -> Option<&'a str> {
    demos
        .iter()
        .map(|(c, d)| (c.as_str(), Variant::ALL[v].similarity(live, &d.values[v])))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(c, _)| c)
}

/// The default embedding's retrievals per live class, as the tabletop report gives them.
fn per_class(rows: &[ObjectRow]) -> Vec<super::report::ClassRetrieval> {
    let classes = super::report::distinct(rows.iter().map(|r| r.class.as_str()));
    let pairs: Vec<(&str, &str)> = (rows.iter())
        .flat_map(|r| r.retrieved.iter().map(|c| (r.class.as_str(), c.as_str())))
        .collect();
    super::report::class_retrievals(&classes, &pairs)
}

/// Whether the best demo by variant `v` is of `class`, and the margin (best same-class
/// cosine minus best other-class cosine; None when either is missing).
fn judge(live: &[f32], v: usize, class: &str, demos: &[(String, Views)]) -> (bool, Option<f64>) {
    let best = |same: bool| {
        demos
            .iter()
            .filter(|(c, _)| (c == class) == same)
            .map(|(_, d)| f64::from(Variant::ALL[v].similarity(live, &d.values[v])))
            .max_by(f64::total_cmp)
    };
    let (same, other) = (best(true), best(false));
    let right = match (same, other) {
        (Some(s), Some(o)) => s > o,
        (Some(_), None) => true,
        _ => false,
    };
    (right, same.zip(other).map(|(s, o)| s - o))
}

fn accuracy(rows: &[ObjectRow], v: usize, keep: impl Fn(&ObjectRow) -> bool) -> f64 {
    accuracy_of(rows, |r| r.correct[v], keep)
}

fn accuracy_of(
    rows: &[ObjectRow],
    right: impl Fn(&ObjectRow) -> usize,
    keep: impl Fn(&ObjectRow) -> bool,
) -> f64 {
    let (right, n) = rows
        .iter()
        .filter(|r| keep(r))
        .fold((0, 0), |(a, b), r| (a + right(r), b + r.trials));
    if n == 0 { 0.0 } else { right as f64 / n as f64 }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A short run through the real model under the targets' condition (noise and two
    /// distractors): every object's trial is accounted for, the report says its condition,
    /// and each training object (its own demo is in memory) retrieves its class.
    #[test]
    fn a_run_with_distractors_retrieves_the_training_objects_class() {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let opts = Options {
            objects: repo.join("bench/tabletop_objects.toml"),
            trials: 1,
            // Two classes: two training objects and one unseen each.
            max_objects: Some(6),
            progress: false,
            condition: super::super::conditions::Condition {
                noise: true,
                distractors: 2,
            },
            ..Options::default()
        };
        let r = run(&repo.join("dinobot.toml"), &opts).unwrap();
        assert_eq!((r.distractors, r.noise, r.objects.len()), (2, true, 6));
        for o in &r.objects {
            assert_eq!(o.trials + o.not_started, 1, "{}", o.object);
            assert!(o.on_distractor <= o.trials);
            assert_eq!(o.correct.len(), Variant::ALL.len());
        }
        let default = &r.variants[Variant::of_kind(r.kind)];
        assert_eq!(default.train, 1.0, "{}", table(&r));
        // The demos turned, side by side, and each way of choosing the start's blob.
        assert_eq!(r.turned.len(), START_VARIANTS.len());
        assert_eq!(r.start_rules.len(), 2 * START_VARIANTS.len() + 1);
        for rule in &r.start_rules {
            assert!(rule.over_distractor <= rule.starts && rule.unseen_starts <= rule.starts);
        }
        // Every blob of a start was aligned to the demo it is most like.
        for b in r.starts.iter().flat_map(|s| &s.blobs) {
            assert_eq!(b.negatives.len(), r.negative_demos.len());
            let check = b.check.as_ref().expect("each blob's view is checked");
            assert!(check.demo < r.demos);
            assert!(check.inliers <= check.pairs && check.pairs <= check.candidates);
            assert_eq!(check.stage.is_none(), check.error.is_some());
        }
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["distractors"], 2);
        assert!(json["starts"].is_array());
        assert!(json["per_class"].is_array());
    }
}
