//! Figures of the closed-loop bench: per variant and case, the table and the JSON.

use crate::bench::stats::Spread;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;

/// Tight tolerance (same-object target): millimetres, degrees.
pub const TIGHT: (f64, f64) = (5.0, 2.0);
/// Loose tolerance (the task's, and the same-class target): millimetres, degrees.
pub const LOOSE: (f64, f64) = (10.0, 5.0);
/// Share of the object's footprint in the camera's image from which a start counts as
/// seeing it: below half, best buddies have little to match and no stage can start.
pub const IN_VIEW: f64 = 0.5;

/// Which demo is the goal.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Case {
    /// The object's own demo.
    #[default]
    SameObject,
    /// The demo of the other object of its class.
    SameClass,
}

impl Case {
    /// The name in tables and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::SameObject => "same_object",
            Self::SameClass => "same_class",
        }
    }

    /// The tolerance its target is stated in, (mm, degrees).
    pub fn tolerance(self) -> (f64, f64) {
        match self {
            Self::SameObject => TIGHT,
            Self::SameClass => LOOSE,
        }
    }
}

/// One servo run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrialRecord {
    /// Variant name.
    pub variant: String,
    /// Goal case.
    pub case: Case,
    /// Trial index within its object and case.
    pub trial: usize,
    /// Live object.
    pub object: String,
    /// Live object's class.
    pub class: String,
    /// Goal demo's object.
    pub goal: String,
    /// True error at the start, mm / degrees.
    pub start_error_mm: f64,
    /// See `start_error_mm`.
    pub start_error_deg: f64,
    /// Share of the object's footprint inside the wrist camera's image at the start (ground
    /// truth): the camera sits 6 cm off the tool axis, so some ±10 cm starts hardly see it.
    pub start_in_view: f64,
    /// The controller ended the servo as converged.
    pub claimed_convergence: bool,
    /// The controller ended the servo as settled, unverified (`control.servo.settle_estimates`).
    pub settled: bool,
    /// How the servo job ended.
    pub outcome: String,
    /// The give-up rule that ended the servo as failed (`JobFailure::name`: "unsure", ...).
    pub failure: Option<String>,
    /// After a claim: the longest run of refined estimates too unsure to converge on before
    /// a confident one, simulated seconds (what `control.servo.unsure_s` must exceed).
    pub longest_unsure_s: Option<f64>,
    /// The longest time between two estimates reaching control, simulated seconds.
    pub longest_estimate_gap_s: f64,
    /// Gaps between estimates as long as control's `estimate_timeout_ms` or longer (control
    /// holds the arm until the next): what pacing must keep at 0.
    pub late_estimates: u32,
    /// Final true translation error, mm.
    pub translation_mm: f64,
    /// Final true rotation error (yaw: the tool stays vertical in 4-DOF), degrees.
    pub yaw_deg: f64,
    /// Estimates the controller applied.
    pub steps: u32,
    /// Simulated servo time, seconds.
    pub servo_s: f64,
    /// CPU seconds spent in perception (all threads).
    pub perception_cpu_s: f64,
    /// Wall seconds spent in perception.
    pub perception_wall_s: f64,
    /// Frames perceived (the applied estimates, the invalid ones and the frame the claim
    /// landed during).
    pub perception_frames: u32,
    /// Perception's stage timings summed over the trial's frames (see [`StageMs`]).
    pub stage_ms: StageMs,
    /// Valid estimates by stage (0 coarse .. 3 photometric).
    pub estimates_per_stage: [u32; 4],
    /// After a claim: whether one more frame from the settled arm passes the same
    /// convergence test (None without a claim). A controller that converges only on two
    /// agreeing estimates, the second from the settled arm, would keep servoing otherwise.
    pub confirmed: Option<bool>,
    /// Frames without a valid estimate, by the status perception gave.
    pub invalid_estimates: BTreeMap<String, u32>,
    /// The last valid estimate (the one convergence was claimed on when it was): stage,
    /// confidence and the remaining motion it estimated (mm, degrees).
    pub last_stage: Option<u32>,
    /// See `last_stage`.
    pub last_confidence: Option<f32>,
    /// See `last_stage`.
    pub last_estimate_mm: Option<f64>,
    /// See `last_stage`.
    pub last_estimate_deg: Option<f64>,
}

