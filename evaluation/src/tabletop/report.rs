//! Trial outcomes, their statistics per object and per group, the printed table and the JSON.

use super::conditions::Condition;
use super::objects::Role;
use serde::Serialize;
use std::fmt::Write;

/// Which method a trial ran.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Retrieve, align, replay (one demo per training object).
    Dinobot,
    /// Nearest-neighbour baseline (several demos per training object).
    Vinn,
}

/// One trial, judged from the simulator's ground truth.
#[derive(Debug, Clone, Serialize)]
pub struct Trial {
    /// Method.
    pub method: Method,
    /// Index of the object in the bench file.
    pub object: usize,
    /// Whether the task succeeded (grasp within tolerance of the demo's, ground truth).
    pub success: bool,
    /// Tool-to-demo-grasp translation error when the gripper closed, mm (None: never closed).
    pub grasp_error_mm: Option<f64>,
    /// Same, rotation, degrees.
    pub grasp_error_deg: Option<f64>,
    /// DINOBot: bottleneck pose error after alignment, mm.
    pub align_error_mm: Option<f64>,
    /// DINOBot: same, degrees.
    pub align_error_deg: Option<f64>,
    /// Perception steps used (DINOBot: servo estimates applied; VINN: policy queries).
    pub iterations: u32,
    /// Simulated time of the servo (DINOBot) or of the whole policy run (VINN), s.
    pub servo_time_s: f64,
    /// DINOBot: whether the retrieved demo is of the live object's class.
    pub retrieval_correct: Option<bool>,
    /// DINOBot: the retrieved demo's class.
    pub retrieved_class: Option<String>,
    /// Whether the gripper closed on a distractor instead of the object (ground truth).
    pub grasped_distractor: bool,
    /// DINOBot: the servo settled unverified (`control.servo.settle_estimates`) and the replay ran.
    pub settled: bool,
    /// DINOBot: the servo claimed convergence (ended `Done`: a confident estimate within
    /// the converge limits) and the replay ran.
    pub claimed: bool,
    /// How the run ended, for the log ("servo Failed", "replay Done", ...).
    pub outcome: String,
}

impl Trial {
    /// A trial of `method` on object `object` that has not run yet (judged a failure).
    pub fn pending(method: Method, object: usize) -> Self {
        Self {
            method,
            object,
            success: false,
            grasp_error_mm: None,
            grasp_error_deg: None,
            align_error_mm: None,
            align_error_deg: None,
            iterations: 0,
            servo_time_s: 0.0,
            retrieval_correct: None,
            retrieved_class: None,
            grasped_distractor: false,
            settled: false,
            claimed: false,
            outcome: String::new(),
        }
    }
}

/// Figures of a set of trials.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Stats {
    /// Trials.
    pub trials: usize,
    /// Successes.
    pub successes: usize,
    /// successes / trials (0 when there are none).
    pub success_rate: f64,
    /// Median alignment translation error, mm (trials that aligned at all).
    pub align_error_mm_median: Option<f64>,
    /// Median alignment rotation error, degrees.
    pub align_error_deg_median: Option<f64>,
    /// Median grasp translation error, mm (trials whose gripper closed).
    pub grasp_error_mm_median: Option<f64>,
    /// Median grasp rotation error, degrees.
    pub grasp_error_deg_median: Option<f64>,
    /// Median perception iterations.
    pub iterations_median: Option<f64>,
    /// Median simulated servo / policy time, s.
    pub servo_time_s_median: Option<f64>,
    /// Trials whose gripper closed on a distractor instead of the object.
    pub distractor_grasps: usize,
    /// Trials whose servo settled unverified (`control.servo.settle_estimates`) and went on to the
    /// replay; their successes are among `successes`.
    pub settled: usize,
    /// Settled trials that failed: the unverified pose was outside the tolerance (the
    /// settle rule's false convergences).
    pub settled_failures: usize,
    /// Trials whose servo claimed convergence and that failed the judge: false
    /// convergences (the arm went on sure of a wrong pose; the targets want none).
    pub false_convergences: usize,
}

/// Median of the finite values ([`node::stats::median`]).
pub use node::stats::median;

