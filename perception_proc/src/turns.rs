//! A demo's object seen at several turns, so that retrieval does not depend on how the
//! object lay when it was shown.
//!
//! Why: DINO's descriptors are not rotation invariant, and a live object lies at another yaw
//! than the demo's (the tabletop draws ±45°; a user puts it down anyhow). Seen from above,
//! a turn of the object is a turn of the wrist image about the object, so the demo's crop is
//! re-imaged with its pixels turned about the crop's centre ([`crate::yaw_check::turn_window`])
//! and its foreground patches turned with them ([`turn_mask`]), one crop pass per turn,
//! once per demo (cached beside it). A live view scores against a demo by its best turn
//! ([`Turned::similarity`]). Measured (`supervisor bench retrieval`, dev split, noise, two
//! distractors): the README's figures.
//!
//! A turned demo travels as one vector ([`Turned::pack`]): the number of turns, each
//! turn's length, then the turns one after another.

use crate::geometry::RgbdView;
use crate::model::Features;
use crate::object_crop::{self, Fallback};
use crate::pipeline::{Perception, PerceptionError};
use nalgebra::Isometry3;
use shm_types::EmbeddingKind;

/// `n` turns evenly over the whole circle, degrees, the first 0 (the crop as it is); one
/// turn for `n` = 0 or 1.
pub fn turns_deg(n: usize) -> Vec<f64> {
    let n = n.max(1);
    (0..n).map(|i| 360.0 * i as f64 / n as f64).collect()
}

/// A `grid` x `grid` patch mask turned by `angle` radians about its centre, as
/// [`crate::yaw_check::turn_window`] turns pixels (each patch takes the one it came from;
/// patches that came from outside the grid are not the object's).
pub fn turn_mask(mask: &[bool], grid: usize, angle: f64) -> Vec<bool> {
    let (s, c) = angle.sin_cos();
    let centre = grid as f64 / 2.0;
    let inside = |x: f64| (0.0..grid as f64).contains(&x);
    (0..grid * grid)
        .map(|i| {
            let (dx, dy) = (
                (i % grid) as f64 + 0.5 - centre,
                (i / grid) as f64 + 0.5 - centre,
            );
            let (sx, sy) = (centre + c * dx + s * dy, centre - s * dx + c * dy);
            inside(sx) && inside(sy) && mask.get(sy as usize * grid + sx as usize) == Some(&true)
        })
        .collect()
}

/// One embedding per turn of a demo's crop, of one kind (a single one when the crop fell
/// back to the whole frame, or for the whole-frame kind, which no turn changes).
#[derive(Debug, Clone, PartialEq)]
pub struct Turned {
    /// The embedding at each turn, the crop as it is first.
    pub parts: Vec<Vec<f32>>,
}

impl Turned {
    /// An embedding at one turn only: what a demo without turns is.
    pub fn one(values: Vec<f32>) -> Self {
        Self {
            parts: vec![values],
        }
    }

    /// How alike `live` is to the demo at its best turn ([`object_crop::similarity`]); 0
    /// with no part.
    pub fn similarity(&self, kind: EmbeddingKind, live: &[f32]) -> f32 {
        (self.parts.iter())
            .map(|p| object_crop::similarity(kind, live, p))
            .reduce(f32::max)
            .unwrap_or(0.0)
    }

    /// The turns as one vector (module docs).
    pub fn pack(&self) -> Vec<f32> {
        let mut out = vec![self.parts.len() as f32];
        out.extend(self.parts.iter().map(|p| p.len() as f32));
        for p in &self.parts {
            out.extend_from_slice(p);
        }
        out
    }

