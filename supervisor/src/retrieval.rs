//! Retrieval: rank a task's demonstrations by the cosine similarity of their bottleneck
//! embedding to the live frame's. Both sides embed the same way
//! ([`perception_proc::object_crop`], [`DEFAULT_KIND`] by default: the object's crop, since the
//! whole frame is mostly table) and are only compared at the same model and kind; a demo
//! that lacks the live embedding's kind (recorded before kinds, or the live frame fell back
//! to the whole frame) has it computed from its stored bottleneck on first use and cached.

use crate::memory::{Demo, MemoryError};
use camera_proc::RgbdImage;
use perception_proc::config::PerceptionConfig;
use perception_proc::object_crop::{self, Embedded};
use perception_proc::pipeline::{Perception, PerceptionError, view_of};
use shm_types::EmbeddingKind;
use std::path::{Path, PathBuf};

pub use perception_proc::object_crop::DEFAULT_KIND;

/// Why a demo's embedding could not be had.
#[derive(Debug, thiserror::Error)]
pub enum RetrievalError {
    /// The demo (or the store) failed.
    #[error(transparent)]
    Memory(#[from] MemoryError),
    /// The supervisor's own model could not start or run.
    #[error("embedding demo bottlenecks in the supervisor: {0}")]
    Perception(#[from] PerceptionError),
    /// The `[perception]` settings could not be read.
    #[error(transparent)]
    Config(#[from] perception_proc::config::ConfigError),
    /// The supervisor's model is not the one perception runs.
    #[error(
        "the supervisor's model (tag {ours:016x}, from `{config}` [perception]) differs from the \
         running perception's (tag {live:016x}): run both with the same config"
    )]
    OtherModel {
        /// This process's model tag.
        ours: u64,
        /// The live embedding's model tag.
        live: u64,
        /// The config file read.
        config: PathBuf,
    },
}

/// Embeds bottleneck images in this process, with the model `[perception]` of a config file
/// names; the model is only opened the first time a demo needs it.
pub struct Embedder {
    config: PathBuf,
    perception: Option<Perception>,
}

impl Embedder {
    /// An embedder for the `[perception]` model of `config` (nothing is loaded yet).
    pub fn new(config: &Path) -> Self {
        Self {
            config: config.to_path_buf(),
            perception: None,
        }
    }

    /// An embedder on an open model.
    pub fn with(perception: Perception) -> Self {
        Self {
            config: PathBuf::new(),
            perception: Some(perception),
        }
    }

    /// The model, opened on first use.
    pub fn perception(&mut self) -> Result<&mut Perception, RetrievalError> {
        if self.perception.is_none() {
            let cfg = PerceptionConfig::load(&self.config)?;
            let mut p = Perception::new(cfg.dino(), cfg.align())?;
            p.refine = cfg.refinement();
            self.perception = Some(p);
        }
        Ok(self.perception.as_mut().expect("opened above"))
    }

    /// The embedding kind perception publishes and retrieval ranks by: `[perception]
    /// embedding` of the config ([`DEFAULT_KIND`] for an embedder on an open model).
    pub fn kind(&self) -> Result<EmbeddingKind, RetrievalError> {
        if self.config.as_os_str().is_empty() {
            return Ok(DEFAULT_KIND);
        }
        Ok(PerceptionConfig::load(&self.config)?.embedding.kind())
    }

