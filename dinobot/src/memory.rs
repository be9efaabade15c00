//! The demonstration memory buffer: a folder of demos, each with its metadata, bottleneck
//! RGB-D image, trajectory and cached features.
//!
//! Layout of one demo, `<root>/<id>/`:
//! - `meta.json`: [`DemoMeta`] (task, object class, time, intrinsics, control rate, version)
//! - `bottleneck.rgb.png`, `bottleneck.depth.png`, `bottleneck.json`: the bottleneck
//!   observation in `shm_types::rgbd`'s RGB-D file format
//! - `trajectory.bin`: `motion`'s trajectory file (bincode)
//! - `embedding-<model tag>-<kind>.f32`: the bottleneck's retrieval embeddings, keyed by the
//!   model and the embedding kind (`whole`, `crop`, ...; a demo from before kinds has only
//!   `embedding-<model tag>.f32`, its whole-frame CLS)
//!
//! A demo is written into `<root>/.incoming-<pid>-<id>` and renamed into place only when
//! complete, so a crash mid-write leaves a hidden folder that loading ignores and the next
//! open of the store removes; a demo folder that exists is whole.

use motion::trajectory::Trajectory;
use perception_proc::turns::Turned;
use serde::{Deserialize, Serialize};
use shm_types::EmbeddingKind;
use shm_types::rgbd::{RgbdImage, load_rgbd, save_rgbd};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Version of the on-disk demo format this build reads and writes.
pub const FORMAT_VERSION: u32 = 1;
const META: &str = "meta.json";
const TRAJECTORY: &str = "trajectory.bin";
const BOTTLENECK: &str = "bottleneck";
const INCOMING: &str = ".incoming-";

/// What is stored about a demo besides its images and trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoMeta {
    /// On-disk format version.
    pub format_version: u32,
    /// Unique id (also the folder name).
    pub id: String,
    /// Task name, e.g. "grasp".
    pub task: String,
    /// Object class, when known (the simulator knows it).
    pub object_class: Option<String>,
    /// Seconds since the Unix epoch when it was recorded.
    pub created_unix_s: u64,
    /// Control rate the trajectory was recorded at, Hz.
    pub control_rate_hz: f64,
    /// Bottleneck image width and height, pixels.
    pub image_size: [u32; 2],
    /// Bottleneck intrinsics `[fx, fy, cx, cy]`.
    pub intrinsics: [f64; 4],
    /// Trajectory samples.
    pub samples: usize,
    /// Trajectory duration, seconds.
    pub duration_s: f64,
}

/// A demo found in the store.
#[derive(Debug, Clone)]
pub struct Demo {
    /// Its folder.
    pub dir: PathBuf,
    /// Its metadata.
    pub meta: DemoMeta,
}

/// A folder that looked like a demo but could not be loaded.
#[derive(Debug, Clone)]
pub struct Skipped {
    /// The folder.
    pub dir: PathBuf,
    /// Why it was skipped.
    pub reason: String,
}

/// Why a store operation failed.
#[derive(Debug, thiserror::Error)]
pub enum MemoryError {
    /// A file could not be read or written.
    #[error("demo store: {what} `{path}`: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A demo is damaged or from another format version.
    #[error("demo `{dir}` is unusable: {reason}")]
    Unusable {
        /// The folder.
        dir: PathBuf,
        /// Why.
        reason: String,
    },
    /// No demo has that id.
    #[error("no demo `{0}` in the store")]
    NotFound(String),
    /// The request makes no sense (empty task, ...).
    #[error("{0}")]
    Invalid(String),
}

fn io<'a>(what: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> MemoryError + 'a {
    move |source| MemoryError::Io {
        what,
        path: path.to_path_buf(),
        source,
    }
}

/// A demo to be stored.
pub struct NewDemo<'a> {
    /// Task name.
    pub task: &'a str,
    /// Object class, when known.
    pub object_class: Option<&'a str>,
    /// The bottleneck observation.
    pub bottleneck: &'a RgbdImage,
    /// The recorded motion.
    pub trajectory: &'a Trajectory,
    /// Control rate of the recording, Hz.
    pub control_rate_hz: f64,
}

