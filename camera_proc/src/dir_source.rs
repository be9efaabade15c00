//! The `dir` source: plays back a recorded folder of RGB-D frames (see [`shm_types::rgbd`]).

use crate::source::{FrameSource, RobotView, SourceError};
use shm_types::rgbd::{RgbdFileError, list_frames, load_rgbd};
use shm_types::{RgbdFrame, Stage};
use std::path::{Path, PathBuf};

/// Plays recorded frames in order, optionally looping.
#[derive(Debug)]
pub struct DirSource {
    dir: PathBuf,
    stems: Vec<String>,
    next: usize,
    looping: bool,
}

impl DirSource {
    /// Opens `dir`; fails if it holds no frames or its first frame does not load.
    pub fn open(dir: &Path, looping: bool) -> Result<Self, SourceError> {
        let stems = list_frames(dir)?;
        if stems.is_empty() {
            return Err(RgbdFileError::Empty(dir.to_path_buf()).into());
        }
        // A folder that cannot play is rejected at start, with the reason, rather than
        // turning into a camera that runs and publishes nothing.
        load_rgbd(dir, &stems[0])?;
        Ok(Self {
            dir: dir.to_path_buf(),
            stems,
            next: 0,
            looping,
        })
    }

    /// Number of frames in the folder.
    pub fn len(&self) -> usize {
        self.stems.len()
    }

    /// Whether the folder is empty (never true for an opened source).
    pub fn is_empty(&self) -> bool {
        self.stems.is_empty()
    }
}

impl FrameSource for DirSource {
    fn name(&self) -> &'static str {
        "dir"
    }

    fn on_live_arm(&self) -> bool {
        false
    }

    /// Plays the recorded frame; the recorded poses are kept (they are what the frame saw),
    /// so the robot state is ignored.
    fn capture(
        &mut self,
        _robot: Option<&RobotView>,
        out: &mut RgbdFrame,
    ) -> Result<(), SourceError> {
        if self.next >= self.stems.len() {
            if !self.looping {
                return Err(SourceError::Finished(self.dir.clone()));
            }
            self.next = 0;
        }
        out.trace.stamp(Stage::Captured);
        let image = load_rgbd(&self.dir, &self.stems[self.next])?;
        self.next += 1;
        image.copy_into(out)?;
        out.robot_state_seq = 0;
        Ok(())
    }
}
