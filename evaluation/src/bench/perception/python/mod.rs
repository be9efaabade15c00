//! `bench perception --vs-python`: this crate's coarse perception step against the Python
//! reference (`benchmarks/perception_reference.py`, numpy + onnxruntime) on the same prepared
//! model, the same rendered frames and the same ONNX Runtime version and thread count.
//!
//! The frames go to a temporary folder as `.npy` files (`frames.json` holds the camera,
//! poses, model path and alignment settings), so both sides read identical pixels. The
//! Python side runs in a virtual environment under the asset cache, created with pinned
//! packages on first use.

mod env;
mod frames;

pub use env::ensure_python;
use env::run_python;
pub use frames::npy_bytes;
use frames::write_frames;

use super::{BenchError, STAGES, Spread};
use crate::scenario::{self, Motion, Trial};
use nalgebra::{Isometry3, Matrix4};
use perception_proc::config::PerceptionConfig;
use perception_proc::fetch;
use perception_proc::pipeline::{Perception, view_of};
use perception_proc::view::AlignConfig;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// The reference script, in the repository's `benchmarks` folder.
pub const SCRIPT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../benchmarks/perception_reference.py"
);
/// numpy release pinned in the reference environment.
pub const NUMPY: &str = "numpy==2.3.5";
/// Interpreter that creates the environment (override: `$DINOBOT_PYTHON`).
const PYTHON_ENV: &str = "DINOBOT_PYTHON";
/// Warm-up frames per side, not timed.
const WARMUP: usize = 2;
/// The timed frames run in this many alternating shares per side (Rust, Python, Rust...),
/// so a change in the machine's load hits both alike.
const ROUNDS: usize = 4;
/// Estimates of the two sides agree when they differ by less than this at the object
/// centre (half a patch footprint at the bench's 0.43 m: the coarse step's resolution)...
pub const AGREE_MM: f64 = 10.0;
/// ... and by less than this in rotation: with more best buddies than K the two sides'
/// k-means and RANSAC draw different random samples (seen: up to 1.9 deg at 448, where the
/// coarse step itself is 7-24 deg off the truth).
pub const AGREE_DEG: f64 = 3.0;

/// Live motions of the object (x, y metres, yaw degrees): each is one live frame, cycled.
/// All move it by more than the refinement threshold, so both sides run the coarse step.
const MOTIONS: [(f64, f64, f64); 4] = [
    (0.03, 0.02, 10.0),
    (-0.04, 0.03, -20.0),
    (0.05, -0.03, 30.0),
    (-0.03, -0.05, -35.0),
];

/// What the Python reference environment needs: numpy and the ONNX Runtime wheel whose
/// library the Rust side loads (`fetch::ONNXRUNTIME`), so the inference engine is the same.
pub fn requirements() -> [&'static str; 2] {
    [NUMPY, fetch::ONNXRUNTIME]
}

/// One side's figures at one input size.
#[derive(Debug, Clone, Default)]
pub struct SideTiming {
    /// Per stage (see [`STAGES`]), ms.
    pub stages: BTreeMap<&'static str, Spread>,
    /// Everything but the model run (total - inference per frame), ms: the code that
    /// differs between the sides (the inference engine is the same library).
    pub outside_inference: Spread,
    /// Frames measured.
    pub frames: usize,
}

impl SideTiming {
    /// From per-frame `[preprocess, inference, matching, fit, total]` samples.
    fn of(samples: &[[f64; 5]]) -> Self {
        let mut timing = SideTiming {
            frames: samples.len(),
            ..Default::default()
        };
        for (k, st) in STAGES.iter().enumerate() {
            let v: Vec<f64> = samples.iter().map(|s| s[k]).collect();
            timing.stages.insert(st, Spread::of(&v));
        }
        let rest: Vec<f64> = samples.iter().map(|s| s[4] - s[1]).collect();
        timing.outside_inference = Spread::of(&rest);
        timing
    }
}

