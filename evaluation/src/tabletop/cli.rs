//! The `supervisor bench tabletop` flags.

use super::Options;
use super::conditions::{Condition, Conditions, Switch};
use super::objects::SplitChoice;
use std::path::PathBuf;

/// The flags every tabletop bench takes: which objects, how many trials, where they go.
#[derive(Debug, Clone, clap::Args)]
pub struct TrialArgs {
    /// Bench object file (TOML `[[object]]` list: class, image, width, height, role, up, symmetry, split).
    #[arg(long, default_value = "bench/tabletop_objects.toml")]
    pub objects: PathBuf,
    /// Trials per object (and method).
    #[arg(long, default_value_t = 10)]
    pub trials: usize,
    /// Seed of the object poses (the same poses in every tabletop bench).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Which part of the object set: `dev` (tuned on), `test` (run only to measure a
    /// finished change) or `all`.
    #[arg(long, value_enum, default_value_t = SplitChoice::Dev)]
    pub split: SplitChoice,
    /// Only the first N objects of the file (of the split's).
    #[arg(long)]
    pub max_objects: Option<usize>,
    /// Side of the square placement area, cm.
    #[arg(long, default_value_t = 40.0)]
    pub area_cm: f64,
    /// Largest yaw away from the demo's, degrees.
    #[arg(long, default_value_t = 45.0)]
    pub max_yaw_deg: f64,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Also write the figures as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

impl TrialArgs {
    /// The bench options these flags set (the rest at their defaults).
    pub fn options(&self) -> Options {
        Options {
            objects: self.objects.clone(),
            trials: self.trials,
            seed: self.seed,
            area_m: self.area_cm / 100.0,
            max_yaw_deg: self.max_yaw_deg,
            split: self.split,
            max_objects: self.max_objects,
            progress: !self.quiet,
            ..Options::default()
        }
    }
}

/// What the table holds and how the camera sees it.
#[derive(Debug, Clone, clap::Args)]
pub struct SceneArgs {
    /// The simulated camera's D435-like sensor noise (depth error, holes, quantisation,
    /// jitter, exposure and white balance changing between demo and trial).
    #[arg(long, value_enum, default_value_t = Switch::On)]
    pub noise: Switch,
    /// Distractor objects of the split (classes never demonstrated) placed around the object in every scene (demo and trial,
    /// drawn anew for each), one of them within 5 cm of it; judged on the object only.
    #[arg(long, default_value_t = 0)]
    pub distractors: usize,
}

impl SceneArgs {
    /// The condition these flags ask for.
    pub fn condition(&self) -> Condition {
        Condition {
            noise: self.noise.on(),
            distractors: self.distractors,
        }
    }
}

/// The scene flags and which conditions a bench measures.
#[derive(Debug, Clone, clap::Args)]
pub struct ConditionArgs {
    /// Noise and distractors.
    #[command(flatten)]
    pub scene: SceneArgs,
    /// `asked`: the one condition --noise and --distractors set; `all`: clean, noise,
    /// distractors and both one after the other (JSON `per_condition`; --distractors or 2).
    #[arg(long, value_enum, default_value_t = Conditions::Asked)]
    pub conditions: Conditions,
}

/// Flags of `bench tabletop`.
#[derive(Debug, Clone, clap::Args)]
pub struct TabletopArgs {
    /// Objects, trials, poses, output.
    #[command(flatten)]
    pub trials: TrialArgs,
    /// Noise, distractors, conditions.
    #[command(flatten)]
    pub scene: ConditionArgs,
    /// Alignment degrees of freedom: 4 (x, y, z, yaw; the paper's tabletop) or 6.
    #[arg(long, default_value_t = 4)]
    pub dof: u32,
    /// Skip the VINN baseline.
    #[arg(long)]
    pub no_vinn: bool,
    /// VINN demonstrations per training object.
    #[arg(long, default_value_t = 10)]
    pub vinn_demos: usize,
    /// VINN's k (nearest demo frames averaged).
    #[arg(long, default_value_t = 5)]
    pub vinn_k: usize,
    /// VINN's query period and demo frame interval, simulated ms.
    #[arg(long, default_value_t = 200)]
    pub vinn_period_ms: u64,
    /// Lanes of trials run side by side (1 or 2), each with its own model session of
    /// `[perception] threads`: 2 keeps both cores of a 2-core machine busy.
    #[arg(long, default_value_t = 2)]
    pub lanes: usize,
    /// Simulated perception time of every DINOBot frame, ms, in place of the measured one:
    /// the arm moves on the previous estimate this long, whatever the machine's load, so a
    /// run repeats exactly and a slow robot PC can be modelled on a fast one.
    #[arg(long)]
    pub latency_ms: Option<u64>,
}

impl TabletopArgs {
    /// The bench options these flags ask for.
    pub fn options(&self) -> Options {
        Options {
            dof: self.dof,
            vinn: !self.no_vinn,
            vinn_demos: self.vinn_demos,
            vinn_k: self.vinn_k,
            vinn_period_s: self.vinn_period_ms as f64 / 1e3,
            lanes: self.lanes,
            condition: self.scene.scene.condition(),
            conditions: self.scene.conditions,
            latency_s: self.latency_ms.map(|ms| ms as f64 / 1e3),
            ..self.trials.options()
        }
    }
}