    /// The `kind` embedding of `image` (one forward pass, two for the crop kinds).
    pub fn embed(
        &mut self,
        image: &RgbdImage,
        kind: EmbeddingKind,
    ) -> Result<Embedded, RetrievalError> {
        embed_image(self.perception()?, image, kind)
    }
}

/// The `kind` embedding of `image` with `perception`'s model.
pub fn embed_image(
    perception: &mut Perception,
    image: &RgbdImage,
    kind: EmbeddingKind,
) -> Result<Embedded, RetrievalError> {
    let view = view_of(image);
    let (features, _) = perception.features(&view)?;
    let wfc = image.world_from_camera;
    Ok(object_crop::embed(
        perception,
        &features,
        &view,
        wfc.as_ref(),
        kind,
    )?)
}

/// `demo`'s bottleneck embedding of `kind` for the model `model_tag`: from its cache, or
/// computed from the stored bottleneck and cached. A bottleneck whose crop falls back (no
/// object found in it) keeps its whole-frame CLS under `kind`: it is what the live side's
/// rule gives that view too. The flag says whether it was computed now.
pub fn demo_embedding(
    demo: &Demo,
    model_tag: u64,
    kind: EmbeddingKind,
    embedder: &mut Embedder,
) -> Result<(Vec<f32>, bool), RetrievalError> {
    if let Some(e) = demo.cached_embedding(model_tag, kind) {
        return Ok((e, false));
    }
    let perception = embedder.perception()?;
    let ours = perception.model_tag();
    if ours != model_tag {
        return Err(RetrievalError::OtherModel {
            ours,
            live: model_tag,
            config: embedder.config.clone(),
        });
    }
    let image = demo.bottleneck()?;
    let e = embedder.embed(&image, kind)?;
    if let Some(why) = e.fallback {
        tracing::warn!(
            "demo {}: no object crop in its bottleneck ({why}); its whole-frame CLS stands in",
            demo.meta.id
        );
    }
    demo.cache_embedding(model_tag, kind, &e.values)?;
    Ok((e.values, true))
}

/// A demo and its similarity to the live frame.
#[derive(Debug, Clone)]
pub struct Ranked {
    /// The demo.
    pub demo: Demo,
    /// Cosine similarity of the embeddings ([`node::stats::cosine`]), in [-1, 1].
    pub score: f32,
}

/// Cosine similarity of two embeddings ([`node::stats::cosine`]: 0, never NaN, for
/// mismatched lengths, zero vectors or non-finite values).
pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    node::stats::cosine(a, b) as f32
}

