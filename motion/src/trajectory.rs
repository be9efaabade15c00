//! Demonstration trajectories: the twists and gripper commands recorded during a demo, as the
//! supervisor's recorder writes them and the replay job plays them back.
//!
//! File format: the 8 bytes `DBTRAJ01`, then the [`Trajectory`] in bincode 2 (serde, standard
//! config). Loading checks every sample, so a damaged file is an error naming what is wrong.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"DBTRAJ01";

/// One recorded instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct TrajectorySample {
    /// Seconds since the start of the recording (non-decreasing).
    pub t: f64,
    /// End-effector twist `[vx, vy, vz, wx, wy, wz]`, ee frame, m/s and rad/s.
    pub twist: [f64; 6],
    /// Gripper command, 0 = open, 1 = closed.
    pub gripper: f32,
}

/// A recorded demonstration motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Trajectory {
    /// Samples in time order.
    pub samples: Vec<TrajectorySample>,
}

/// Why a trajectory file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum TrajectoryError {
    /// The file could not be read or written.
    #[error("trajectory {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The bytes are not a trajectory.
    #[error("trajectory {path} is corrupt: {reason}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The content is a trajectory but not one that can be played.
    #[error("trajectory {path}: {reason}")]
    Invalid {
        /// The file (empty when validating in memory).
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

impl Trajectory {
    /// Duration from the first to the last sample, seconds.
    pub fn duration(&self) -> f64 {
        match (self.samples.first(), self.samples.last()) {
            (Some(a), Some(b)) => b.t - a.t,
            _ => 0.0,
        }
    }

    /// Checks that it can be played: non-empty, finite, time non-decreasing, gripper in [0, 1].
    pub fn validate(&self) -> Result<(), String> {
        if self.samples.is_empty() {
            return Err("it has no samples".into());
        }
        let mut last_t = f64::NEG_INFINITY;
        for (i, s) in self.samples.iter().enumerate() {
            if !s.t.is_finite() || !s.twist.iter().all(|v| v.is_finite()) {
                return Err(format!("sample {i} has a non-finite value"));
            }
            if s.t < last_t {
                return Err(format!("sample {i} goes back in time ({} < {last_t})", s.t));
            }
            if !(0.0..=1.0).contains(&s.gripper) {
                return Err(format!("sample {i} gripper {} is outside 0..=1", s.gripper));
            }
            last_t = s.t;
        }
        Ok(())
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        // Encoding plain numbers into a Vec cannot fail.
        let body = bincode::serde::encode_to_vec(self, bincode::config::standard())
            .expect("bincode encodes plain numbers");
        out.extend_from_slice(&body);
        out
    }

    /// Parses and validates a file's bytes; `path` only names the file in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, TrajectoryError> {
        let corrupt = |reason: String| TrajectoryError::Corrupt {
            path: path.to_path_buf(),
            reason,
        };
        let body = bytes.strip_prefix(MAGIC.as_slice()).ok_or_else(|| {
            corrupt("it does not start with DBTRAJ01 (not a trajectory file?)".into())
        })?;
        let (traj, used): (Trajectory, usize) =
            bincode::serde::decode_from_slice(body, bincode::config::standard())
                .map_err(|e| corrupt(e.to_string()))?;
        if used != body.len() {
            return Err(corrupt(format!("{} trailing bytes", body.len() - used)));
        }
        traj.validate().map_err(|reason| TrajectoryError::Invalid {
            path: path.to_path_buf(),
            reason,
        })?;
        Ok(traj)
    }

    /// Writes the file atomically (temporary file, then rename), so a crash mid-write never
    /// leaves a half trajectory under `path`.
    pub fn save(&self, path: &Path) -> Result<(), TrajectoryError> {
        let io = |source| TrajectoryError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = PathBuf::from(tmp);
        std::fs::write(&tmp, self.to_bytes()).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads and validates a file.
    pub fn load(path: &Path) -> Result<Self, TrajectoryError> {
        let bytes = std::fs::read(path).map_err(|source| TrajectoryError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_traj() -> Trajectory {
        Trajectory {
            samples: (0..100)
                .map(|i| TrajectorySample {
                    t: i as f64 * 0.01,
                    twist: [0.01 * i as f64, 0.0, -0.02, 0.0, 0.1, 0.0],
                    gripper: if i > 50 { 1.0 } else { 0.0 },
                })
                .collect(),
        }
    }

    #[test]
    fn save_load_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("demo.traj");
        let t = sample_traj();
        t.save(&path).unwrap();
        assert_eq!(Trajectory::load(&path).unwrap(), t);
        assert!((t.duration() - 0.99).abs() < 1e-12);
    }

    #[test]
    fn corrupt_files_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.traj");
        let bytes = sample_traj().to_bytes();
        for broken in [
            bytes[..bytes.len() / 2].to_vec(),
            b"not a trajectory".to_vec(),
            [bytes.clone(), vec![1, 2, 3]].concat(),
            Vec::new(),
        ] {
            std::fs::write(&path, &broken).unwrap();
            let err = Trajectory::load(&path).unwrap_err();
            assert!(matches!(err, TrajectoryError::Corrupt { .. }), "{err}");
            assert!(err.to_string().contains("bad.traj"));
        }
        let missing = Trajectory::load(&dir.path().join("missing.traj")).unwrap_err();
        assert!(matches!(missing, TrajectoryError::Io { .. }));
    }

    #[test]
    fn unplayable_content_is_an_error() {
        let mut t = sample_traj();
        t.samples[10].t = -1.0;
        let err = Trajectory::from_bytes(&t.to_bytes(), Path::new("x")).unwrap_err();
        assert!(err.to_string().contains("back in time"), "{err}");
        let empty = Trajectory::default();
        assert!(Trajectory::from_bytes(&empty.to_bytes(), Path::new("x")).is_err());
    }
}