/// How the two estimates of one live frame compare.
#[derive(Debug, Clone)]
pub struct FrameCheck {
    /// Rust estimate vs Python estimate at the object centre, mm (None: a side failed).
    pub diff_mm: Option<f64>,
    /// ... and in rotation, degrees.
    pub diff_deg: Option<f64>,
    /// Rust error to the true motion, mm / deg.
    pub rust_err: Option<(f64, f64)>,
    /// Python error to the true motion, mm / deg.
    pub python_err: Option<(f64, f64)>,
    /// Best-buddy candidates (Rust, Python).
    pub candidates: (Option<usize>, Option<usize>),
    /// Cosine between the two sides' CLS embeddings (same pixels, same model).
    pub cls_cosine: f64,
    /// Python's error message when it found no estimate.
    pub python_error: Option<String>,
}

impl FrameCheck {
    /// Both sides produced an estimate and they agree within [`AGREE_MM`] / [`AGREE_DEG`].
    pub fn agrees(&self) -> bool {
        matches!((self.diff_mm, self.diff_deg), (Some(t), Some(r)) if t < AGREE_MM && r < AGREE_DEG)
    }
}

/// Both sides at one input size.
#[derive(Debug, Clone, Default)]
pub struct SizeComparison {
    /// Rust.
    pub rust: SideTiming,
    /// Python.
    pub python: SideTiming,
    /// Per live frame.
    pub checks: Vec<FrameCheck>,
}

impl SizeComparison {
    /// Python median total / Rust median total.
    pub fn ratio(&self) -> f64 {
        self.python.stages["total"].median / self.rust.stages["total"].median
    }

    /// The same for everything but the model run.
    pub fn ratio_outside_inference(&self) -> f64 {
        self.python.outside_inference.median / self.rust.outside_inference.median
    }
}

/// Result of [`bench_vs_python`].
#[derive(Debug, Clone, Default)]
pub struct VsPythonReport {
    /// Per input size.
    pub sizes: BTreeMap<usize, SizeComparison>,
    /// ONNX Runtime intra-op threads, both sides.
    pub threads: usize,
    /// The execution provider the Rust side's model ran on (`cpu` after a fallback).
    pub provider: &'static str,
    /// Versions on the Python side.
    pub python_versions: String,
    /// 1-minute load average when the run started.
    pub load_average: f64,
}

