//! The trial start's blobs as `bench retrieval` records them, and the ways of choosing
//! among them side by side; the demos' turned embeddings ([`perception_proc::turns`]) and
//! what a live view scores against them.

use super::{Variant, Views};
use crate::tabletop::objects::{BenchObject, Role};
use perception_proc::turns::TurnedEmbedding;
use serde::Serialize;
use shm_types::EmbeddingKind;

/// The variants a trial start's blobs are recorded by, and that are also measured with the
/// demos turned ([`perception_proc::turns`]): the patch mean (what perception publishes),
/// the patch set with the crop CLS, and the crop CLS.
pub const START_VARIANTS: [Variant; 3] = [
    Variant::ForegroundMean,
    Variant::PatchMatchPlusCrop,
    Variant::Crop,
];
/// The embedding kind of a [`START_VARIANTS`] variant.
pub(super) fn kind_of(v: Variant) -> EmbeddingKind {
    START_VARIANTS
        .iter()
        .position(|&a| a == v)
        .map_or(EmbeddingKind::Whole, |k| START_KINDS[k])
}

/// The embedding kinds of [`START_VARIANTS`].
pub(super) const START_KINDS: [EmbeddingKind; 3] = [
    EmbeddingKind::ObjectPatches,
    EmbeddingKind::ObjectPatchSet,
    EmbeddingKind::ObjectCrop,
];

/// A demo's [`START_KINDS`] embeddings at each turn of its crop (`[perception]
/// retrieval_turns`).
pub(super) type TurnedDemo = Vec<TurnedEmbedding>;

/// The similarity of `live` (embedded every way) to a turned demo by [`START_KINDS`]' `k`:
/// its best turn; a demo whose crop fell back compares as it does unturned.
pub(super) fn turned_similarity(live: &Views, demo: &TurnedDemo, k: usize) -> f32 {
    let v = Variant::of_kind(START_KINDS[k]);
    match demo.get(k) {
        Some(t) if t.fallback.is_none() => t.turned.similarity(START_KINDS[k], &live.values[v]),
        // Every variant of a fallen-back view is its whole-frame CLS.
        Some(t) => t.turned.similarity(EmbeddingKind::Whole, &live.values[v]),
        None => 0.0,
    }
}

/// What a start reads from a blob's view.
#[derive(Default)]
pub(super) struct Seen {
    /// Its embeddings.
    pub views: Views,
    /// Its similarity to the demo it is most like (`f32::MIN`: none).
    pub likeness: f32,
    /// One alignment step to that demo.
    pub check: Option<StartCheck>,
    /// Its similarity to each known negative (the report's `negative_demos`).
    pub negatives: Vec<f32>,
}

/// One trial start among several blobs, as seen from each blob's start.
#[derive(Debug, Clone, Serialize)]
pub struct StartRecord {
    /// The trial's object.
    pub object: String,
    /// Its class.
    pub class: String,
    /// Train or unseen.
    pub role: Role,
    /// Trial number.
    pub trial: usize,
    /// Per blob (largest first).
    pub blobs: Vec<BlobRecord>,
}

/// A blob of a trial start.
#[derive(Debug, Clone, Serialize)]
pub struct BlobRecord {
    /// Whether its start lies over a distractor rather than the object.
    pub on_distractor: bool,
    /// Per [`START_VARIANTS`] variant, the similarity to each demo.
    pub similarities: Vec<Vec<f32>>,
    /// Per [`START_VARIANTS`] variant, the similarity to each demo at its best turn.
    pub turned: Vec<Vec<f32>>,
    /// One alignment step from this view to the demo it is most like ([`StartCheck`]).
    pub check: Option<StartCheck>,
    /// Its similarity to each known negative, by the kind the start chooses by.
    pub negatives: Vec<f32>,
}

/// One alignment step of a blob's view against the demo it is most like (by the kind the
/// start chooses by, at the demos' turns when it is turned): whether the demo's object and this one are
/// geometrically the same thing, not only alike in DINO's embedding.
#[derive(Debug, Clone, Serialize)]
pub struct StartCheck {
    /// The demo aligned to (the order of `demo_classes`).
    pub demo: usize,
    /// The estimate's stage (0 coarse, 1 crop, 2 dense, 3 photometric); None: no estimate.
    pub stage: Option<u32>,
    /// Best-buddy pairs before the diversity selection.
    pub candidates: usize,
    /// Pairs that entered the fit.
    pub pairs: usize,
    /// RANSAC inliers.
    pub inliers: usize,
    /// Mean inlier distance after the fit, mm.
    pub residual_mm: f64,
    /// The estimate's confidence.
    pub confidence: f32,
    /// The motion it asks for: mm and degrees.
    pub motion: (f64, f64),
    /// Why there is no estimate.
    pub error: Option<String>,
}

pub(super) fn start_record(
    o: &BenchObject,
    trial: usize,
    seen: &[(nalgebra::Isometry3<f64>, Seen)],
    objects: &[sim::scene::SceneObject],
    demos: &[(String, Views)],
    turned: &[TurnedDemo],
) -> StartRecord {
    let blobs = (seen.iter())
        .map(
            |(
                pose,
                Seen {
                    views,
                    check,
                    negatives,
                    ..
                },
            )| {
                let at = pose.translation.vector;
                BlobRecord {
                    check: check.clone(),
                    negatives: negatives.clone(),
                    turned: (0..START_KINDS.len())
                        .map(|k| {
                            (turned.iter())
                                .map(|t| turned_similarity(views, t, k))
                                .collect()
                        })
                        .collect(),
                    on_distractor: sim::clutter::on_distractor(objects, [at.x, at.y]),
                    similarities: START_VARIANTS
                        .iter()
                        .map(|&v| {
                            let i = Variant::ALL.iter().position(|&a| a == v).unwrap_or(0);
                            (demos.iter())
                                .map(|(_, d)| v.similarity(&views.values[i], &d.values[i]))
                                .collect()
                        })
                        .collect(),
                }
            },
        )
        .collect();
    StartRecord {
        object: o.name(),
        class: o.class.clone(),
        role: o.role,
        trial,
        blobs,
    }
}