/// Perception time by stage, milliseconds (summed over frames, or per frame).
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct StageMs {
    /// Frames that imaged the whole view (the coarse stage ran).
    pub whole_frames: u32,
    /// Frames that ran the refinement (crop forward pass and later stages).
    pub refined_frames: u32,
    /// Model runs of every pass (preprocessing included).
    pub model_ms: f64,
    /// Coarse matching (lifting, foreground, best buddies).
    pub matching_ms: f64,
    /// Coarse RANSAC fit.
    pub fit_ms: f64,
    /// Refinement: crop pass, its matching and fit, dense, photometric, shape cue.
    pub refine_ms: f64,
    /// Whole steps.
    pub total_ms: f64,
}

impl StageMs {
    /// Adds one step's timings.
    pub fn add(&mut self, t: &perception_proc::pipeline::StepTiming) {
        self.whole_frames += u32::from(t.matching_ms > 0.0);
        self.refined_frames += u32::from(t.refine_ms > 0.0);
        self.model_ms += t.preprocess_ms + t.inference_ms;
        self.matching_ms += t.matching_ms;
        self.fit_ms += t.fit_ms;
        self.refine_ms += t.refine_ms;
        self.total_ms += t.total_ms;
    }

    /// Sum of `all`, with the times divided by `frames` (per-frame means).
    fn per_frame<'a>(all: impl Iterator<Item = &'a StageMs>, frames: u32) -> Self {
        let mut s = all.fold(Self::default(), |mut a, b| {
            a.whole_frames += b.whole_frames;
            a.refined_frames += b.refined_frames;
            a.model_ms += b.model_ms;
            a.matching_ms += b.matching_ms;
            a.fit_ms += b.fit_ms;
            a.refine_ms += b.refine_ms;
            a.total_ms += b.total_ms;
            a
        });
        let n = f64::from(frames.max(1));
        for v in [
            &mut s.model_ms,
            &mut s.matching_ms,
            &mut s.fit_ms,
            &mut s.refine_ms,
            &mut s.total_ms,
        ] {
            *v /= n;
        }
        s
    }
}

impl TrialRecord {
    fn within(&self, (mm, deg): (f64, f64)) -> bool {
        self.translation_mm < mm && self.yaw_deg < deg
    }

    /// Converged and within the tolerance.
    pub fn success(&self, tol: (f64, f64)) -> bool {
        self.claimed_convergence && self.within(tol)
    }

    /// Claimed convergence while the true error is outside the tolerance.
    pub fn false_convergence(&self, tol: (f64, f64)) -> bool {
        self.claimed_convergence && !self.within(tol)
    }
}

/// A false convergence, for the report.
#[derive(Debug, Clone, Serialize)]
pub struct FalseConvergence {
    /// Live object.
    pub object: String,
    /// Trial index.
    pub trial: usize,
    /// True error, mm / degrees.
    pub translation_mm: f64,
    /// See `translation_mm`.
    pub yaw_deg: f64,
    /// The stage, confidence and estimated remaining motion convergence was claimed on.
    pub stage: Option<u32>,
    /// See `stage`.
    pub confidence: Option<f32>,
    /// See `stage`.
    pub estimate_mm: Option<f64>,
    /// See `stage`.
    pub estimate_deg: Option<f64>,
    /// Whether a confirming frame from the settled arm also passed.
    pub confirmed: Option<bool>,
}