impl VsPythonReport {
    /// A printable table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "perception step per frame, Rust vs Python reference (numpy + onnxruntime), ms median / p90\n\
             same model, same frames, {} ORT threads each, Rust provider {}; Python: {}; load \
             average {:.2}\n",
            self.threads, self.provider, self.python_versions, self.load_average
        );
        let _ = writeln!(
            s,
            "{:>5} {:>7} {:>14} {:>14} {:>14} {:>14} {:>14}",
            "size", "side", STAGES[0], STAGES[1], STAGES[2], STAGES[3], STAGES[4]
        );
        for (size, c) in &self.sizes {
            for (name, side) in [("rust", &c.rust), ("python", &c.python)] {
                let _ = write!(s, "{size:>5} {name:>7}");
                for st in STAGES {
                    let v = side.stages.get(st).copied().unwrap_or_default();
                    let _ = write!(s, " {:>6.1} / {:>5.1}", v.median, v.p90);
                }
                s.push('\n');
            }
            let _ = writeln!(
                s,
                "{size:>5} ratio python / rust (median total): {:.2}x (target: >= 1); outside \
                 the model run: {:.1} vs {:.1} ms, {:.2}x",
                c.ratio(),
                c.python.outside_inference.median,
                c.rust.outside_inference.median,
                c.ratio_outside_inference()
            );
            for (i, k) in c.checks.iter().enumerate() {
                let pair = |e: Option<(f64, f64)>| {
                    e.map_or("no estimate".to_string(), |(t, r)| {
                        format!("{t:.1} mm {r:.1} deg")
                    })
                };
                let _ = writeln!(
                    s,
                    "      frame {i}: rust-python {} ({}); to truth rust {}, python {}; candidates {} / {}; CLS cosine {:.5}{}",
                    match (k.diff_mm, k.diff_deg) {
                        (Some(t), Some(r)) => format!("{t:.1} mm {r:.2} deg"),
                        _ => "-".into(),
                    },
                    if k.agrees() { "agree" } else { "DISAGREE" },
                    pair(k.rust_err),
                    pair(k.python_err),
                    k.candidates.0.map_or("-".into(), |c| c.to_string()),
                    k.candidates.1.map_or("-".into(), |c| c.to_string()),
                    k.cls_cosine,
                    k.python_error
                        .as_ref()
                        .map_or(String::new(), |e| format!("; python: {e}")),
                );
            }
        }
        let _ = write!(
            s,
            "agreement: estimates within {AGREE_MM} mm and {AGREE_DEG} deg of each other at the object centre"
        );
        s
    }

    /// `{"ratio_vs_python": ..., "sizes": {...}}`; the headline ratio is the first size's.
    pub fn json(&self) -> Value {
        let side = |t: &SideTiming| {
            let mut m = serde_json::Map::new();
            for st in STAGES {
                let v = t.stages.get(st).copied().unwrap_or_default();
                m.insert(format!("{st}_ms_median"), json!(v.median));
                m.insert(format!("{st}_ms_p90"), json!(v.p90));
            }
            m.insert("frames".into(), json!(t.frames));
            m.insert(
                "outside_inference_ms_median".into(),
                json!(t.outside_inference.median),
            );
            Value::Object(m)
        };
        let sizes: serde_json::Map<String, Value> = self
            .sizes
            .iter()
            .map(|(size, c)| {
                let checks: Vec<Value> = c
                    .checks
                    .iter()
                    .map(|k| {
                        json!({"diff_mm": k.diff_mm, "diff_deg": k.diff_deg, "agrees": k.agrees(),
                               "rust_err_mm_deg": k.rust_err, "python_err_mm_deg": k.python_err,
                               "candidates_rust": k.candidates.0, "candidates_python": k.candidates.1,
                               "cls_cosine": k.cls_cosine, "python_error": k.python_error})
                    })
                    .collect();
                let value = json!({"rust": side(&c.rust), "python": side(&c.python),
                                   "ratio_vs_python": c.ratio(), "frames_checked": checks,
                                   "ratio_vs_python_outside_inference": c.ratio_outside_inference(),
                                   "all_agree": c.checks.iter().all(FrameCheck::agrees)});
                (size.to_string(), value)
            })
            .collect();
        let head = self
            .sizes
            .values()
            .next()
            .map_or(f64::NAN, SizeComparison::ratio);
        json!({"ratio_vs_python": head, "threads": self.threads, "provider": self.provider,
               "python": self.python_versions,
               "load_average": self.load_average, "agree_mm": AGREE_MM, "agree_deg": AGREE_DEG,
               "sizes": sizes})
    }
}

/// Times `n_frames` coarse steps of each side at each input size on the same rendered
/// frames (an apple moved by each of [`MOTIONS`], cycled) and compares their estimates.
pub fn bench_vs_python(
    config: &PerceptionConfig,
    sizes: &[usize],
    n_frames: usize,
) -> Result<VsPythonReport, BenchError> {
    if n_frames == 0 {
        return Err(BenchError::Python("--frames must be at least 1".into()));
    }
    let python = ensure_python()?;
    let trials = render_trials()?;
    let folder = tempfile::Builder::new()
        .prefix("dinobot-vs-python-")
        .tempdir()
        .map_err(|source| BenchError::Write {
            path: std::env::temp_dir(),
            source,
        })?;
    let mut report = VsPythonReport {
        threads: config.threads,
        load_average: crate::machine::load_average(),
        ..Default::default()
    };
    for &size in sizes {
        let mut opts = config.dino();
        opts.input_size = size;
        // The coarse step only: the Python reference mirrors stage 0.
        let align = AlignConfig {
            refine: false,
            ..config.align()
        };
        let mut p = Perception::new(opts, align.clone())?;
        report.provider = p.dino().provider().name();
        let model = p.dino().model().path.clone();
        write_frames(
            folder.path(),
            &trials,
            &model,
            size,
            config.threads,
            n_frames,
            &align,
        )?;
        let out = folder.path().join(format!("python-{size}.json"));
        let mut rust = RustSide::new(&mut p, &trials)?;
        let py = run_python(&python, folder.path(), &out, |r| {
            let (first, last) = (n_frames * r / ROUNDS, n_frames * (r + 1) / ROUNDS);
            rust.run(WARMUP + first, last - first, true);
        })?;
        let (rust, estimates) = rust.finish();
        report.python_versions = format!(
            "python {}, numpy {}, onnxruntime {}",
            py["python"].as_str().unwrap_or("?"),
            py["numpy"].as_str().unwrap_or("?"),
            py["onnxruntime"].as_str().unwrap_or("?")
        );
        let python_timing = python_timing(&py)?;
        let checks = compare(&trials, &estimates, &py)?;
        report.sizes.insert(
            size,
            SizeComparison {
                rust,
                python: python_timing,
                checks,
            },
        );
    }
    Ok(report)
}