/// The memory buffer folder.
pub struct DemoStore {
    root: PathBuf,
}

impl DemoStore {
    /// Opens (creating if needed) the store at `root`, removing leftovers of crashed writes.
    pub fn open(root: &Path) -> Result<Self, MemoryError> {
        fs::create_dir_all(root).map_err(io("create store folder", root))?;
        let store = Self {
            root: root.to_path_buf(),
        };
        store.remove_abandoned_writes();
        Ok(store)
    }

    /// The store's folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    fn remove_abandoned_writes(&self) {
        let Ok(entries) = fs::read_dir(&self.root) else {
            return;
        };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let Some(rest) = name.strip_prefix(INCOMING) else {
                continue;
            };
            let writer_alive = rest
                .split('-')
                .next()
                .and_then(|pid| pid.parse::<i32>().ok())
                // SAFETY: kill with signal 0 only probes whether the pid exists.
                .is_some_and(|pid| unsafe { libc::kill(pid, 0) } == 0);
            if !writer_alive {
                let _ = fs::remove_dir_all(entry.path());
            }
        }
    }

    /// Stores a demo atomically and returns it.
    pub fn save(&self, new: &NewDemo<'_>) -> Result<Demo, MemoryError> {
        validate_task(new.task)?;
        new.trajectory
            .validate()
            .map_err(|r| MemoryError::Invalid(format!("trajectory not storable: {r}")))?;
        let created_unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let id = self.fresh_id(new.task, created_unix_s);
        let tmp = self
            .root
            .join(format!("{INCOMING}{}-{id}", std::process::id()));
        fs::create_dir_all(&tmp).map_err(io("create", &tmp))?;
        let k = new.bottleneck.intrinsics;
        let meta = DemoMeta {
            format_version: FORMAT_VERSION,
            id: id.clone(),
            task: new.task.to_string(),
            object_class: new.object_class.map(str::to_string),
            created_unix_s,
            control_rate_hz: new.control_rate_hz,
            image_size: [new.bottleneck.width, new.bottleneck.height],
            intrinsics: [k.fx, k.fy, k.cx, k.cy],
            samples: new.trajectory.samples.len(),
            duration_s: new.trajectory.duration(),
        };
        let write = || -> Result<(), MemoryError> {
            save_rgbd(&tmp, BOTTLENECK, new.bottleneck).map_err(|e| MemoryError::Unusable {
                dir: tmp.clone(),
                reason: e.to_string(),
            })?;
            write_synced(&tmp.join(TRAJECTORY), &new.trajectory.to_bytes())?;
            let json = serde_json::to_vec_pretty(&meta).expect("metadata serialises");
            write_synced(&tmp.join(META), &json)
        };
        if let Err(e) = write() {
            let _ = fs::remove_dir_all(&tmp);
            return Err(e);
        }
        let dir = self.root.join(&id);
        fs::rename(&tmp, &dir).map_err(io("move into place", &dir))?;
        sync_dir(&self.root);
        Ok(Demo { dir, meta })
    }

    fn fresh_id(&self, task: &str, created: u64) -> String {
        (0u32..)
            .map(|n| match n {
                0 => format!("{task}-{created}"),
                n => format!("{task}-{created}-{n}"),
            })
            .find(|id| !self.root.join(id).exists())
            .expect("some suffix is free")
    }

    /// Every loadable demo (sorted by time, then id), and the folders that were skipped with
    /// the reason. Hidden folders (writes in progress) are ignored.
    pub fn list(&self) -> Result<(Vec<Demo>, Vec<Skipped>), MemoryError> {
        let mut demos = Vec::new();
        let mut skipped = Vec::new();
        for entry in fs::read_dir(&self.root).map_err(io("list", &self.root))? {
            let entry = entry.map_err(io("list", &self.root))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') || !entry.path().is_dir() {
                continue;
            }
            match Demo::load(&entry.path()) {
                Ok(demo) => demos.push(demo),
                Err(e) => skipped.push(Skipped {
                    dir: entry.path(),
                    reason: e.to_string(),
                }),
            }
        }
        demos.sort_by(|a, b| {
            (a.meta.created_unix_s, &a.meta.id).cmp(&(b.meta.created_unix_s, &b.meta.id))
        });
        Ok((demos, skipped))
    }

    /// The demos of `task`.
    pub fn for_task(&self, task: &str) -> Result<(Vec<Demo>, Vec<Skipped>), MemoryError> {
        let (demos, skipped) = self.list()?;
        Ok((
            demos.into_iter().filter(|d| d.meta.task == task).collect(),
            skipped,
        ))
    }

    /// The demo with `id`.
    pub fn get(&self, id: &str) -> Result<Demo, MemoryError> {
        if id.is_empty() || id.starts_with('.') || id.contains('/') {
            return Err(MemoryError::NotFound(id.to_string()));
        }
        let dir = self.root.join(id);
        if !dir.is_dir() {
            return Err(MemoryError::NotFound(id.to_string()));
        }
        Demo::load(&dir)
    }

    /// Deletes the demo with `id` (a damaged one too).
    pub fn remove(&self, id: &str) -> Result<(), MemoryError> {
        if id.is_empty() || id.starts_with('.') || id.contains('/') {
            return Err(MemoryError::NotFound(id.to_string()));
        }
        let dir = self.root.join(id);
        if !dir.is_dir() {
            return Err(MemoryError::NotFound(id.to_string()));
        }
        // Rename first so a crash mid-delete leaves a hidden folder, not half a demo.
        let doomed = self.root.join(format!("{INCOMING}0-deleted-{id}"));
        fs::rename(&dir, &doomed).map_err(io("remove", &dir))?;
        fs::remove_dir_all(&doomed).map_err(io("remove", &doomed))
    }
}