/// Figures of one variant and case.
#[derive(Debug, Clone, Serialize)]
pub struct CaseStats {
    /// Trials run.
    pub trials: usize,
    /// Share converged within 5 mm and 2°.
    pub success_5mm_2deg: f64,
    /// Share converged within 1 cm and 5°.
    pub success_1cm_5deg: f64,
    /// Share of trials that claimed convergence.
    pub claimed_convergence: f64,
    /// Claimed convergence with the true error outside the case's target tolerance
    /// (same object: 5 mm / 2°; same class: 1 cm / 5°), count.
    pub false_convergence: usize,
    /// Claimed convergence outside 5 mm / 2°, count.
    pub false_convergence_5mm_2deg: usize,
    /// Claimed convergence outside 1 cm / 5°, count.
    pub false_convergence_1cm_5deg: usize,
    /// Share of trials whose servo settled unverified (`control.servo.settle_estimates`).
    pub settled: f64,
    /// Share of trials that settled within 1 cm and 5° (the task would go on, rightly).
    pub settled_within_1cm_5deg: f64,
    /// Settled trials outside the case's target tolerance, count: the settle rule's false
    /// convergences.
    pub settled_outside: usize,
    /// Claims a confirming frame from the settled arm also passes (see
    /// [`TrialRecord::confirmed`]), count.
    pub confirmed_claims: usize,
    /// False convergences (case tolerance) the confirming frame also passes: what a
    /// confirming controller would still claim, count.
    pub false_convergence_confirmed: usize,
    /// Starts with less than [`IN_VIEW`] of the object in the camera's image, count.
    pub starts_out_of_view: usize,
    /// [`Self::success_5mm_2deg`] over the other starts (the object at least half in view).
    pub success_in_view_5mm_2deg: f64,
    /// [`Self::success_1cm_5deg`] over the other starts.
    pub success_in_view_1cm_5deg: f64,
    /// Final true translation error, mm (all trials).
    pub translation_mm: Option<Spread>,
    /// Final true yaw error, degrees (all trials).
    pub yaw_deg: Option<Spread>,
    /// Estimates applied until convergence (converged trials).
    pub steps_to_converge_median: Option<f64>,
    /// Simulated seconds until convergence (converged trials).
    pub time_to_converge_s_median: Option<f64>,
    /// CPU seconds of perception per trial (all threads).
    pub perception_cpu_s_per_trial: Option<Spread>,
    /// Wall seconds of perception per trial.
    pub perception_wall_s_per_trial: Option<Spread>,
    /// Frames perceived per trial.
    pub frames_per_trial: Option<Spread>,
    /// Where a frame's time goes: frame counts summed over the trials, times per frame
    /// (means over every frame of the case).
    pub stage_ms_per_frame: StageMs,
    /// Each false convergence (case tolerance), with what it was claimed on.
    pub false_convergences: Vec<FalseConvergence>,
    /// Failed servos by the controller's rule that ended them (its reason up to the colon).
    pub failures: BTreeMap<String, usize>,
    /// The longest run of unsure refined estimates that a claim came after, simulated
    /// seconds (max over claims): `control.servo.unsure_s` must stay above it.
    pub longest_unsure_s: Option<f64>,
    /// The longest time between two estimates reaching control (max over trials), seconds.
    pub longest_estimate_gap_s: Option<f64>,
    /// Gaps at or over control's estimate timeout, summed over the trials.
    pub late_estimates: u32,
}

