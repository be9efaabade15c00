//! Retrieval embeddings that look at the object, not the table: the whole frame's CLS is
//! dominated by the table texture, which differs with every placement, so retrieval embeds
//! a square crop around the object (depth above the support plane: the same object window
//! the alignment's refinement images) re-imaged at the model's input size: its CLS
//! ([`EmbeddingKind::ObjectCrop`]), the mean of the crop's object patch descriptors
//! ([`EmbeddingKind::ObjectPatches`]), which leaves out the table the crop still shows
//! around the object (`supervisor bench retrieval`: 179/180 right over two seeds of the
//! 9-object tabletop set, against 158/180 for the whole frame's CLS), or, the default,
//! those patch descriptors as a set with the crop's CLS ([`EmbeddingKind::ObjectPatchSet`],
//! compared by gist and part by part: [`similarity`]), which a crop's stray or missing
//! patches disturb less than a mean (dev split, sensor noise and two distractors: right
//! 0.854 against the mean's 0.785, another object of the class 0.771 against 0.625).
//!
//! With several objects above the table the crop is one object's (a connected component,
//! [`crate::components`]): [`embed`] takes the one nearest the grasp ([`pick::grasp_px`],
//! the rule for a demo's bottleneck frame), [`embed_each`] embeds each of the
//! largest (a live frame, where a demo scores by its best component: [`best_of`]).
//!
//! Without depth or without a foreground (or when the object fills the view, where the crop
//! is the frame) the embedding falls back to the whole frame's CLS, and says so: its
//! [`EmbeddingKind`] is then `Whole`, so it is only ever compared with whole-frame embeddings.

use crate::components::CellMask;
use crate::geometry::{Plane, RgbdView};
use crate::model::{Features, normalise};
use crate::patch_sets;
use crate::pick;
use crate::pipeline::{CROP_MARGIN, Perception, PerceptionError};
use crate::preprocess::CropMap;
use crate::view::{self, AlignConfig, AlignError, PreparedView};
use nalgebra::Isometry3;
use shm_types::EmbeddingKind;

/// The retrieval embedding demos are ranked by (measured by `supervisor bench retrieval`:
/// the README's figures); perception publishes its patches' mean
/// ([`EmbeddingKind::published`]).
pub const DEFAULT_KIND: EmbeddingKind = EmbeddingKind::ObjectPatchSet;

/// Grey painted over the non-object pixels of a masked crop: the model's mean colour
/// (ImageNet's), which normalises to zero input.
const MASK_GREY: [u8; 3] = [124, 116, 104];

/// Why an embedding fell back to the whole frame's CLS.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fallback {
    /// No depth reading under any patch.
    NoDepth,
    /// Nothing stands above the support plane.
    NoForeground,
    /// The object's window is (nearly) the whole view: the crop would add nothing.
    FillsView,
}

impl std::fmt::Display for Fallback {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Fallback::NoDepth => "no depth in the frame",
            Fallback::NoForeground => "nothing above the support plane",
            Fallback::FillsView => "the object fills the view",
        })
    }
}

/// A retrieval embedding and what it is.
#[derive(Debug, Clone, PartialEq)]
pub struct Embedded {
    /// L2-normalised values.
    pub values: Vec<f32>,
    /// What they embed (`Whole` after a fallback).
    pub kind: EmbeddingKind,
    /// Why the asked-for kind was not possible.
    pub fallback: Option<Fallback>,
}

impl Embedded {
    fn whole(features: &Features, fallback: Option<Fallback>) -> Self {
        Self {
            values: features.cls.clone(),
            kind: EmbeddingKind::Whole,
            fallback,
        }
    }
}

/// The object in a view: its window and the support plane it stands on.
#[derive(Debug, Clone)]
pub struct ObjectWindow {
    /// The square crop around the object, at the model's input size.
    pub map: CropMap,
    /// The support plane found in the whole frame (None: the object fills the view).
    pub plane: Option<Plane>,
    /// The whole frame's foreground patches (the object's only).
    pub mask: Vec<bool>,
    /// The object's pixels when the frame shows several objects; None with one.
    pub object: Option<CellMask>,
}

/// The alignment's foreground settings, without the log-binned descriptors only matching
/// reads (retrieval never matches).
fn foreground_config(perception: &Perception) -> AlignConfig {
    AlignConfig {
        log_binned: false,
        ..perception.config.clone()
    }
}

