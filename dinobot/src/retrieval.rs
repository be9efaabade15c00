//! Retrieval: rank a task's demonstrations by the cosine similarity of their bottleneck
//! embedding to the live frame's. Both sides embed the same way
//! ([`perception_proc::object_crop`], [`DEFAULT_KIND`] by default: the object's crop, since the
//! whole frame is mostly table) and are only compared at the same model and kind; a demo
//! that lacks the live embedding's kind (recorded before kinds, or the live frame fell back
//! to the whole frame) has it computed from its stored bottleneck on first use and cached.
//! A demo's side is embedded at several turns of its crop ([`perception_proc::turns`]), and
//! a live view scores by the best: the live object lies at another yaw than the demo's.

use crate::memory::{Demo, MemoryError};
use nalgebra::Isometry3;
use perception_proc::config::PerceptionConfig;
use perception_proc::geometry::RgbdView;
use perception_proc::model::Features;
use perception_proc::object_crop::{self, Embedded};
use perception_proc::pick;
use perception_proc::pipeline::{Perception, PerceptionError, view_of};
use perception_proc::turns::{self, Turned, TurnedEmbedding};
use shm_types::EmbeddingKind;
use shm_types::RgbdImage;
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
    /// `[perception] retrieval_turns`, read once (every demo asks).
    turns: Option<usize>,
}

impl Embedder {
    /// An embedder for the `[perception]` model of `config` (nothing is loaded yet).
    pub fn new(config: &Path) -> Self {
        Self {
            config: config.to_path_buf(),
            perception: None,
            turns: None,
        }
    }

    /// An embedder on an open model.
    pub fn with(perception: Perception) -> Self {
        Self {
            config: PathBuf::new(),
            perception: Some(perception),
            turns: None,
        }
    }