impl Stats {
    /// Figures of `trials`.
    pub fn of<'a>(trials: impl IntoIterator<Item = &'a Trial> + Clone) -> Self {
        let all: Vec<&Trial> = trials.into_iter().collect();
        let successes = all.iter().filter(|t| t.success).count();
        Self {
            trials: all.len(),
            successes,
            success_rate: if all.is_empty() {
                0.0
            } else {
                successes as f64 / all.len() as f64
            },
            align_error_mm_median: median(all.iter().filter_map(|t| t.align_error_mm)),
            align_error_deg_median: median(all.iter().filter_map(|t| t.align_error_deg)),
            grasp_error_mm_median: median(all.iter().filter_map(|t| t.grasp_error_mm)),
            grasp_error_deg_median: median(all.iter().filter_map(|t| t.grasp_error_deg)),
            iterations_median: median(all.iter().map(|t| f64::from(t.iterations))),
            servo_time_s_median: median(all.iter().map(|t| t.servo_time_s)),
            distractor_grasps: all.iter().filter(|t| t.grasped_distractor).count(),
            settled: all.iter().filter(|t| t.settled).count(),
            settled_failures: all.iter().filter(|t| t.settled && !t.success).count(),
            false_convergences: all.iter().filter(|t| t.claimed && !t.success).count(),
        }
    }
}

/// One object's figures.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectStats {
    /// Short name.
    pub name: String,
    /// Class.
    pub class: String,
    /// Train or unseen.
    pub role: Role,
    /// Figures.
    #[serde(flatten)]
    pub stats: Stats,
}

/// A method's figures.
#[derive(Debug, Clone, Serialize)]
pub struct MethodReport {
    /// Training objects.
    pub train: Stats,
    /// Unseen objects.
    pub unseen: Stats,
    /// Per object, in bench file order.
    pub objects: Vec<ObjectStats>,
    /// Per class, in bench file order.
    pub per_class: Vec<ClassStats>,
}

/// One class's figures.
#[derive(Debug, Clone, Serialize)]
pub struct ClassStats {
    /// Class.
    pub class: String,
    /// Its training objects' trials (the same object as demonstrated).
    pub train: Stats,
    /// Its unseen objects' trials (another object of the class).
    pub unseen: Stats,
}

/// How retrieval did on one class's live objects.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ClassRetrieval {
    /// The live objects' class.
    pub class: String,
    /// Trials judged.
    pub trials: usize,
    /// Fraction that retrieved a demo of this class.
    pub accuracy: f64,
    /// The other classes retrieved instead, with how often, most frequent first.
    pub confused_with: Vec<(String, usize)>,
}

impl ClassRetrieval {
    /// The confusions as the reports print them: "class xN, ..." (empty without any).
    pub fn confusions(&self) -> String {
        let each: Vec<String> = (self.confused_with.iter())
            .map(|(k, n)| format!("{k} x{n}"))
            .collect();
        each.join(", ")
    }
}

/// How the bench was run (printed and written with the figures).
#[derive(Debug, Clone, Serialize)]
pub struct Settings {
    /// Bench object file.
    pub objects_file: String,
    /// Trials per object and method.
    pub trials: usize,
    /// Seed of the trial poses.
    pub seed: u64,
    /// VINN demos per training object.
    pub vinn_demos: usize,
    /// VINN's k.
    pub vinn_k: usize,
    /// Model input size.
    pub input_size: usize,
    /// The execution provider the model ran on (`cpu` after a fallback).
    pub provider: &'static str,
    /// How the arm starts each trial.
    pub start: String,
    /// Success tolerance, mm and degrees.
    pub tolerance_mm: f64,
    /// Success tolerance, degrees.
    pub tolerance_deg: f64,
    /// Sensor noise on (the top-level figures' condition).
    pub noise: bool,
    /// Distractors per scene (the top-level figures' condition).
    pub distractors: usize,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// DINOBot's figures.
    pub dinobot: MethodReport,
    /// VINN's figures (absent when VINN was skipped).
    pub vinn: Option<MethodReport>,
    /// Fraction of DINOBot trials whose retrieved demo is of the live object's class.
    pub retrieval_accuracy: f64,
    /// The same per class, with the confusions.
    pub retrieval_per_class: Vec<ClassRetrieval>,
    /// Settings.
    pub settings: Settings,
    /// Median perception step time (inference + matching + fit), ms, as measured.
    pub perception_ms_median: Option<f64>,
    /// Wall time of the whole bench, s.
    pub wall_s: f64,
    /// 1-minute load average at the start.
    pub load_average: f64,
    /// Every trial (of the last condition run).
    pub trials: Vec<Trial>,
    /// Each condition's figures, keyed by its name (clean, noise, distractors, both), in
    /// run order; the top-level figures are the last one's.
    #[serde(serialize_with = "by_name")]
    pub per_condition: Vec<ConditionReport>,
}