fn validate_task(task: &str) -> Result<(), MemoryError> {
    let ok = !task.is_empty()
        && task
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(MemoryError::Invalid(format!(
            "task name `{task}` must be non-empty ASCII letters, digits, '_' or '-'"
        )))
    }
}

impl Demo {
    /// Loads and checks a demo folder: metadata version, bottleneck image, trajectory.
    pub fn load(dir: &Path) -> Result<Self, MemoryError> {
        let unusable = |reason: String| MemoryError::Unusable {
            dir: dir.to_path_buf(),
            reason,
        };
        let meta_path = dir.join(META);
        let text = fs::read_to_string(&meta_path)
            .map_err(|e| unusable(format!("cannot read {META}: {e}")))?;
        // Check the version before the full schema so a newer format gets a clear message.
        let version = serde_json::from_str::<serde_json::Value>(&text)
            .map_err(|e| unusable(format!("{META} is not JSON: {e}")))?
            .get("format_version")
            .and_then(|v| v.as_u64());
        if version != Some(FORMAT_VERSION as u64) {
            return Err(unusable(format!(
                "format version {version:?}, this build reads version {FORMAT_VERSION}"
            )));
        }
        let meta: DemoMeta =
            serde_json::from_str(&text).map_err(|e| unusable(format!("{META}: {e}")))?;
        let demo = Demo {
            dir: dir.to_path_buf(),
            meta,
        };
        let trajectory = demo.trajectory().map_err(|e| unusable(e.to_string()))?;
        if trajectory.samples.len() != demo.meta.samples {
            return Err(unusable(format!(
                "trajectory has {} samples, metadata says {}",
                trajectory.samples.len(),
                demo.meta.samples
            )));
        }
        let image = demo.bottleneck().map_err(|e| unusable(e.to_string()))?;
        if [image.width, image.height] != demo.meta.image_size {
            return Err(unusable("bottleneck size differs from metadata".into()));
        }
        Ok(demo)
    }

    /// The bottleneck observation.
    pub fn bottleneck(&self) -> Result<RgbdImage, MemoryError> {
        load_rgbd(&self.dir, BOTTLENECK).map_err(|e| MemoryError::Unusable {
            dir: self.dir.clone(),
            reason: e.to_string(),
        })
    }