    /// The model, opened on first use.
    pub fn perception(&mut self) -> Result<&mut Perception, RetrievalError> {
        if self.perception.is_none() {
            let cfg = PerceptionConfig::load(&self.config)?;
            self.perception = Some(cfg.open_session()?);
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

    /// Turns of a demo's crop retrieval compares at: `[perception] retrieval_turns` of the
    /// config (the default for an embedder on an open model), read on first use.
    pub fn turns(&mut self) -> Result<usize, RetrievalError> {
        if let Some(turns) = self.turns {
            return Ok(turns);
        }
        let turns = if self.config.as_os_str().is_empty() {
            PerceptionConfig::default().retrieval_turns
        } else {
            PerceptionConfig::load(&self.config)?.retrieval_turns
        };
        self.turns = Some(turns);
        Ok(turns)
    }

    /// A demo bottleneck `image`'s `kind` embedding at `turns` turns of its crop
    /// ([`embed_turned`]).
    pub fn embed_demo(
        &mut self,
        image: &RgbdImage,
        kind: EmbeddingKind,
        turns: usize,
    ) -> Result<TurnedEmbedding, RetrievalError> {
        let mut e = embed_turned(self.perception()?, image, &[kind], turns)?;
        Ok(e.remove(0))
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

/// The `kind` embedding of `image` with `perception`'s model: of the object under the
/// gripper when it shows several ([`pick::grasp_px`]).
pub fn embed_image(
    perception: &mut Perception,
    image: &RgbdImage,
    kind: EmbeddingKind,
) -> Result<Embedded, RetrievalError> {
    at_grasp(perception, image, |p, features, view, wfc, aim| {
        object_crop::embed_near(p, features, view, wfc, kind, aim)
    })
}

/// `embed` run on `image`'s whole-frame features, view and camera pose, aimed at the
/// object under the gripper ([`pick::grasp_px`]).
fn at_grasp<T>(
    perception: &mut Perception,
    image: &RgbdImage,
    embed: impl FnOnce(
        &mut Perception,
        &Features,
        &RgbdView<'_>,
        Option<&Isometry3<f64>>,
        (f64, f64),
    ) -> Result<T, PerceptionError>,
) -> Result<T, RetrievalError> {
    let view = view_of(image);
    let (features, _) = perception.features(&view)?;
    let wfc = image.world_from_camera;
    let aim = pick::grasp_px(image, perception.sight(&view).plane);
    Ok(embed(perception, &features, &view, wfc.as_ref(), aim)?)
}

/// A demo bottleneck `image`'s embedding of each of `kinds` at `turns` turns of its crop
/// ([`turns::embed_turned`]: one crop pass a turn), of the object under the gripper
/// when it shows several.
pub fn embed_turned(
    perception: &mut Perception,
    image: &RgbdImage,
    kinds: &[EmbeddingKind],
    turns: usize,
) -> Result<Vec<TurnedEmbedding>, RetrievalError> {
    at_grasp(perception, image, |p, features, view, wfc, aim| {
        turns::embed_turned(
            p,
            features,
            view,
            wfc,
            (kinds, aim),
            &turns::turns_deg(turns),
        )
    })
}

/// The `kind` embedding of each object `image` shows ([`object_crop::embed_each`]: one per
/// object when it shows several, for the largest few; else the one [`embed_image`] gives).
pub fn embed_image_each(
    perception: &mut Perception,
    image: &RgbdImage,
    kind: EmbeddingKind,
) -> Result<Vec<Embedded>, RetrievalError> {
    let view = view_of(image);
    let (features, _) = perception.features(&view)?;
    let wfc = image.world_from_camera;
    Ok(object_crop::embed_each(
        perception,
        &features,
        &view,
        wfc.as_ref(),
        kind,
    )?)
}

/// The `kind` embeddings of the objects in a demo bottleneck `image` other than the one
/// under the gripper ([`object_crop::embed_others`]): what the demo scene shows that is
/// not the task's object.
pub fn embed_others(
    perception: &mut Perception,
    image: &RgbdImage,
    kind: EmbeddingKind,
) -> Result<Vec<Embedded>, RetrievalError> {
    at_grasp(perception, image, |p, features, view, wfc, aim| {
        object_crop::embed_others(p, features, view, wfc, kind, aim)
    })
}

/// The demos ranked best first by their best live object: a demo's score is the highest
/// similarity of its embedding (at its best turn) to any of `live`'s objects of `kind` (the
/// clutter around the object is no demo's). Demos of another task must already have been
/// filtered out.
pub fn rank_by_objects(
    live: &[Embedded],
    kind: EmbeddingKind,
    demos: Vec<(Demo, Turned)>,
) -> Vec<Ranked> {
    let mut ranked: Vec<Ranked> = demos
        .into_iter()
        .map(|(demo, e)| Ranked {
            score: (live.iter())
                .filter(|o| o.kind == kind)
                .map(|o| e.similarity(kind, &o.values))
                .reduce(f32::max)
                .unwrap_or(0.0),
            demo,
        })
        .collect();
    ranked.sort_by(|a, b| b.score.total_cmp(&a.score));
    ranked
}

/// `demo`'s bottleneck embedding of `kind` for the model `model_tag`, at the embedder's
/// turns of its crop ([`Embedder::turns`]): from its cache, or computed from the stored
/// bottleneck and cached. A bottleneck whose crop falls back (no object found in it) keeps
/// its whole-frame CLS under `kind`: it is what the live side's rule gives that view too.
/// The flag says whether it was computed now.
pub fn demo_embedding(
    demo: &Demo,
    model_tag: u64,
    kind: EmbeddingKind,
    embedder: &mut Embedder,
) -> Result<(Turned, bool), RetrievalError> {
    let turns = embedder.turns()?;
    if let Some(e) = demo.cached_turned(model_tag, kind, turns) {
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
    let e = embedder.embed_demo(&image, kind, turns)?;
    if let Some(why) = e.fallback {
        tracing::warn!(
            "demo {}: no object crop in its bottleneck ({why}); its whole-frame CLS stands in",
            demo.meta.id
        );
    }
    demo.cache_turned(model_tag, kind, turns, &e.turned)?;
    Ok((e.turned, true))
}

/// A demo and its similarity to the live frame.
#[derive(Debug, Clone)]
pub struct Ranked {
    /// The demo.
    pub demo: Demo,
    /// Similarity of the embeddings ([`object_crop::similarity`]: their cosine, or a patch
    /// set's mean best match), in [-1, 1].
    pub score: f32,
}

/// Cosine similarity of two embeddings ([`node::stats::cosine`]: 0, never NaN, for
/// mismatched lengths, zero vectors or non-finite values).
pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    node::stats::cosine(a, b) as f32
}

/// The demos ranked best first by their similarity of `kind` to `live` at their best turn
/// ([`Turned::similarity`]). Each comes with its embedding; demos of another task must
/// already have been filtered out by the caller.
pub fn rank(live: &[f32], kind: EmbeddingKind, demos: Vec<(Demo, Turned)>) -> Vec<Ranked> {
    let mut ranked: Vec<Ranked> = demos
        .into_iter()
        .map(|(demo, e)| Ranked {
            score: e.similarity(kind, live),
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

    #[test]
    fn best_first() {
        let live = [1.0, 0.2, 0.0];
        let ranked = rank(
            &live,
            EmbeddingKind::ObjectPatches,
            vec![
                (demo("far"), Turned::one(vec![0.0, 0.0, 1.0])),
                (demo("near"), Turned::one(vec![1.0, 0.25, 0.0])),
                (demo("mid"), Turned::one(vec![0.5, 0.5, 0.2])),
            ],
        );
        let ids: Vec<_> = ranked.iter().map(|r| r.demo.meta.id.as_str()).collect();
        assert_eq!(ids, ["near", "mid", "far"]);
    }

    #[test]
    fn a_turned_demo_scores_by_its_best_turn() {
        let live = [0.0, 1.0, 0.0];
        let turned = Turned {
            parts: vec![vec![1.0, 0.0, 0.0], vec![0.0, 1.0, 0.1]],
        };
        let ranked = rank(
            &live,
            EmbeddingKind::ObjectPatches,
            vec![
                (demo("as it lay"), Turned::one(vec![0.5, 0.5, 0.0])),
                (demo("turned"), turned),
            ],
        );
        assert_eq!(ranked[0].demo.meta.id, "turned");
        assert!(ranked[0].score > 0.99, "{}", ranked[0].score);
    }

    #[test]
    fn a_demo_scores_by_its_best_live_object() {
        let object = |values: Vec<f32>, kind| Embedded {
            values,
            kind,
            fallback: None,
        };
        let kind = EmbeddingKind::ObjectPatches;
        let live = [
            object(vec![1.0, 0.0, 0.0], kind),
            object(vec![0.0, 1.0, 0.0], kind),
            // Another kind is never compared.
            object(vec![0.0, 0.0, 1.0], EmbeddingKind::Whole),
        ];
        let ranked = rank_by_objects(
            &live,
            kind,
            vec![
                (demo("other"), Turned::one(vec![0.0, 0.0, 1.0])),
                (demo("second"), Turned::one(vec![0.1, 1.0, 0.0])),
                (demo("first"), Turned::one(vec![1.0, 0.05, 0.0])),
            ],
        );
        let ids: Vec<_> = ranked.iter().map(|r| r.demo.meta.id.as_str()).collect();
        assert_eq!(ids, ["first", "second", "other"]);
        assert_eq!(ranked[2].score, 0.0);
    }
}