/// The demos ranked best first. Each comes with its embedding; demos of another task must
/// already have been filtered out by the caller.
pub fn rank(live: &[f32], demos: Vec<(Demo, Vec<f32>)>) -> Vec<Ranked> {
    let mut ranked: Vec<Ranked> = demos
        .into_iter()
        .map(|(demo, e)| Ranked {
            score: cosine(live, &e),
            demo,
        })
        .collect();
    ranked.sort_by(|a, b| b.score.total_cmp(&a.score));
    ranked
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::memory::DemoMeta;

    fn demo(id: &str) -> Demo {
        Demo {
            dir: id.into(),
            meta: DemoMeta {
                format_version: crate::memory::FORMAT_VERSION,
                id: id.into(),
                task: "grasp".into(),
                object_class: None,
                created_unix_s: 0,
                control_rate_hz: 500.0,
                image_size: [1, 1],
                intrinsics: [1.0; 4],
                samples: 1,
                duration_s: 0.0,
            },
        }
    }

    /// The real model on a small fixed set: the tabletop bench's training demos (two per
    /// class: apple, pear, mug; bottlenecks as the bench records them) and each class's
    /// unseen object moved and turned in the live view, the arm where a trial starts. The default embedding
    /// ranks the same-class demo first for each; the demos were stored without it (as a
    /// demo from before embedding kinds), so it is computed from the bottleneck and cached.
    #[test]
    fn retrieval_picks_the_same_class_demo_of_a_small_fixed_set() {
        use crate::tabletop::{BenchObjects, Role, trials};
        use crate::teacher::{self, TeacherParams};
        let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let config = repo.join("dinobot.toml");
        let scene_path = crate::showcase::scene_path(&config).unwrap();
        let base: toml::Table =
            toml::from_str(&std::fs::read_to_string(&scene_path).unwrap()).unwrap();
        let control = control_proc::config::load(&config).unwrap();
        let objects = BenchObjects::load(&repo.join("bench/tabletop_objects.toml"))
            .unwrap()
            .objects;
        let params = TeacherParams::default();
        let store_dir = tempfile::tempdir().unwrap();
        let store = crate::memory::DemoStore::open(store_dir.path()).unwrap();
        let trajectory = control_proc::trajectory::Trajectory {
            samples: vec![control_proc::trajectory::TrajectorySample {
                t: 0.0,
                twist: [0.0; 6],
                gripper: 0.0,
            }],
        };
        for o in objects.iter().filter(|o| o.role == Role::Train) {
            let mut world = trials::object_world(&base, &scene_path, &control, o).unwrap();
            let pose = world.scene.objects[0].world_pose();
            world
                .reset_arm(&teacher::bottleneck_pose(&pose, &params))
                .unwrap();
            let image = world.capture().unwrap();
            store
                .save(&crate::memory::NewDemo {
                    task: "grasp",
                    object_class: Some(&o.class),
                    bottleneck: &image,
                    trajectory: &trajectory,
                    control_rate_hz: 500.0,
                })
                .unwrap();
        }
        let pcfg = PerceptionConfig::load(&config).unwrap();
        let mut embedder = Embedder::with(Perception::new(pcfg.dino(), pcfg.align()).unwrap());
        let tag = embedder.perception().unwrap().model_tag();
        let (demos, _) = store.for_task("grasp").unwrap();
        assert_eq!(demos.len(), 6);
        for o in objects.iter().filter(|o| o.role == Role::Unseen) {
            let mut world = trials::object_world(&base, &scene_path, &control, o).unwrap();
            world.scene.set_object_pose(0, 0.07, -0.05, 0.5).unwrap();
            trials::coarse_start(&mut world, &params).unwrap().unwrap();
            let live = embedder
                .embed(&world.capture().unwrap(), DEFAULT_KIND)
                .unwrap();
            assert_eq!(live.kind, DEFAULT_KIND, "{}: {:?}", o.name(), live.fallback);
            let with: Vec<(Demo, Vec<f32>)> = demos
                .iter()
                .map(|d| {
                    let (e, _) = demo_embedding(d, tag, live.kind, &mut embedder).unwrap();
                    (d.clone(), e)
                })
                .collect();
            let ranked = rank(&live.values, with);
            let got = ranked[0].demo.meta.object_class.as_deref();
            assert_eq!(
                got,
                Some(o.class.as_str()),
                "{} retrieved {got:?}: {:?}",
                o.name(),
                ranked.iter().map(|r| r.score).collect::<Vec<_>>()
            );
        }
        // Computed once, then cached under the model and kind.
        for d in &demos {
            assert!(d.cached_embedding(tag, DEFAULT_KIND).is_some());
            let (_, computed) = demo_embedding(d, tag, DEFAULT_KIND, &mut embedder).unwrap();
            assert!(!computed);
        }
        // Another model's embedding is refused with the fix, not compared.
        let err = demo_embedding(&demos[0], tag ^ 1, EmbeddingKind::ObjectCrop, &mut embedder)
            .unwrap_err();
        assert!(matches!(err, RetrievalError::OtherModel { .. }), "{err}");
        assert!(err.to_string().contains("same config"), "{err}");
    }

    #[test]
    fn best_first() {
        let live = [1.0, 0.2, 0.0];
        let ranked = rank(
            &live,
            vec![
                (demo("far"), vec![0.0, 0.0, 1.0]),
                (demo("near"), vec![1.0, 0.25, 0.0]),
                (demo("mid"), vec![0.5, 0.5, 0.2]),
            ],
        );
        let ids: Vec<_> = ranked.iter().map(|r| r.demo.meta.id.as_str()).collect();
        assert_eq!(ids, ["near", "mid", "far"]);
    }
}