/// The object's window in a view whose whole-frame `features` are computed: the alignment's
/// foreground and [`view::object_window`] with its margin. With several objects, the one
/// nearest the grasp ([`pick::demo_object`]; the image centre without the end effector's
/// pose).
pub fn find_window(
    perception: &Perception,
    features: &Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
) -> Result<Result<ObjectWindow, Fallback>, PerceptionError> {
    let centre = (rgbd.width as f64 / 2.0, rgbd.height as f64 / 2.0);
    let sight = perception.sight(rgbd);
    let object = pick::demo_object(&sight, centre).map(|c| &c.cells);
    find_window_of(perception, features, rgbd, world_from_camera, object)
}

/// [`find_window`] of the object on `object`'s cells (None: the whole foreground).
pub fn find_window_of(
    perception: &Perception,
    features: &Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
    object: Option<&CellMask>,
) -> Result<Result<ObjectWindow, Fallback>, PerceptionError> {
    let prepared = view::prepare_view(
        features.clone(),
        rgbd,
        world_from_camera,
        &foreground_config(perception),
        "retrieval",
    );
    let view = match (prepared, object) {
        (Ok(v), Some(o)) => v.keep_only(o, "retrieval"),
        (v, _) => v,
    };
    let view = match view {
        Ok(v) => v,
        Err(AlignError::NoDepth(_)) => return Ok(Err(Fallback::NoDepth)),
        Err(AlignError::NoForeground(_)) => return Ok(Err(Fallback::NoForeground)),
        Err(e) => return Err(e.into()),
    };
    Ok(window_of(&view, rgbd, features.map.size, object))
}

fn window_of(
    view: &PreparedView,
    rgbd: &RgbdView<'_>,
    size: usize,
    object: Option<&CellMask>,
) -> Result<ObjectWindow, Fallback> {
    // As the alignment's crop: never finer than one frame pixel per model pixel.
    let min_side = size as f64;
    view::object_window(view, rgbd.width, rgbd.height, CROP_MARGIN, min_side)
        .map(|map| ObjectWindow {
            map,
            plane: view.plane,
            mask: view.mask.clone(),
            object: object.cloned(),
        })
        .ok_or(Fallback::FillsView)
}

/// The `kind` embedding of a view whose whole-frame `features` are computed (one more
/// forward pass for the crop kinds). Falls back to the whole frame's CLS as the module
/// docs say; errors only for a malformed view or a failed forward pass.
pub fn embed(
    perception: &mut Perception,
    features: &Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
    kind: EmbeddingKind,
) -> Result<Embedded, PerceptionError> {
    let centre = (rgbd.width as f64 / 2.0, rgbd.height as f64 / 2.0);
    embed_near(perception, features, rgbd, world_from_camera, kind, centre)
}

/// [`embed`] with the object nearest frame pixel `aim` when the view shows several (a demo
/// frame's grasp, [`pick::grasp_px`]).
pub fn embed_near(
    perception: &mut Perception,
    features: &Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
    kind: EmbeddingKind,
    aim: (f64, f64),
) -> Result<Embedded, PerceptionError> {
    if kind == EmbeddingKind::Whole {
        return Ok(Embedded::whole(features, None));
    }
    let window = window_near(perception, features, rgbd, world_from_camera, aim)?;
    embed_window(perception, features, rgbd, world_from_camera, kind, window)
}

/// The window of the object nearest frame pixel `aim` when the view shows several
/// ([`pick::demo_object`]), else of the whole foreground ([`find_window_of`]).
pub fn window_near(
    perception: &Perception,
    features: &Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
    aim: (f64, f64),
) -> Result<Result<ObjectWindow, Fallback>, PerceptionError> {
    let sight = perception.sight(rgbd);
    let object = pick::demo_object(&sight, aim).map(|c| &c.cells);
    find_window_of(perception, features, rgbd, world_from_camera, object)
}

/// The `kind` embedding of each object in the view: one per component for the
/// [`pick::MAX_CANDIDATES`] largest when it shows several (a crop pass each), else the one
/// [`embed`] gives.
pub fn embed_each(
    perception: &mut Perception,
    features: &Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
    kind: EmbeddingKind,
) -> Result<Vec<Embedded>, PerceptionError> {
    let sight = perception.sight(rgbd);
    if kind == EmbeddingKind::Whole || sight.components.len() < 2 {
        return Ok(vec![embed(
            perception,
            features,
            rgbd,
            world_from_camera,
            kind,
        )?]);
    }
    (sight.components.iter().take(pick::MAX_CANDIDATES))
        .map(|c| {
            embed_object(
                perception,
                features,
                (rgbd, world_from_camera),
                kind,
                &c.cells,
            )
        })
        .collect()
}

