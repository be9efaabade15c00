//! `supervisor bench tabletop`: the DINOBot paper's tabletop protocol in simulation.
//!
//! Training objects get one demonstration each (DINOBot) and, for the VINN baseline, several;
//! every object (training and unseen) then gets `trials` trials with its position uniform in
//! a square area and its yaw uniform in ±`max_yaw_deg` of the demo's. Success is judged from
//! the simulator's ground truth, as `supervisor demo` judges it: the tool pose relative to the
//! object when the gripper closes must be within 1 cm and 5° of the demonstration's.
//!
//! The closed loop runs in-process in simulated time ([`world`]): the same `Controller` and
//! `SimArm` the control process runs, the renderer for the wrist view, and the real
//! perception (DINOv2 through ONNX Runtime) for every estimate. Perception latency is
//! modelled: after a frame is captured, the simulated clock advances by the measured
//! perception step time before the estimate reaches the controller.
//!
//! How a trial starts (the paper starts with the object in view; from the demo's start pose
//! the wrist camera's centre crop covers only about 28 cm of the 40 cm area): the arm starts
//! high above the area centre, where the whole area is in view; one depth image there
//! locates the object coarsely (centroid of the points above the table plane, no ground
//! truth), and the arm moves to the demo's start height over that point with the demo's
//! tool yaw. From there each method works from wrist images only: DINOBot retrieves, aligns
//! (the full ±45° yaw and the centroid's offset from the demo's view remain) and replays;
//! VINN acts frame by frame.

pub mod cli;
pub mod clutter;
pub mod conditions;
pub mod frame;
pub mod objects;
mod protocol;
pub mod report;
pub mod retrieval_accuracy;
pub mod rig;
pub mod setup;
pub mod start;
pub mod trials;
pub mod vinn;

use std::path::PathBuf;

pub use objects::{BenchObject, BenchObjects, Role, Split, SplitChoice, Symmetry};
pub use protocol::run;
pub use report::{Report, Stats};

/// Settings of the tabletop bench.
#[derive(Debug, Clone)]
pub struct Options {
    /// Bench object file (classes, images, roles).
    pub objects: PathBuf,
    /// Trials per object and method.
    pub trials: usize,
    /// Seed of the trial poses and VINN demo poses.
    pub seed: u64,
    /// Side of the square area the object is placed in, metres.
    pub area_m: f64,
    /// Largest yaw away from the demo's, degrees.
    pub max_yaw_deg: f64,
    /// Alignment degrees of freedom (4 as in the paper's tabletop, or 6).
    pub dof: u32,
    /// Run the VINN baseline too.
    pub vinn: bool,
    /// VINN demonstrations per training object.
    pub vinn_demos: usize,
    /// VINN's k.
    pub vinn_k: usize,
    /// VINN's query period (and its demo frame interval), simulated seconds.
    pub vinn_period_s: f64,
    /// Which part of the object set runs.
    pub split: SplitChoice,
    /// Only the first this many objects of the split (None: all).
    pub max_objects: Option<usize>,
    /// Show a progress bar.
    pub progress: bool,
    /// Trials run side by side, each lane with its own model session (1 or 2).
    pub lanes: usize,
    /// Sensor noise and distractors of the trials (and demos).
    pub condition: conditions::Condition,
    /// Whether to run that condition only or all four.
    pub conditions: conditions::Conditions,
    /// Simulated seconds each DINOBot frame's perception takes (None: the measured wall
    /// time, which moves the figures with the machine's load).
    pub latency_s: Option<f64>,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            objects: PathBuf::from("bench/tabletop_objects.toml"),
            trials: 10,
            seed: 1,
            area_m: 0.40,
            max_yaw_deg: 45.0,
            dof: 4,
            vinn: true,
            vinn_demos: 10,
            vinn_k: 5,
            vinn_period_s: 0.2,
            split: SplitChoice::Dev,
            max_objects: None,
            progress: true,
            lanes: 2,
            condition: conditions::Condition {
                noise: true,
                distractors: 0,
            },
            conditions: conditions::Conditions::Asked,
            latency_s: None,
        }
    }
}

/// Why the tabletop bench could not run.
#[derive(Debug, thiserror::Error)]
pub enum TabletopError {
    /// Bad settings or unusable input, with what to fix.
    #[error("{0}")]
    Invalid(String),
    /// The scene could not be built.
    #[error(transparent)]
    Scene(#[from] sim::scene::SceneError),
    /// The control or perception settings could not be read.
    #[error(transparent)]
    Config(#[from] node::config::ConfigError),
    /// The model or alignment failed to start.
    #[error(transparent)]
    Perception(#[from] perception_proc::pipeline::PerceptionError),
    /// The demonstration memory failed.
    #[error(transparent)]
    Memory(#[from] dinobot::memory::MemoryError),
    /// A trajectory could not be written.
    #[error(transparent)]
    Trajectory(#[from] motion::trajectory::TrajectoryError),
}