fn render_trials() -> Result<Vec<Trial>, BenchError> {
    let (_, image, _, width) = scenario::OBJECTS[0];
    MOTIONS
        .iter()
        .map(|&(dx, dy, yaw_deg)| {
            Ok(scenario::trial(
                image,
                image,
                width,
                (0.0, 0.0, 0.0),
                Motion { dx, dy, yaw_deg },
            )?)
        })
        .collect()
}

/// What the Rust side saw on one live frame.
struct RustEstimate {
    camera_delta: Option<Isometry3<f64>>,
    candidates: Option<usize>,
    cls: Vec<f32>,
}

/// The Rust side: the same frames in the same order, timed in shares.
struct RustSide<'a> {
    p: &'a mut Perception,
    trials: &'a [Trial],
    bottleneck: perception_proc::pipeline::Bottleneck,
    estimates: Vec<Option<RustEstimate>>,
    samples: Vec<[f64; 5]>,
}

impl<'a> RustSide<'a> {
    /// Prepares the bottleneck and runs the warm-up frames.
    fn new(p: &'a mut Perception, trials: &'a [Trial]) -> Result<Self, BenchError> {
        let bottleneck = p.bottleneck_from_image(trials[0].bottleneck.clone())?;
        let mut side = Self {
            p,
            trials,
            bottleneck,
            estimates: trials.iter().map(|_| None).collect(),
            samples: Vec::new(),
        };
        side.run(0, WARMUP, false);
        Ok(side)
    }

    /// Frames `first..first + count` (frame `i` shows live view `i % trials`).
    fn run(&mut self, first: usize, count: usize, timed: bool) {
        for i in first..first + count {
            let k = i % self.trials.len();
            let trial = &self.trials[k];
            let out = self.p.step(
                Some(&self.bottleneck),
                &view_of(&trial.live),
                trial.live.world_from_camera.as_ref(),
            );
            let t = out.timing;
            if timed {
                self.samples.push([
                    t.preprocess_ms,
                    t.inference_ms,
                    t.matching_ms,
                    t.fit_ms,
                    t.total_ms,
                ]);
            }
            if self.estimates[k].is_none() {
                let a = out.alignment.as_ref().ok();
                self.estimates[k] = Some(RustEstimate {
                    camera_delta: a.map(|a| a.camera_delta),
                    candidates: a.map(|a| a.candidates),
                    cls: out.cls.unwrap_or_default(),
                });
            }
        }
    }

    fn finish(self) -> (SideTiming, Vec<RustEstimate>) {
        let estimates = self
            .estimates
            .into_iter()
            .map(|e| {
                e.unwrap_or(RustEstimate {
                    camera_delta: None,
                    candidates: None,
                    cls: Vec::new(),
                })
            })
            .collect();
        (SideTiming::of(&self.samples), estimates)
    }
}

fn python_timing(py: &Value) -> Result<SideTiming, BenchError> {
    let column = |st: &str| -> Result<Vec<f64>, BenchError> {
        Ok(py["samples_ms"][st]
            .as_array()
            .ok_or_else(|| {
                BenchError::Python(format!("the reference's output has no `{st}` times"))
            })?
            .iter()
            .filter_map(Value::as_f64)
            .collect())
    };
    let columns = STAGES
        .iter()
        .map(|st| column(st))
        .collect::<Result<Vec<_>, _>>()?;
    let n = columns.iter().map(Vec::len).min().unwrap_or(0);
    let samples: Vec<[f64; 5]> = (0..n)
        .map(|i| std::array::from_fn(|k| columns[k][i]))
        .collect();
    Ok(SideTiming::of(&samples))
}