/// The `kind` embedding of the object on `cells` (a crop pass).
fn embed_object(
    perception: &mut Perception,
    features: &Features,
    (rgbd, world_from_camera): (&RgbdView<'_>, Option<&Isometry3<f64>>),
    kind: EmbeddingKind,
    cells: &CellMask,
) -> Result<Embedded, PerceptionError> {
    let window = find_window_of(perception, features, rgbd, world_from_camera, Some(cells))?;
    embed_window(perception, features, rgbd, world_from_camera, kind, window)
}

/// The `kind` embedding of each object in a demo frame other than the demonstrated one (the
/// object nearest frame pixel `aim`, [`pick::demo_object`]): the clutter the demonstrator
/// did not grasp, for at most [`pick::MAX_CANDIDATES`] of the largest objects. Empty when
/// the view shows one object; an object whose crop falls back (no foreground or depth in
/// its window) is left out, since a whole-frame embedding says nothing of it.
pub fn embed_others(
    perception: &mut Perception,
    features: &Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
    kind: EmbeddingKind,
    aim: (f64, f64),
) -> Result<Vec<Embedded>, PerceptionError> {
    let sight = perception.sight(rgbd);
    let demo = pick::demo_object(&sight, aim);
    let (Some(demo), false) = (demo, kind == EmbeddingKind::Whole) else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    for c in sight.components.iter().take(pick::MAX_CANDIDATES) {
        if std::ptr::eq(c, demo) {
            continue;
        }
        let seen = (rgbd, world_from_camera);
        let embedded = embed_object(perception, features, seen, kind, &c.cells)?;
        if embedded.fallback.is_none() {
            out.push(embedded);
        }
    }
    Ok(out)
}

/// The best similarity ([`similarity`]) of a demo's embedding `demo` to any of the live
/// `objects`' of the same kind, and which object gave it; None when no live object is of
/// `kind`.
pub fn best_of(objects: &[Embedded], demo: &[f32], kind: EmbeddingKind) -> Option<(usize, f32)> {
    (0..objects.len())
        .filter(|&i| objects[i].kind == kind)
        .map(|i| (i, similarity(kind, &objects[i].values, demo)))
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

/// How alike two embeddings of `kind` are: the cosine ([`node::stats::cosine`]: 0, never
/// NaN, for mismatched lengths or zero vectors), or for patch sets the mean of the crop
/// CLS's cosine and the patches' mean best match ([`patch_sets::object_similarity`]); in
/// [-1, 1] either way.
pub fn similarity(kind: EmbeddingKind, a: &[f32], b: &[f32]) -> f32 {
    match kind {
        EmbeddingKind::ObjectPatchSet => patch_sets::object_similarity(a, b),
        _ => node::stats::cosine(a, b) as f32,
    }
}

/// The crop's CLS and its object patch descriptors where `mask` holds, packed as an
/// object's set ([`patch_sets::pack_object`]); None when the mask selects nothing.
pub fn patch_set(features: &Features, mask: &[bool]) -> Option<Vec<f32>> {
    let rows = object_rows(features, mask);
    (!rows.is_empty()).then(|| patch_sets::pack_object(&features.cls, &rows))
}

/// The patch descriptors of `features` where `mask` holds, one after another.
pub fn object_rows(features: &Features, mask: &[bool]) -> Vec<f32> {
    (0..features.patches())
        .filter(|&i| mask.get(i) == Some(&true))
        .flat_map(|i| features.descriptor(i).iter().copied())
        .collect()
}

/// The `kind` embedding of a crop whose object patches are `mask` (None: none found); None
/// when the kind needs object patches and there are none.
pub(crate) fn values_of(
    kind: EmbeddingKind,
    crop: &Features,
    mask: Option<&[bool]>,
) -> Option<Vec<f32>> {
    match kind {
        EmbeddingKind::ObjectPatches => mask.and_then(|m| mean_descriptor(crop, m)),
        EmbeddingKind::ObjectPatchSet => mask.and_then(|m| patch_set(crop, m)),
        EmbeddingKind::ObjectPatchesCls => mask
            .and_then(|m| mean_descriptor(crop, m))
            .map(|mean| fused(&mean, &crop.cls)),
        _ => Some(crop.cls.clone()),
    }
}

fn embed_window(
    perception: &mut Perception,
    features: &Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
    kind: EmbeddingKind,
    window: Result<ObjectWindow, Fallback>,
) -> Result<Embedded, PerceptionError> {
    let window = match window {
        Ok(w) => w,
        Err(why) => return Ok(Embedded::whole(features, Some(why))),
    };
    let crop = crop_features(perception, rgbd, &window)?;
    let mask = kind
        .needs_patches()
        .then(|| foreground_mask(perception, &crop, rgbd, world_from_camera, &window))
        .flatten();
    let values = values_of(kind, &crop, mask.as_deref());
    let Some(values) = values else {
        return Ok(Embedded::whole(features, Some(Fallback::NoForeground)));
    };
    Ok(Embedded {
        values,
        kind,
        fallback: None,
    })
}

/// Features of the object's window, re-imaged at the model's input size.
pub fn crop_features(
    perception: &mut Perception,
    rgbd: &RgbdView<'_>,
    window: &ObjectWindow,
) -> Result<Features, PerceptionError> {
    let (f, _) = perception
        .dino()
        .features_in(rgbd.rgb, rgbd.width, rgbd.height, window.map)?;
    Ok(f)
}

/// CLS of the object's window with every pixel that is not the object (no depth, or not
/// above the support plane by the foreground height) painted `MASK_GREY`.
pub fn masked_crop_cls(
    perception: &mut Perception,
    rgbd: &RgbdView<'_>,
    window: &ObjectWindow,
) -> Result<Vec<f32>, PerceptionError> {
    let min_height = perception.config.min_height_m;
    let rgb = masked_rgb(rgbd, window, min_height);
    let (f, _) = perception
        .dino()
        .features_in(&rgb, rgbd.width, rgbd.height, window.map)?;
    Ok(f.cls)
}

/// The frame's RGB with the window's background painted grey (outside the window is left
/// as it is: the model does not see it).
fn masked_rgb(rgbd: &RgbdView<'_>, window: &ObjectWindow, min_height: f64) -> Vec<u8> {
    let mut rgb = rgbd.rgb.to_vec();
    let side = window.map.side();
    let (x0, y0) = (window.map.x0 as usize, window.map.y0 as usize);
    for v in y0..(y0 + side).min(rgbd.height) {
        for u in x0..(x0 + side).min(rgbd.width) {
            let (x, y) = (u as f64, v as f64);
            let object = rgbd
                .point_near(x, y, 0)
                .is_some_and(|p| window.plane.is_none_or(|pl| pl.height(&p) > min_height))
                && window.object.as_ref().is_none_or(|o| o.contains(x, y));
            if !object {
                let i = (v * rgbd.width + u) * 3;
                rgb[i..i + 3].copy_from_slice(&MASK_GREY);
            }
        }
    }
    rgb
}

/// Mean of the crop's foreground patch descriptors (the crop's own depth foreground on the
/// whole frame's plane), L2-normalised; None without a foreground patch in the crop.
pub fn foreground_mean(
    perception: &Perception,
    crop: &Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
    window: &ObjectWindow,
) -> Option<Vec<f32>> {
    let mask = foreground_mask(perception, crop, rgbd, world_from_camera, window)?;
    mean_descriptor(crop, &mask)
}

/// The crop's object patches: its own depth foreground on the whole frame's plane, on the
/// object's cells when the frame shows several; None when the crop has no foreground.
pub fn foreground_mask(
    perception: &Perception,
    crop: &Features,
    rgbd: &RgbdView<'_>,
    world_from_camera: Option<&Isometry3<f64>>,
    window: &ObjectWindow,
) -> Option<Vec<bool>> {
    let view = view::prepare_view_on(
        crop.clone(),
        rgbd,
        world_from_camera,
        window.plane,
        &foreground_config(perception),
        "retrieval crop",
    )
    .ok()?;
    let view = match &window.object {
        Some(o) => view.keep_only(o, "retrieval crop").ok()?,
        None => view,
    };
    Some(view.mask)
}

/// Mean of `features`' patch descriptors where `mask` holds, L2-normalised; None when the
/// mask selects nothing.
pub fn mean_descriptor(features: &Features, mask: &[bool]) -> Option<Vec<f32>> {
    let mut mean = vec![0f32; features.dim];
    for i in (0..features.patches()).filter(|&i| mask.get(i) == Some(&true)) {
        for (m, d) in mean.iter_mut().zip(features.descriptor(i)) {
            *m += d;
        }
    }
    normalise(&mut mean);
    mean.iter().any(|v| *v != 0.0).then_some(mean)
}

/// `a + b`, L2-normalised (a fused embedding of two normalised ones).
pub fn fused(a: &[f32], b: &[f32]) -> Vec<f32> {
    let mut v: Vec<f32> = a.iter().zip(b).map(|(x, y)| x + y).collect();
    normalise(&mut v);
    v
}