    /// The turns of a packed vector; None when it is not one.
    pub fn unpack(packed: &[f32]) -> Option<Self> {
        let (&n, rest) = packed.split_first()?;
        let n = whole(n)?;
        if n == 0 || rest.len() < n {
            return None;
        }
        let (lens, mut data) = rest.split_at(n);
        let mut parts = Vec::with_capacity(n);
        for &len in lens {
            let len = whole(len).filter(|&l| l > 0 && l <= data.len())?;
            let (part, next) = data.split_at(len);
            parts.push(part.to_vec());
            data = next;
        }
        data.is_empty().then_some(Self { parts })
    }
}

/// A demo's embedding of one kind at each turn of its crop ([`crate::turns`]).
#[derive(Debug, Clone, PartialEq)]
pub struct TurnedEmbedding {
    /// The kind it is: `Whole` after a fallback, as for [`Embedded`].
    pub kind: EmbeddingKind,
    /// One part per turn (one only after a fallback or for the whole-frame kind).
    pub turned: Turned,
    /// Why the crop fell back to the whole frame, if it did.
    pub fallback: Option<Fallback>,
}

/// [`object_crop::embed_near`] for a demo's bottleneck, of each of `kinds`, at each of `turns_deg` of its
/// crop: the crop's pixels and its object patches turned about the crop's centre, one crop
/// pass a turn shared by the kinds. A kind that falls back (no window, no object patches)
/// is the whole frame's CLS, once.
pub fn embed_turned(
    perception: &mut Perception,
    features: &Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
    (kinds, aim): (&[EmbeddingKind], (f64, f64)),
    turns_deg: &[f64],
) -> Result<Vec<TurnedEmbedding>, PerceptionError> {
    let whole = |why: Option<Fallback>| TurnedEmbedding {
        kind: EmbeddingKind::Whole,
        turned: Turned::one(features.cls.clone()),
        fallback: why,
    };
    let window = object_crop::window_near(perception, features, rgbd, world_from_camera, aim)?;
    let window = match window {
        Ok(w) => w,
        Err(why) => return Ok(kinds.iter().map(|_| whole(Some(why))).collect()),
    };
    let crop = object_crop::crop_features(perception, rgbd, &window)?;
    let mask = object_crop::foreground_mask(perception, &crop, rgbd, world_from_camera, &window);
    // The crop as it is decides each kind: without its value there, the kind falls back as
    // [`object_crop::embed`] does, and no turn is imaged for it.
    let mut out: Vec<TurnedEmbedding> = (kinds.iter())
        .map(
            |&kind| match object_crop::values_of(kind, &crop, mask.as_deref()) {
                _ if kind == EmbeddingKind::Whole => whole(None),
                None => whole(Some(Fallback::NoForeground)),
                Some(v) => TurnedEmbedding {
                    kind,
                    turned: Turned::one(v),
                    fallback: None,
                },
            },
        )
        .collect();
    if out.iter().all(|e| e.kind == EmbeddingKind::Whole) {
        return Ok(out);
    }
    let mut pixels = rgbd.rgb.to_vec();
    for &deg in turns_deg.iter().filter(|&&d| d != 0.0) {
        let angle = deg.to_radians();
        let size = (rgbd.width, rgbd.height);
        crate::yaw_check::turn_window(rgbd.rgb, size, &window.map, angle, &mut pixels);
        let (f, _) =
            (perception.dino()).features_in(&pixels, rgbd.width, rgbd.height, window.map)?;
        let m = mask.as_ref().map(|m| turn_mask(m, f.grid, angle));
        for e in out.iter_mut().filter(|e| e.kind != EmbeddingKind::Whole) {
            // A turn whose object patches all left the crop adds no part.
            if let Some(v) = object_crop::values_of(e.kind, &f, m.as_deref()) {
                e.turned.parts.push(v);
            }
        }
    }
    Ok(out)
}