fn matrix_of(v: &Value) -> Option<Isometry3<f64>> {
    let m: Vec<f64> = v.as_array()?.iter().filter_map(Value::as_f64).collect();
    if m.len() != 16 {
        return None;
    }
    let m = Matrix4::from_row_slice(&m);
    let rot = nalgebra::Rotation3::from_matrix(&m.fixed_view::<3, 3>(0, 0).into_owned());
    Some(Isometry3::from_parts(
        nalgebra::Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

fn compare(
    trials: &[Trial],
    rust: &[RustEstimate],
    py: &Value,
) -> Result<Vec<FrameCheck>, BenchError> {
    let entries = py["estimates"]
        .as_array()
        .filter(|e| e.len() == trials.len())
        .ok_or_else(|| {
            BenchError::Python(format!(
                "the reference returned no estimate list of {} frames",
                trials.len()
            ))
        })?;
    Ok(trials
        .iter()
        .zip(rust)
        .zip(entries)
        .map(|((trial, r), e)| {
            let p = matrix_of(&e["camera_delta"]);
            let object = &trial.object_in_bottleneck;
            let err = |t: &Isometry3<f64>| {
                let (m, d) = scenario::errors(t, &trial.truth, object);
                (m * 1e3, d)
            };
            let diff = r
                .camera_delta
                .as_ref()
                .zip(p.as_ref())
                .map(|(a, b)| scenario::errors(a, b, object));
            let py_cls: Vec<f64> = e["cls"]
                .as_array()
                .map(|v| v.iter().filter_map(Value::as_f64).collect())
                .unwrap_or_default();
            FrameCheck {
                diff_mm: diff.map(|d| d.0 * 1e3),
                diff_deg: diff.map(|d| d.1),
                rust_err: r.camera_delta.as_ref().map(err),
                python_err: p.as_ref().map(err),
                candidates: (r.candidates, e["candidates"].as_u64().map(|c| c as usize)),
                cls_cosine: node::stats::cosine(&r.cls, &py_cls),
                python_error: e["error"].as_str().map(str::to_string),
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_header_is_aligned_and_describes_the_array() {
        let bytes = npy_bytes("<u2", &[2, 3], &[0u8; 12]);
        assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00");
        let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + len) % 64, 0, "data starts on a 64-byte boundary");
        let header = std::str::from_utf8(&bytes[10..10 + len]).unwrap();
        assert!(header.contains("'descr': '<u2'") && header.contains("'shape': (2, 3)"));
        assert!(header.ends_with('\n'));
        assert_eq!(bytes.len(), 10 + len + 12);
        let one = npy_bytes("|u1", &[5], &[0u8; 5]);
        let len = u16::from_le_bytes([one[8], one[9]]) as usize;
        assert!(
            std::str::from_utf8(&one[10..10 + len])
                .unwrap()
                .contains("(5,)")
        );
    }

    #[test]
    fn python_pins_the_onnxruntime_the_rust_side_loads() {
        let [_, ort] = requirements();
        let version = ort.strip_prefix("onnxruntime==").unwrap();
        assert!(fetch::ONNXRUNTIME_MEMBER.ends_with(version));
    }

    /// Needs PyPI on first use (the venv) and the model; run with `--ignored`.
    #[test]
    #[ignore = "creates a Python environment from PyPI on first use"]
    fn python_reference_estimates_agree_with_rust() {
        let config = PerceptionConfig::default();
        let report = bench_vs_python(&config, &[224], MOTIONS.len()).unwrap();
        let c = &report.sizes[&224];
        assert!(c.ratio().is_finite() && c.ratio() > 0.0);
        for k in &c.checks {
            assert!(k.agrees(), "{k:?}");
            assert!(k.cls_cosine > 0.9999, "same pixels, same model: {k:?}");
            assert_eq!(k.candidates.0, k.candidates.1, "deterministic best buddies");
        }
    }

    #[test]
    fn poses_round_trip_through_row_major_json() {
        let t = scenario::camera_motion(0.1, -0.2, 0.3, 10.0, -5.0, 30.0);
        let v = json!(t.to_homogeneous().transpose().as_slice());
        let back = matrix_of(&v).unwrap();
        assert!((back.translation.vector - t.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&t.rotation) < 1e-9);
        assert!(matrix_of(&json!([1.0, 2.0])).is_none());
    }
}