/// Builds a method's figures from its trials; `objects` gives (name, class, role) per index.
pub fn method_report(
    trials: &[Trial],
    method: Method,
    objects: &[(String, String, Role)],
) -> MethodReport {
    let of = |f: &dyn Fn(&Trial) -> bool| {
        Stats::of(trials.iter().filter(|t| t.method == method && f(t)))
    };
    let role_of = |t: &Trial| objects.get(t.object).map(|o| o.2);
    let class_of = |t: &Trial| objects.get(t.object).map(|o| o.1.as_str());
    MethodReport {
        per_class: classes_in_order(objects)
            .into_iter()
            .map(|class| ClassStats {
                train: of(&|t| class_of(t) == Some(class) && role_of(t) == Some(Role::Train)),
                unseen: of(&|t| class_of(t) == Some(class) && role_of(t) == Some(Role::Unseen)),
                class: class.to_string(),
            })
            .collect(),
        train: of(&|t| role_of(t) == Some(Role::Train)),
        unseen: of(&|t| role_of(t) == Some(Role::Unseen)),
        objects: objects
            .iter()
            .enumerate()
            .map(|(i, (name, class, role))| ObjectStats {
                name: name.clone(),
                class: class.clone(),
                role: *role,
                stats: of(&|t| t.object == i),
            })
            .collect(),
    }
}

/// The classes of `objects` (name, class, role), each once, in order.
fn classes_in_order(objects: &[(String, String, Role)]) -> Vec<&str> {
    distinct(objects.iter().map(|o| o.1.as_str()))
}

/// `classes` each once, in the order they first come.
pub(crate) fn distinct<'a>(classes: impl IntoIterator<Item = &'a str>) -> Vec<&'a str> {
    let mut out: Vec<&str> = Vec::new();
    for class in classes {
        if !out.contains(&class) {
            out.push(class);
        }
    }
    out
}

/// Retrieval per live class, with the classes retrieved instead.
pub fn retrieval_per_class(
    trials: &[Trial],
    objects: &[(String, String, Role)],
) -> Vec<ClassRetrieval> {
    let pairs: Vec<(&str, &str)> = trials
        .iter()
        .filter_map(|t| {
            Some((
                objects.get(t.object)?.1.as_str(),
                t.retrieved_class.as_deref()?,
            ))
        })
        .collect();
    class_retrievals(&classes_in_order(objects), &pairs)
}

/// Retrieval per class of `classes` from (live class, retrieved class) pairs.
pub fn class_retrievals(classes: &[&str], pairs: &[(&str, &str)]) -> Vec<ClassRetrieval> {
    classes
        .iter()
        .map(|&class| {
            let retrieved: Vec<&str> = (pairs.iter())
                .filter(|(live, _)| *live == class)
                .map(|(_, got)| *got)
                .collect();
            let right = retrieved.iter().filter(|&&c| c == class).count();
            let mut confused_with: Vec<(String, usize)> = Vec::new();
            for other in retrieved.iter().filter(|&&c| c != class) {
                match confused_with.iter_mut().find(|(c, _)| c == other) {
                    Some((_, n)) => *n += 1,
                    None => confused_with.push((other.to_string(), 1)),
                }
            }
            confused_with.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
            ClassRetrieval {
                class: class.to_string(),
                trials: retrieved.len(),
                accuracy: if retrieved.is_empty() {
                    0.0
                } else {
                    right as f64 / retrieved.len() as f64
                },
                confused_with,
            }
        })
        .collect()
}

/// Fraction of DINOBot trials that retrieved a demo of the right class.
pub fn retrieval_accuracy(trials: &[Trial]) -> f64 {
    let judged: Vec<bool> = trials.iter().filter_map(|t| t.retrieval_correct).collect();
    if judged.is_empty() {
        return 0.0;
    }
    judged.iter().filter(|&&c| c).count() as f64 / judged.len() as f64
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.digits$}"))
}