/// `v` as a count, when it is one.
fn whole(v: f32) -> Option<usize> {
    (v >= 0.0 && v.fract() == 0.0 && v < 1e9).then_some(v as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turns_cover_the_circle_from_zero() {
        assert_eq!(turns_deg(4), [0.0, 90.0, 180.0, 270.0]);
        assert_eq!(turns_deg(0), [0.0]);
        assert_eq!(turns_deg(1), [0.0]);
    }

    #[test]
    fn a_mask_turns_as_pixels_do() {
        // One patch right of the centre row of a 4x4 grid; a positive angle turns content
        // clockwise on screen (x right, y down): a quarter turn takes it below the centre.
        let grid = 4;
        let mut mask = vec![false; grid * grid];
        mask[grid + 3] = true;
        let turned = turn_mask(&mask, grid, std::f64::consts::FRAC_PI_2);
        let on: Vec<usize> = (0..turned.len()).filter(|&i| turned[i]).collect();
        assert_eq!(on, [3 * grid + 2]);
        // No turn: the mask as it is; a full turn: the same.
        assert_eq!(turn_mask(&mask, grid, 0.0), mask);
        assert_eq!(turn_mask(&mask, grid, std::f64::consts::TAU), mask);
    }

    #[test]
    fn a_mask_turns_with_the_pixels_of_its_crop() {
        use crate::preprocess::{CropMap, PATCH};
        // A crop of 8x8 patches, one frame pixel per model pixel; one patch painted white.
        let (grid, side) = (8, 8 * PATCH);
        let map = CropMap::window(side, side, 0, 0, side, side);
        let mut mask = vec![false; grid * grid];
        mask[grid + 6] = true;
        let mut rgb = vec![0u8; side * side * 3];
        for (i, px) in rgb.chunks_exact_mut(3).enumerate() {
            let (x, y) = (i % side / PATCH, i / side / PATCH);
            if mask[y * grid + x] {
                px.fill(255);
            }
        }
        for deg in [30.0f64, 90.0, 200.0] {
            let mut turned = rgb.clone();
            crate::yaw_check::turn_window(&rgb, (side, side), &map, deg.to_radians(), &mut turned);
            // The patch the white patch's pixels went to (the brightest).
            let brightness = |p: usize| -> u32 {
                let (px, py) = (p % grid * PATCH, p / grid * PATCH);
                (0..PATCH * PATCH)
                    .map(|k| u32::from(turned[((py + k / PATCH) * side + px + k % PATCH) * 3]))
                    .sum()
            };
            let brightest = (0..grid * grid).max_by_key(|&p| brightness(p)).unwrap();
            let on: Vec<usize> = turn_mask(&mask, grid, deg.to_radians())
                .iter()
                .enumerate()
                .filter_map(|(i, &m)| m.then_some(i))
                .collect();
            assert_eq!(on, [brightest], "{deg}°");
        }
    }

    #[test]
    fn a_live_view_scores_by_its_best_turn() {
        let t = Turned {
            parts: vec![vec![1.0, 0.0], vec![0.0, 1.0]],
        };
        let kind = EmbeddingKind::ObjectPatches;
        assert!((t.similarity(kind, &[0.0, 1.0]) - 1.0).abs() < 1e-6);
        assert!((t.similarity(kind, &[1.0, 1.0]) - 0.5f32.sqrt()).abs() < 1e-6);
        assert_eq!(Turned { parts: vec![] }.similarity(kind, &[1.0, 0.0]), 0.0);
    }

    #[test]
    fn packs_round_trip_and_malformed_ones_are_refused() {
        let t = Turned {
            parts: vec![vec![1.0, 2.0, 3.0], vec![4.0]],
        };
        assert_eq!(Turned::unpack(&t.pack()), Some(t.clone()));
        let packed = t.pack();
        assert_eq!(Turned::unpack(&packed[..packed.len() - 1]), None);
        assert_eq!(Turned::unpack(&[2.0, 1.0]), None);
        assert_eq!(Turned::unpack(&[1.5, 1.0, 0.0]), None);
        assert_eq!(Turned::unpack(&[]), None);
        assert_eq!(Turned::unpack(&[1.0, 0.0]), None);
    }
}