impl CaseStats {
    /// Of the trials of one case.
    pub fn of(trials: &[&TrialRecord], case: Case) -> Self {
        let n = trials.len();
        let share = |f: &dyn Fn(&TrialRecord) -> bool| {
            if n == 0 {
                f64::NAN
            } else {
                trials.iter().filter(|t| f(t)).count() as f64 / n as f64
            }
        };
        let count = |tol| trials.iter().filter(|t| t.false_convergence(tol)).count();
        let in_view: Vec<&&TrialRecord> = trials
            .iter()
            .filter(|t| t.start_in_view >= IN_VIEW)
            .collect();
        let share_in_view = |tol| {
            let ok = in_view.iter().filter(|t| t.success(tol)).count();
            ok as f64 / in_view.len() as f64
        };
        let converged: Vec<&&TrialRecord> =
            trials.iter().filter(|t| t.claimed_convergence).collect();
        Self {
            trials: n,
            success_5mm_2deg: share(&|t| t.success(TIGHT)),
            success_1cm_5deg: share(&|t| t.success(LOOSE)),
            claimed_convergence: share(&|t| t.claimed_convergence),
            settled: share(&|t| t.settled),
            settled_within_1cm_5deg: share(&|t| t.settled && t.within(LOOSE)),
            settled_outside: trials
                .iter()
                .filter(|t| t.settled && !t.within(case.tolerance()))
                .count(),
            false_convergence: count(case.tolerance()),
            false_convergence_5mm_2deg: count(TIGHT),
            false_convergence_1cm_5deg: count(LOOSE),
            starts_out_of_view: n - in_view.len(),
            success_in_view_5mm_2deg: share_in_view(TIGHT),
            success_in_view_1cm_5deg: share_in_view(LOOSE),
            confirmed_claims: trials.iter().filter(|t| t.confirmed == Some(true)).count(),
            false_convergence_confirmed: trials
                .iter()
                .filter(|t| t.false_convergence(case.tolerance()) && t.confirmed == Some(true))
                .count(),
            translation_mm: Spread::of(trials.iter().map(|t| t.translation_mm)),
            yaw_deg: Spread::of(trials.iter().map(|t| t.yaw_deg)),
            steps_to_converge_median: Spread::of(converged.iter().map(|t| f64::from(t.steps)))
                .map(|s| s.median),
            time_to_converge_s_median: Spread::of(converged.iter().map(|t| t.servo_s))
                .map(|s| s.median),
            perception_cpu_s_per_trial: Spread::of(trials.iter().map(|t| t.perception_cpu_s)),
            perception_wall_s_per_trial: Spread::of(trials.iter().map(|t| t.perception_wall_s)),
            frames_per_trial: Spread::of(trials.iter().map(|t| f64::from(t.perception_frames))),
            stage_ms_per_frame: StageMs::per_frame(
                trials.iter().map(|t| &t.stage_ms),
                trials.iter().map(|t| t.perception_frames).sum(),
            ),
            false_convergences: trials
                .iter()
                .filter(|t| t.false_convergence(case.tolerance()))
                .map(|t| FalseConvergence {
                    object: t.object.clone(),
                    trial: t.trial,
                    translation_mm: t.translation_mm,
                    yaw_deg: t.yaw_deg,
                    stage: t.last_stage,
                    confidence: t.last_confidence,
                    estimate_mm: t.last_estimate_mm,
                    estimate_deg: t.last_estimate_deg,
                    confirmed: t.confirmed,
                })
                .collect(),
            failures: failures(trials),
            longest_unsure_s: trials
                .iter()
                .filter_map(|t| t.longest_unsure_s)
                .reduce(f64::max),
            longest_estimate_gap_s: trials
                .iter()
                .map(|t| t.longest_estimate_gap_s)
                .reduce(f64::max),
            late_estimates: trials.iter().map(|t| t.late_estimates).sum(),
        }
    }
}

/// Failed trials counted by rule: "unsure", "stalled", "blind", ...
fn failures(trials: &[&TrialRecord]) -> BTreeMap<String, usize> {
    let mut by_rule = BTreeMap::new();
    for rule in trials.iter().filter_map(|t| t.failure.clone()) {
        *by_rule.entry(rule).or_default() += 1;
    }
    by_rule
}

/// Figures of one variant.
#[derive(Debug, Clone, Serialize)]
pub struct VariantReport {
    /// Highest stage perception ran.
    pub max_stage: u8,
    /// Lowest stage the controller converged on.
    pub converge_min_stage: u32,
    /// Goal = the object's own demo.
    pub same_object: CaseStats,
    /// Goal = the other object of the class.
    pub same_class: CaseStats,
    /// The same two cases per class of the live object.
    pub per_class: BTreeMap<String, ClassCases>,
}

