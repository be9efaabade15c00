//! What several of perception_proc's integration tests share.

use perception_proc::model::DinoOptions;
use perception_proc::pipeline::Perception;
use perception_proc::view::AlignConfig;
use std::sync::{Mutex, MutexGuard, OnceLock};

/// One model session per test binary, shared by its tests (opening the model is the slow
/// part); a test that panicked while holding it leaves it usable.
pub fn perception() -> MutexGuard<'static, Perception> {
    static P: OnceLock<Mutex<Perception>> = OnceLock::new();
    P.get_or_init(|| {
        Mutex::new(Perception::new(DinoOptions::default(), AlignConfig::default()).expect("model"))
    })
    .lock()
    .unwrap_or_else(|e| e.into_inner())
}