fn row(out: &mut String, method: &str, name: &str, s: &Stats) {
    let _ = writeln!(
        out,
        "{method:<8} {name:<30} {:>3}/{:<3} {:>5.2} {:>8} {:>7} {:>8} {:>7} {:>6} {:>7}",
        s.successes,
        s.trials,
        s.success_rate,
        opt(s.align_error_mm_median, 1),
        opt(s.align_error_deg_median, 1),
        opt(s.grasp_error_mm_median, 1),
        opt(s.grasp_error_deg_median, 1),
        opt(s.iterations_median, 0),
        opt(s.servo_time_s_median, 1),
    );
}

/// The printed table.
pub fn table(r: &Report) -> String {
    let mut out = String::new();
    let s = &r.settings;
    let _ = writeln!(
        out,
        "tabletop protocol (simulated): {} trials per object and method, seed {}, input {}, \
         provider {}, objects from {}; load average {:.2} at start",
        s.trials, s.seed, s.input_size, s.provider, s.objects_file, r.load_average
    );
    let _ = writeln!(out, "start: {}", s.start);
    let _ = writeln!(
        out,
        "condition: sensor noise {}, {} distractors per scene",
        if s.noise { "on" } else { "off" },
        s.distractors
    );
    let _ = writeln!(
        out,
        "{:<8} {:<30} {:>7} {:>5} {:>8} {:>7} {:>8} {:>7} {:>6} {:>7}",
        "METHOD",
        "OBJECT (class, role)",
        "OK",
        "RATE",
        "ALIGN mm",
        "deg",
        "GRASP mm",
        "deg",
        "ITERS",
        "SERVO s"
    );
    let mut methods = vec![("dinobot", &r.dinobot)];
    if let Some(v) = &r.vinn {
        methods.push(("vinn", v));
    }
    for (name, m) in &methods {
        for o in &m.objects {
            let role = match o.role {
                Role::Train => "train",
                Role::Unseen => "unseen",
                Role::Distractor => "distractor",
            };
            row(
                &mut out,
                name,
                &format!("{} ({}, {role})", o.name, o.class),
                &o.stats,
            );
        }
        row(&mut out, name, "ALL TRAIN", &m.train);
        row(&mut out, name, "ALL UNSEEN", &m.unseen);
    }
    if r.dinobot.per_class.len() > 1 {
        let _ = writeln!(
            out,
            "per class (same object = train; another of the class = unseen):"
        );
        for (name, m) in &methods {
            for c in &m.per_class {
                row(&mut out, name, &format!("{} train", c.class), &c.train);
                row(&mut out, name, &format!("{} unseen", c.class), &c.unseen);
            }
        }
    }
    for c in r
        .retrieval_per_class
        .iter()
        .filter(|c| !c.confused_with.is_empty())
    {
        let _ = writeln!(
            out,
            "retrieval on {}: {:.2} of {}, retrieved instead: {}",
            c.class,
            c.accuracy,
            c.trials,
            c.confusions()
        );
    }
    let _ = writeln!(
        out,
        "medians per column; ALIGN = tool pose at the end of the servo vs the demo's bottleneck \
         pose moved with the object; GRASP = tool pose at gripper close vs the demo's, relative \
         to the object; success = GRASP within {} mm and {} deg (ground truth); ITERS = \
         estimates applied (VINN: policy queries); SERVO s = simulated time",
        s.tolerance_mm, s.tolerance_deg
    );
    let _ = writeln!(
        out,
        "retrieval accuracy (retrieved demo of the live object's class): {:.2}; perception step \
         median {} ms; wall time {:.0} s",
        r.retrieval_accuracy,
        opt(r.perception_ms_median, 0),
        r.wall_s
    );
    let _ = writeln!(
        out,
        "false convergence (the servo claimed, the judge failed it): DINOBot train {}, unseen {} \
         (target 0)",
        r.dinobot.train.false_convergences, r.dinobot.unseen.false_convergences
    );
    for (group, s) in [("train", &r.dinobot.train), ("unseen", &r.dinobot.unseen)] {
        if s.settled > 0 {
            let _ = writeln!(
                out,
                "DINOBot {group}: {} servos settled unverified (control.servo.settle_estimates) and went \
                 on to the replay, {} of them outside the tolerance",
                s.settled, s.settled_failures
            );
        }
    }
    let verdict = |s: &Stats, want: f64| match s.trials {
        0 => "no trials".to_string(),
        _ if s.success_rate >= want => format!("met ({:.2})", s.success_rate),
        _ => format!("MISSED ({:.2})", s.success_rate),
    };
    let _ = writeln!(
        out,
        "target: DINOBot success >= 0.9 on training objects: {}; >= 0.8 on unseen: {}",
        verdict(&r.dinobot.train, 0.9),
        verdict(&r.dinobot.unseen, 0.8),
    );
    if r.per_condition.len() > 1 {
        out += &condition_table(&r.per_condition);
    }
    out
}