/// One class's two cases.
#[derive(Debug, Clone, Serialize)]
pub struct ClassCases {
    /// Goal = the object's own demo.
    pub same_object: CaseStats,
    /// Goal = the other object of the class.
    pub same_class: CaseStats,
}

/// How the bench ran.
#[derive(Debug, Clone, Serialize)]
pub struct Settings {
    /// Bench object file.
    pub objects_file: String,
    /// Objects used (pairs of a class).
    pub objects: Vec<String>,
    /// Trials per object and case.
    pub trials: usize,
    /// Seed.
    pub seed: u64,
    /// Model input side.
    pub input_size: usize,
    /// ONNX Runtime threads.
    pub threads: usize,
    /// The execution provider the model ran on (`cpu` after a fallback).
    pub provider: &'static str,
    /// Largest start offset along x and y, mm.
    pub max_offset_mm: f64,
    /// Largest start yaw, degrees.
    pub max_yaw_deg: f64,
    /// The controller's convergence thresholds on an estimate's step, mm / degrees.
    pub converge_mm: f64,
    /// See `converge_mm`.
    pub converge_deg: f64,
    /// Sensor noise on.
    pub noise: bool,
    /// Distractors per scene.
    pub distractors: usize,
}

/// The whole report: `{"<variant>": {"same_object": {...}, "same_class": {...}}, ...}`.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Per variant, by name.
    #[serde(flatten)]
    pub variants: BTreeMap<String, VariantReport>,
    /// Variant names in table order.
    pub variant_order: Vec<String>,
    /// How it ran.
    pub settings: Settings,
    /// Wall time of the whole bench, seconds.
    pub wall_s: f64,
    /// 1-minute load average at the start.
    pub load_average: f64,
    /// Every trial.
    pub trials: Vec<TrialRecord>,
}

impl Report {
    /// Groups `records` per variant (`names`, with their (max stage, converge stage)) and case.
    pub fn new(
        names: &[&str],
        plans: &[(u8, u32)],
        records: Vec<TrialRecord>,
        settings: Settings,
        wall_s: f64,
        load_average: f64,
    ) -> Self {
        let mut variants = BTreeMap::new();
        for (name, &(max_stage, converge_min_stage)) in names.iter().zip(plans) {
            let of_class = |case: Case, class: Option<&str>| {
                let t: Vec<&TrialRecord> = records
                    .iter()
                    .filter(|r| r.variant == *name && r.case == case)
                    .filter(|r| class.is_none_or(|c| r.class == c))
                    .collect();
                CaseStats::of(&t, case)
            };
            let of = |case: Case| of_class(case, None);
            let mut classes: Vec<&str> = records.iter().map(|r| r.class.as_str()).collect();
            classes.sort_unstable();
            classes.dedup();
            let per_class = classes
                .into_iter()
                .map(|c| {
                    let cases = ClassCases {
                        same_object: of_class(Case::SameObject, Some(c)),
                        same_class: of_class(Case::SameClass, Some(c)),
                    };
                    (c.to_string(), cases)
                })
                .collect();
            variants.insert(
                name.to_string(),
                VariantReport {
                    max_stage,
                    converge_min_stage,
                    same_object: of(Case::SameObject),
                    same_class: of(Case::SameClass),
                    per_class,
                },
            );
        }
        Self {
            variants,
            variant_order: names.iter().map(|n| n.to_string()).collect(),
            settings,
            wall_s,
            load_average,
            trials: records,
        }
    }