    /// Path of the trajectory file (what the control process replays).
    pub fn trajectory_path(&self) -> PathBuf {
        self.dir.join(TRAJECTORY)
    }

    /// The recorded motion.
    pub fn trajectory(&self) -> Result<Trajectory, MemoryError> {
        Trajectory::load(&self.trajectory_path()).map_err(|e| MemoryError::Unusable {
            dir: self.dir.clone(),
            reason: e.to_string(),
        })
    }

    fn embedding_path(&self, model_tag: u64, kind: EmbeddingKind) -> PathBuf {
        self.dir
            .join(format!("embedding-{model_tag:016x}-{}.f32", kind.name()))
    }

    /// The cached `kind` embedding for the model with `model_tag`, if computed before. A
    /// demo from before embeddings had kinds keeps its whole-frame CLS in
    /// `embedding-<tag>.f32`; that file still answers for [`EmbeddingKind::Whole`].
    pub fn cached_embedding(&self, model_tag: u64, kind: EmbeddingKind) -> Option<Vec<f32>> {
        read_embedding(&self.embedding_path(model_tag, kind)).or_else(|| {
            (kind == EmbeddingKind::Whole)
                .then(|| read_embedding(&self.dir.join(format!("embedding-{model_tag:016x}.f32"))))
                .flatten()
        })
    }

    /// Caches the `kind` embedding for the model with `model_tag` (atomically).
    pub fn cache_embedding(
        &self,
        model_tag: u64,
        kind: EmbeddingKind,
        values: &[f32],
    ) -> Result<(), MemoryError> {
        write_embedding(&self.embedding_path(model_tag, kind), values)
    }

    /// The cached `kind` embedding at `turns` turns of the bottleneck's crop
    /// ([`perception_proc::turns`]) for the model with `model_tag`, if computed before; at
    /// one turn, the plain cached embedding.
    pub fn cached_turned(
        &self,
        model_tag: u64,
        kind: EmbeddingKind,
        turns: usize,
    ) -> Option<Turned> {
        if turns <= 1 {
            return self.cached_embedding(model_tag, kind).map(Turned::one);
        }
        Turned::unpack(&read_embedding(&self.turned_path(model_tag, kind, turns))?)
    }

    /// Caches the `kind` embedding at `turns` turns (atomically); at one turn, as the plain
    /// embedding.
    pub fn cache_turned(
        &self,
        model_tag: u64,
        kind: EmbeddingKind,
        turns: usize,
        turned: &Turned,
    ) -> Result<(), MemoryError> {
        match turned.parts.as_slice() {
            [one] if turns <= 1 => self.cache_embedding(model_tag, kind, one),
            _ => write_embedding(&self.turned_path(model_tag, kind, turns), &turned.pack()),
        }
    }

    fn turned_path(&self, model_tag: u64, kind: EmbeddingKind, turns: usize) -> PathBuf {
        self.dir.join(format!(
            "embedding-{model_tag:016x}-{}-turns{turns}.f32",
            kind.name()
        ))
    }
}

/// Writes `values` as little-endian f32s at `path`, atomically (a temporary file moved into
/// place).
fn write_embedding(path: &Path, values: &[f32]) -> Result<(), MemoryError> {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    write_synced(&tmp, &bytes)?;
    fs::rename(&tmp, path).map_err(io("move into place", path))
}

/// Little-endian f32s; None for a missing, empty, ragged or non-finite file.
fn read_embedding(path: &Path) -> Option<Vec<f32>> {
    let bytes = fs::read(path).ok()?;
    if bytes.is_empty() || bytes.len() % 4 != 0 {
        return None;
    }
    let values: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    values.iter().all(|v| v.is_finite()).then_some(values)
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), MemoryError> {
    let mut file = fs::File::create(path).map_err(io("create", path))?;
    file.write_all(bytes).map_err(io("write", path))?;
    file.sync_all().map_err(io("sync", path))
}