/// One condition's figures (a whole report without its trials).
#[derive(Debug, Clone, Serialize)]
pub struct ConditionReport {
    /// clean, noise, distractors or both.
    pub condition: &'static str,
    /// Sensor noise on.
    pub noise: bool,
    /// Distractors per scene.
    pub distractors: usize,
    /// DINOBot's figures.
    pub dinobot: MethodReport,
    /// VINN's figures (absent when VINN was skipped).
    pub vinn: Option<MethodReport>,
    /// Fraction of DINOBot trials whose retrieved demo is of the live object's class.
    pub retrieval_accuracy: f64,
    /// The same per class, with the confusions.
    pub retrieval_per_class: Vec<ClassRetrieval>,
    /// Median perception step time, ms.
    pub perception_ms_median: Option<f64>,
    /// Wall time of this condition's run, s.
    pub wall_s: f64,
}

impl ConditionReport {
    /// The figures of `report`, run under `c`.
    pub fn of(c: Condition, report: &Report) -> Self {
        Self {
            condition: c.name(),
            noise: c.noise,
            distractors: c.distractors,
            dinobot: report.dinobot.clone(),
            vinn: report.vinn.clone(),
            retrieval_accuracy: report.retrieval_accuracy,
            retrieval_per_class: report.retrieval_per_class.clone(),
            perception_ms_median: report.perception_ms_median,
            wall_s: report.wall_s,
        }
    }
}

/// Writes the conditions as a JSON object keyed by their names, in run order.
pub(crate) fn by_name<S: serde::Serializer>(
    conditions: &[ConditionReport],
    s: S,
) -> Result<S::Ok, S::Error> {
    s.collect_map(conditions.iter().map(|c| (c.condition, c)))
}