pub(super) fn demo_similarities(demos: &[(String, Views)]) -> Vec<Vec<Vec<f32>>> {
    (START_VARIANTS.iter())
        .map(|&v| {
            let i = Variant::ALL.iter().position(|&a| a == v).unwrap_or(0);
            (demos.iter())
                .map(|(_, a)| {
                    (demos.iter())
                        .map(|(_, b)| v.similarity(&a.values[i], &b.values[i]))
                        .collect()
                })
                .collect()
        })
        .collect()
}

/// How often one way of choosing the start's blob chose a distractor, over the trial
/// starts among several blobs: the blob most like a demo by a variant, with the demos as
/// they lay or turned, and (`negatives`) by how much more it is like a demo than like any
/// known negative.
#[derive(Debug, Clone, Serialize)]
pub struct StartRule {
    /// The variant blobs are compared to the demos by.
    pub variant: Variant,
    /// Whether the demos are turned.
    pub turned: bool,
    /// Whether a blob scores its likeness minus its highest similarity to the known
    /// negatives (the objects the demo scenes showed besides their demonstrated ones, by
    /// the kind the start chooses by), not its likeness alone.
    pub negatives: bool,
    /// Starts over a distractor, of every object.
    pub over_distractor: usize,
    /// Of those, on an unseen object.
    pub unseen_over_distractor: usize,
    /// Starts among several blobs (every object; the unseen ones' share follows).
    pub starts: usize,
    /// Starts among several blobs on an unseen object.
    pub unseen_starts: usize,
}

/// Each start rule's starts over a distractor in `starts`: every variant with the demos
/// as they lay and turned, then the published kind's (`published`, an index of
/// [`START_VARIANTS`]) turned likeness less its nearest known negative.
pub(super) fn start_rules(starts: &[StartRecord], published: Option<usize>) -> Vec<StartRule> {
    let mut rules: Vec<(usize, bool, bool)> = [false, true]
        .iter()
        .flat_map(|&turned| (0..START_VARIANTS.len()).map(move |k| (k, turned, false)))
        .collect();
    rules.extend(published.map(|k| (k, true, true)));
    let unseen = |r: &&StartRecord| r.role == Role::Unseen;
    (rules.into_iter())
        .map(|(k, turned, negatives)| {
            let score = |b: &BlobRecord| {
                let s = if turned { &b.turned } else { &b.similarities };
                let like = s[k].iter().copied().fold(f32::MIN, f32::max);
                let not = b.negatives.iter().copied().fold(f32::MIN, f32::max);
                if negatives && not > f32::MIN {
                    like - not
                } else {
                    like
                }
            };
            let wrong = |r: &StartRecord| {
                (r.blobs.iter())
                    .max_by(|a, b| score(a).total_cmp(&score(b)))
                    .is_some_and(|b| b.on_distractor)
            };
            StartRule {
                variant: START_VARIANTS[k],
                turned,
                negatives,
                over_distractor: starts.iter().filter(|r| wrong(r)).count(),
                unseen_over_distractor: starts.iter().filter(unseen).filter(|r| wrong(r)).count(),
                starts: starts.len(),
                unseen_starts: starts.iter().filter(unseen).count(),
            }
        })
        .collect()
}

/// The class of the demo nearest to `live` by [`START_KINDS`]' `k` at the demos' best
/// turns.
pub(super) fn top_turned<'a>(
    live: &Views,
    k: usize,
    demos: &'a [(String, Views)],
    turned: &[TurnedDemo],
) -> Option<&'a str> {
    (demos.iter().zip(turned))
        .map(|((c, _), t)| (c.as_str(), turned_similarity(live, t, k)))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(c, _)| c)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(on_distractor: bool, like: f32, negative: f32) -> BlobRecord {
        let per_kind = vec![vec![like, like - 0.1]; START_KINDS.len()];
        BlobRecord {
            on_distractor,
            similarities: per_kind.clone(),
            turned: per_kind,
            check: None,
            negatives: vec![negative, negative - 0.2],
        }
    }

    fn start(role: Role, blobs: Vec<BlobRecord>) -> StartRecord {
        StartRecord {
            object: "o".into(),
            class: "c".into(),
            role,
            trial: 0,
            blobs,
        }
    }

    #[test]
    fn a_blob_most_like_a_known_negative_loses_the_start_under_the_negatives_rule() {
        // A distractor a little more like a demo than the object, and much more like
        // what a demo scene showed besides its object.
        let starts = [
            start(
                Role::Unseen,
                vec![blob(true, 0.96, 0.99), blob(false, 0.95, 0.90)],
            ),
            start(
                Role::Train,
                vec![blob(false, 0.98, 0.92), blob(true, 0.94, 0.93)],
            ),
        ];
        let rules = start_rules(&starts, Some(0));
        assert_eq!(rules.len(), 2 * START_VARIANTS.len() + 1);
        let plain = &rules[START_VARIANTS.len()];
        let negatives = rules.last().unwrap();
        assert!(plain.turned && !plain.negatives && negatives.negatives);
        assert_eq!(
            (plain.over_distractor, plain.unseen_over_distractor),
            (1, 1)
        );
        assert_eq!((negatives.over_distractor, negatives.starts), (0, 2));
        assert_eq!(negatives.unseen_starts, 1);
    }
}