fn sync_dir(dir: &Path) {
    // Makes the rename durable; failure only weakens durability, never correctness.
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use motion::trajectory::TrajectorySample;
    use shm_types::Intrinsics;

    fn image() -> RgbdImage {
        let (w, h) = (8u32, 6u32);
        RgbdImage {
            width: w,
            height: h,
            intrinsics: Intrinsics {
                fx: 10.0,
                fy: 10.0,
                cx: 4.0,
                cy: 3.0,
            },
            depth_scale: 0.001,
            rgb: (0..w * h * 3).map(|i| i as u8).collect(),
            depth: (0..w * h).map(|i| 400 + i as u16).collect(),
            world_from_camera: None,
            world_from_ee: None,
            seq: 7,
        }
    }

    fn trajectory() -> Trajectory {
        Trajectory {
            samples: (0..50)
                .map(|i| TrajectorySample {
                    t: i as f64 * 0.002,
                    twist: [0.0, 0.0, -0.05, 0.0, 0.0, 0.0],
                    gripper: if i > 25 { 1.0 } else { 0.0 },
                })
                .collect(),
        }
    }

    fn save(store: &DemoStore, task: &str) -> Demo {
        let (img, traj) = (image(), trajectory());
        store
            .save(&NewDemo {
                task,
                object_class: Some("apple"),
                bottleneck: &img,
                trajectory: &traj,
                control_rate_hz: 500.0,
            })
            .unwrap()
    }

    #[test]
    fn round_trip_list_show_remove() {
        let tmp = tempfile::tempdir().unwrap();
        let store = DemoStore::open(tmp.path()).unwrap();
        let a = save(&store, "grasp");
        let b = save(&store, "insert");
        assert_ne!(a.meta.id, b.meta.id);
        let (demos, skipped) = store.list().unwrap();
        assert_eq!(demos.len(), 2);
        assert!(skipped.is_empty());
        let got = store.get(&a.meta.id).unwrap();
        assert_eq!(got.meta, a.meta);
        assert_eq!(got.bottleneck().unwrap().depth, image().depth);
        assert_eq!(got.trajectory().unwrap(), trajectory());
        assert_eq!(store.for_task("grasp").unwrap().0.len(), 1);
        store.remove(&a.meta.id).unwrap();
        assert!(matches!(
            store.get(&a.meta.id),
            Err(MemoryError::NotFound(_))
        ));
        assert_eq!(store.list().unwrap().0.len(), 1);
    }

    #[test]
    fn crash_mid_write_leaves_nothing_that_loads() {
        let tmp = tempfile::tempdir().unwrap();
        let store = DemoStore::open(tmp.path()).unwrap();
        let good = save(&store, "grasp");
        // A writer that died after writing half a demo: its pid no longer exists.
        let half = tmp.path().join(format!("{INCOMING}999999999-grasp-1"));
        fs::create_dir_all(&half).unwrap();
        fs::copy(good.trajectory_path(), half.join(TRAJECTORY)).unwrap();
        let (demos, skipped) = store.list().unwrap();
        assert_eq!(demos.len(), 1, "the half demo must not load");
        assert!(
            skipped.is_empty(),
            "a write in progress is not a damaged demo"
        );
        DemoStore::open(tmp.path()).unwrap();
        assert!(!half.exists(), "re-opening removes abandoned writes");
    }

    #[test]
    fn corrupt_and_version_mismatch_are_skipped_with_reasons() {
        let tmp = tempfile::tempdir().unwrap();
        let store = DemoStore::open(tmp.path()).unwrap();
        let good = save(&store, "grasp");
        let corrupt = save(&store, "grasp");
        fs::write(corrupt.trajectory_path(), b"DBTRAJ01garbage").unwrap();
        let old = save(&store, "grasp");
        let meta = fs::read_to_string(old.dir.join(META)).unwrap();
        fs::write(
            old.dir.join(META),
            meta.replace("\"format_version\": 1", "\"format_version\": 99"),
        )
        .unwrap();
        let (demos, skipped) = store.list().unwrap();
        assert_eq!(demos.len(), 1);
        assert_eq!(demos[0].meta.id, good.meta.id);
        assert_eq!(skipped.len(), 2);
        let reasons: Vec<_> = skipped.iter().map(|s| s.reason.clone()).collect();
        assert!(reasons.iter().any(|r| r.contains("corrupt")), "{reasons:?}");
        assert!(
            reasons
                .iter()
                .any(|r| r.contains("version 99") || r.contains("Some(99)")),
            "{reasons:?}"
        );
        // Skipping never deletes: the damaged files are still there for a person to inspect.
        assert!(corrupt.trajectory_path().exists() && old.dir.join(META).exists());
    }

    #[test]
    fn embeddings_are_cached_per_model_and_kind() {
        let tmp = tempfile::tempdir().unwrap();
        let store = DemoStore::open(tmp.path()).unwrap();
        let demo = save(&store, "grasp");
        let (whole, crop) = (EmbeddingKind::Whole, EmbeddingKind::ObjectCrop);
        assert!(demo.cached_embedding(1, crop).is_none());
        demo.cache_embedding(1, crop, &[0.5, -0.25]).unwrap();
        assert_eq!(demo.cached_embedding(1, crop).unwrap(), vec![0.5, -0.25]);
        assert!(demo.cached_embedding(2, crop).is_none());
        assert!(demo.cached_embedding(1, whole).is_none());
        assert!(
            demo.cached_embedding(1, EmbeddingKind::ObjectPatches)
                .is_none()
        );
    }

    #[test]
    fn turned_embeddings_are_cached_per_count_of_turns() {
        let tmp = tempfile::tempdir().unwrap();
        let store = DemoStore::open(tmp.path()).unwrap();
        let demo = save(&store, "grasp");
        let set = EmbeddingKind::ObjectPatchSet;
        let turned = Turned {
            parts: vec![vec![1.0, 0.0], vec![0.0, 1.0, 0.5]],
        };
        assert!(demo.cached_turned(1, set, 12).is_none());
        demo.cache_turned(1, set, 12, &turned).unwrap();
        assert_eq!(demo.cached_turned(1, set, 12), Some(turned));
        // Another count of turns, or none, is another embedding.
        assert!(demo.cached_turned(1, set, 8).is_none());
        assert!(demo.cached_turned(1, set, 1).is_none());
        // One turn is the plain embedding, both ways.
        demo.cache_turned(1, set, 1, &Turned::one(vec![0.5]))
            .unwrap();
        assert_eq!(demo.cached_embedding(1, set), Some(vec![0.5]));
        assert_eq!(demo.cached_turned(1, set, 1), Some(Turned::one(vec![0.5])));
    }

    #[test]
    fn a_demo_from_before_kinds_keeps_its_whole_frame_embedding() {
        let tmp = tempfile::tempdir().unwrap();
        let store = DemoStore::open(tmp.path()).unwrap();
        let demo = save(&store, "grasp");
        let legacy: Vec<u8> = [0.25f32, 0.75]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        fs::write(demo.dir.join("embedding-00000000000000ab.f32"), legacy).unwrap();
        let loaded = store.get(&demo.meta.id).unwrap();
        assert_eq!(
            loaded.cached_embedding(0xab, EmbeddingKind::Whole).unwrap(),
            vec![0.25, 0.75]
        );
        // It is not a crop embedding: that one is computed (from the bottleneck) and cached.
        assert!(
            loaded
                .cached_embedding(0xab, EmbeddingKind::ObjectCrop)
                .is_none()
        );
        // A damaged cache file reads as missing, never as values.
        fs::write(
            loaded.dir.join("embedding-00000000000000ab-crop.f32"),
            b"abc",
        )
        .unwrap();
        assert!(
            loaded
                .cached_embedding(0xab, EmbeddingKind::ObjectCrop)
                .is_none()
        );
    }

    #[test]
    fn bad_task_names_are_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let store = DemoStore::open(tmp.path()).unwrap();
        let (img, traj) = (image(), trajectory());
        let err = store
            .save(&NewDemo {
                task: "../etc",
                object_class: None,
                bottleneck: &img,
                trajectory: &traj,
                control_rate_hz: 500.0,
            })
            .unwrap_err();
        assert!(err.to_string().contains("task name"));
    }
}