/// The per-condition table printed after the last condition's full table.
pub fn condition_table(conditions: &[ConditionReport]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "per condition (successes/trials; distractor grasps = grasps closed on a distractor):"
    );
    let _ = writeln!(
        out,
        "{:<12} {:>5} {:>5} {:>12} {:>12} {:>9} {:>11} {:>12} {:>12}",
        "CONDITION",
        "NOISE",
        "DISTR",
        "DINO train",
        "DINO unseen",
        "RETRIEVAL",
        "DISTR GRASP",
        "VINN train",
        "VINN unseen"
    );
    let frac = |s: &Stats| format!("{}/{}", s.successes, s.trials);
    for c in conditions {
        let grasps = c.dinobot.train.distractor_grasps + c.dinobot.unseen.distractor_grasps;
        let (vt, vu) = c.vinn.as_ref().map_or(("-".into(), "-".into()), |v| {
            (frac(&v.train), frac(&v.unseen))
        });
        let _ = writeln!(
            out,
            "{:<12} {:>5} {:>5} {:>12} {:>12} {:>9.2} {:>11} {:>12} {:>12}",
            c.condition,
            if c.noise { "on" } else { "off" },
            c.distractors,
            frac(&c.dinobot.train),
            frac(&c.dinobot.unseen),
            c.retrieval_accuracy,
            grasps,
            vt,
            vu
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(method: Method, object: usize, success: bool, mm: f64) -> Trial {
        Trial {
            method,
            object,
            success,
            grasp_error_mm: Some(mm),
            grasp_error_deg: Some(1.0),
            align_error_mm: (method == Method::Dinobot).then_some(mm),
            align_error_deg: None,
            iterations: 10,
            servo_time_s: 2.0,
            retrieval_correct: (method == Method::Dinobot).then_some(object != 1),
            retrieved_class: (method == Method::Dinobot)
                .then(|| if object == 1 { "pear" } else { "apple" }.to_string()),
            grasped_distractor: object == 1 && !success,
            settled: method == Method::Dinobot && object == 1,
            claimed: method == Method::Dinobot && object == 0,
            outcome: String::new(),
        }
    }

    #[test]
    fn groups_rates_and_json_shape() {
        let objects = vec![
            ("a".to_string(), "apple".to_string(), Role::Train),
            ("b".to_string(), "apple".to_string(), Role::Unseen),
            ("c".to_string(), "pear".to_string(), Role::Train),
        ];
        let trials = vec![
            trial(Method::Dinobot, 0, true, 2.0),
            trial(Method::Dinobot, 0, false, 20.0),
            trial(Method::Dinobot, 1, true, 4.0),
            trial(Method::Vinn, 0, false, 50.0),
            trial(Method::Vinn, 1, false, 60.0),
        ];
        let d = method_report(&trials, Method::Dinobot, &objects);
        assert_eq!((d.train.trials, d.train.successes), (2, 1));
        assert_eq!(d.train.success_rate, 0.5);
        assert_eq!(d.train.grasp_error_mm_median, Some(11.0));
        assert_eq!(d.unseen.success_rate, 1.0);
        // The unseen trial settled unverified and succeeded: settled, no settled failure.
        assert_eq!((d.unseen.settled, d.unseen.settled_failures), (1, 0));
        assert_eq!(d.train.settled, 0);
        // Both training trials claimed; the one the judge failed is a false convergence.
        assert_eq!(
            (d.train.false_convergences, d.unseen.false_convergences),
            (1, 0)
        );
        assert_eq!(d.objects[1].stats.trials, 1);
        let v = method_report(&trials, Method::Vinn, &objects);
        assert_eq!(v.train.success_rate, 0.0);
        assert_eq!(v.train.align_error_mm_median, None);
        assert!((retrieval_accuracy(&trials) - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(Stats::of(std::iter::empty::<&Trial>()).success_rate, 0.0);

        let report = Report {
            dinobot: d,
            vinn: Some(v),
            retrieval_accuracy: retrieval_accuracy(&trials),
            retrieval_per_class: retrieval_per_class(&trials, &objects),
            settings: Settings {
                objects_file: "b.toml".into(),
                trials: 2,
                seed: 1,
                vinn_demos: 10,
                vinn_k: 5,
                input_size: 224,
                provider: "cpu",
                start: "x".into(),
                tolerance_mm: 10.0,
                tolerance_deg: 5.0,
                noise: true,
                distractors: 2,
            },
            perception_ms_median: Some(80.0),
            wall_s: 1.0,
            load_average: 0.0,
            trials,
            per_condition: Vec::new(),
        };
        let conditions = [(false, 0), (true, 2)].map(|(noise, distractors)| {
            let c = super::super::conditions::Condition { noise, distractors };
            ConditionReport::of(c, &report)
        });
        let report = Report {
            per_condition: conditions.to_vec(),
            ..report
        };
        let json = serde_json::to_value(&report).unwrap();
        // Each condition keyed by its name; the VINN trial on a distractor counted.
        assert_eq!(json["per_condition"]["clean"]["distractors"], 0);
        assert_eq!(json["per_condition"]["both"]["noise"], true);
        assert_eq!(
            json["per_condition"]["both"]["vinn"]["unseen"]["distractor_grasps"],
            1
        );
        assert_eq!(json["dinobot"]["unseen"]["distractor_grasps"], 0);
        assert_eq!(json["dinobot"]["train"]["success_rate"], 0.5);
        assert_eq!(json["dinobot"]["train"]["trials"], 2);
        assert_eq!(json["vinn"]["unseen"]["success_rate"], 0.0);
        assert_eq!(json["dinobot"]["objects"][1]["role"], "unseen");
        assert!(json["retrieval_accuracy"].as_f64().unwrap() > 0.66);
        // Per class: the apples' two objects pooled by role, the pear with no trials.
        assert_eq!(json["dinobot"]["per_class"][0]["class"], "apple");
        assert_eq!(json["dinobot"]["per_class"][0]["train"]["trials"], 2);
        assert_eq!(json["dinobot"]["per_class"][0]["unseen"]["successes"], 1);
        assert_eq!(json["dinobot"]["per_class"][1]["train"]["trials"], 0);
        // The unseen apple's trial retrieved the pear: a confusion, named.
        let apple = &report.retrieval_per_class[0];
        assert_eq!(
            (apple.trials, apple.confused_with.clone()),
            (3, vec![("pear".into(), 1)])
        );
        assert!((apple.accuracy - 2.0 / 3.0).abs() < 1e-12);
        let text = table(&report);
        assert!(
            text.contains("ALL UNSEEN")
                && text.contains("MISSED")
                && text.contains("apple unseen")
                && text.contains("retrieved instead: pear x1")
                && text.contains("per condition")
                && text.contains("2 distractors per scene"),
            "{text}"
        );
    }
}