    /// The terminal table, targets beside the final pipeline's figures.
    pub fn table(&self) -> String {
        let s = &self.settings;
        let mut out = format!(
            "closed-loop alignment, 4-DOF, simulated: {} trials per object and case, objects {}, \
             starts within ±{:.0} mm and ±{:.0}°, input {}, {} ORT threads, provider {}; wall \
             {:.0} s, load average {:.2} at start\n",
            s.trials,
            s.objects.join(", "),
            s.max_offset_mm,
            s.max_yaw_deg,
            s.input_size,
            s.threads,
            s.provider,
            self.wall_s,
            self.load_average
        );
        let _ = writeln!(
            out,
            "condition: sensor noise {}, {} distractors per scene",
            if s.noise { "on" } else { "off" },
            s.distractors
        );
        let _ = writeln!(
            out,
            "{:<12} {:<12} {:>6} {:>7} {:>7} {:>7} {:>11} {:>11} {:>6} {:>6} {:>11}",
            "VARIANT",
            "CASE",
            "CONV",
            "5mm/2°",
            "1cm/5°",
            "FALSE",
            "mm med/p90",
            "° med/p90",
            "STEPS",
            "SIM s",
            "CPU s/trial"
        );
        for name in &self.variant_order {
            let Some(v) = self.variants.get(name) else {
                continue;
            };
            for (case, c) in [
                (Case::SameObject, &v.same_object),
                (Case::SameClass, &v.same_class),
            ] {
                let _ = writeln!(
                    out,
                    "{:<12} {:<12} {:>6} {:>7} {:>7} {:>7} {:>11} {:>11} {:>6} {:>6} {:>11}",
                    format!("{name} ({})", v.max_stage),
                    case.name(),
                    pct(c.claimed_convergence),
                    pct(c.success_5mm_2deg),
                    pct(c.success_1cm_5deg),
                    format!("{}/{}", c.false_convergence, c.false_convergence_confirmed),
                    spread(c.translation_mm, 1),
                    spread(c.yaw_deg, 1),
                    opt(c.steps_to_converge_median, 0),
                    opt(c.time_to_converge_s_median, 1),
                    opt(c.perception_cpu_s_per_trial.map(|s| s.median), 2),
                );
            }
        }
        let _ = writeln!(
            out,
            "CONV: servo claimed convergence; 5mm/2°, 1cm/5°: converged within; FALSE: claimed \
             outside the case's target tolerance (same object 5 mm/2°, same class 1 cm/5°) / \
             of those, how many a confirming frame from the settled arm also passed; \
             errors from ground truth; CPU s: perception, all threads, median per trial."
        );
        self.time_lines(&mut out);
        self.ending_lines(&mut out);
        self.view_lines(&mut out);
        self.false_lines(&mut out);
        self.targets(&mut out);
        out
    }

    /// Every (variant name, case, figures) in the report's order.
    fn cases(&self) -> impl Iterator<Item = (&String, Case, &CaseStats)> {
        self.variant_order.iter().flat_map(move |name| {
            self.variants.get(name).into_iter().flat_map(move |v| {
                [
                    (name, Case::SameObject, &v.same_object),
                    (name, Case::SameClass, &v.same_class),
                ]
            })
        })
    }

    /// Where perception's time per trial goes: frames, and each frame's stages.
    fn time_lines(&self, out: &mut String) {
        for (name, case, c) in self.cases() {
            let t = &c.stage_ms_per_frame;
            let median = |s: Option<Spread>, d| opt(s.map(|s| s.median), d);
            let _ = writeln!(
                out,
                "time: {name} {}: {} frames, {} CPU s, {} wall s per trial (medians); per \
                     frame {:.0} ms wall: model {:.0}, coarse matching {:.0}, coarse fit {:.0}, \
                     refinement {:.0} (crop pass included); whole-frame passes on {} frames, \
                     refinement on {}",
                case.name(),
                median(c.frames_per_trial, 0),
                median(c.perception_cpu_s_per_trial, 2),
                median(c.perception_wall_s_per_trial, 2),
                t.total_ms,
                t.model_ms,
                t.matching_ms,
                t.fit_ms,
                t.refine_ms,
                t.whole_frames,
                t.refined_frames,
            );
        }
    }

    /// How the servos that failed ended, and how long claims were preceded by unsure estimates.
    fn ending_lines(&self, out: &mut String) {
        for (name, case, c) in self.cases() {
            let failed: Vec<String> = c.failures.iter().map(|(r, n)| format!("{n} {r}")).collect();
            let failed = if failed.is_empty() {
                "none".to_string()
            } else {
                failed.join(", ")
            };
            let _ = writeln!(
                out,
                "endings: {name} {}: failed {failed}; settled unverified {} ({} within 1 cm / 5°, \
                 {} outside the case's tolerance); longest unsure run before a claim {} s; \
                 longest gap between estimates {} s, {} at or over control's estimate timeout",
                case.name(),
                pct(c.settled),
                pct(c.settled_within_1cm_5deg),
                c.settled_outside,
                opt(c.longest_unsure_s, 2),
                opt(c.longest_estimate_gap_s, 2),
                c.late_estimates,
            );
        }
    }

    /// How many starts hardly saw the object, and the success rates without them (the
    /// targets above still count every start).
    fn view_lines(&self, out: &mut String) {
        for (name, case, c) in self.cases() {
            if c.starts_out_of_view == 0 {
                continue;
            }
            let _ = writeln!(
                out,
                "in view: {name} {}: {} of {} starts had less than half of the object in the \
                 camera's image; over the others {} within 5 mm/2°, {} within 1 cm/5°",
                case.name(),
                c.starts_out_of_view,
                c.trials,
                pct(c.success_in_view_5mm_2deg),
                pct(c.success_in_view_1cm_5deg),
            );
        }
    }

    fn false_lines(&self, out: &mut String) {
        for (name, case, c) in self.cases() {
            for f in &c.false_convergences {
                let _ = writeln!(
                    out,
                    "false convergence: {name} {} {} #{}: true {:.1} mm {:.1}°, claimed on \
                         stage {} confidence {} estimating {} mm {}°; confirming frame {}",
                    case.name(),
                    f.object,
                    f.trial,
                    f.translation_mm,
                    f.yaw_deg,
                    f.stage.map_or("-".into(), |s| s.to_string()),
                    f.confidence.map_or("-".into(), |c| format!("{c:.2}")),
                    opt(f.estimate_mm, 1),
                    opt(f.estimate_deg, 2),
                    match f.confirmed {
                        Some(true) => "agreed",
                        Some(false) => "disagreed",
                        None => "-",
                    },
                );
            }
        }
    }

    fn targets(&self, out: &mut String) {
        let Some(f) = self.variants.get("final") else {
            return;
        };
        let mark = |ok: bool| if ok { "met" } else { "MISSED" };
        let (so, sc) = (&f.same_object, &f.same_class);
        let cpu = so
            .perception_cpu_s_per_trial
            .into_iter()
            .chain(sc.perception_cpu_s_per_trial)
            .map(|s| s.median)
            .fold(0.0, f64::max);
        let _ = writeln!(
            out,
            "targets (final): same object >= 95% within 5 mm/2°: {} ({}); same class >= 80% \
             within 1 cm/5°: {} ({}); false convergence 0: {} ({}); perception <= 2 s per \
             trial: {} ({cpu:.2} s CPU median)",
            mark(so.success_5mm_2deg >= 0.95),
            pct(so.success_5mm_2deg),
            mark(sc.success_1cm_5deg >= 0.80),
            pct(sc.success_1cm_5deg),
            mark(so.false_convergence + sc.false_convergence == 0),
            so.false_convergence + sc.false_convergence,
            mark(cpu <= 2.0),
        );
    }
}

fn pct(v: f64) -> String {
    if v.is_finite() {
        format!("{:.0}%", v * 100.0)
    } else {
        "-".into()
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |v| format!("{v:.digits$}"))
}

fn spread(s: Option<Spread>, digits: usize) -> String {
    s.map_or("-".into(), |s| {
        format!("{:.digits$}/{:.digits$}", s.median, s.p90)
    })
}

#[cfg(test)]
#[path = "report_tests.rs"]
mod tests;
