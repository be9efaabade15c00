//! How a trial starts, from depth and wrist images only (no ground truth): an overview image
//! high above the area centre, the objects in it (blobs of points standing above the table),
//! and a move to the demo's start height over one of them.
//!
//! With distractors the overview shows several blobs and depth cannot tell which is the
//! task's object. The arm then looks at each from the start height and keeps the blob whose
//! wrist view is most like a training demo's bottleneck (the retrieval embedding's cosine):
//! what an operator expects of "go to the thing you were shown", and with one blob it is the
//! old start exactly.

use super::TabletopError;
use super::rig::Rig;
use super::setup::tool_down;
use dinobot::task::LOOK_WIDER_RISE_M;
use nalgebra::{Isometry3, Point3, Translation3};
use shm_types::{JobState, RgbdImage};
use sim::teacher::{self, TeacherParams};

/// Points must stand this far above the table plane to count as an object, metres: half
/// the lowest bench object's height, well above the D435-like depth noise at the overview
/// (about 2 mm at 0.7 m).
pub(crate) const LOCATE_MIN_HEIGHT_M: f64 = 0.005;
/// Fewer object points than this in a blob: not an object (noise, or a sliver at the edge).
pub(crate) const LOCATE_MIN_POINTS: usize = 50;
/// The overview camera height above the table (m): a 40 cm area plus a 12 cm object fits in
/// the 43° vertical field of view of the default camera from here, as high as the scene's
/// arm workspace allows. A 10 cm tall object at the area's ±y edge shows only in part (its
/// top is nearer the camera): its blob's centre then lies inwards, still in the wrist view
/// from the start height.
pub(crate) const OVERVIEW_CAMERA_HEIGHT_M: f64 = 0.68;
/// Share of a blob's points below its top as the overview reads it: the top face, not the
/// odd high depth reading.
const TOP_QUANTILE: f64 = 0.9;
/// Side of the table cells blobs are grown over, metres: finer than the 1 cm gap the
/// benches leave between objects, coarser than the overview's pixel (about 1 mm).
const CELL_M: f64 = 0.005;
/// A cell is an object's when at least this share of its depth points stand above the
/// table: scattered noise above the threshold never links cells into a blob.
const CELL_MIN_SHARE: f64 = 0.5;
/// Most blobs the start looks at, largest first.
pub(crate) const MAX_BLOBS: usize = 4;

/// One object as the overview's depth shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// World x, y of its points' centroid, metres.
    pub centre: (f64, f64),
    /// Points above the table.
    pub points: usize,
    /// Height of its top above the table, metres ([`TOP_QUANTILE`] of its points).
    pub top: f64,
}

/// The camera pose high above the area centre, tool pointing down, from which the whole
/// area is in view.
pub fn overview_pose(world: &Rig) -> Isometry3<f64> {
    let rot = tool_down(0.0);
    let cam_offset = rot * world.sim.ee_from_camera().translation.vector;
    Isometry3::from_parts(
        Translation3::new(
            -cam_offset.x,
            -cam_offset.y,
            OVERVIEW_CAMERA_HEIGHT_M - cam_offset.z,
        ),
        rot,
    )
}

/// The start poses over the overview's blobs, largest first (at most [`MAX_BLOBS`]): the
/// demo's start height over the blob's top (as the teacher's bottleneck is over an object's:
/// [`teacher::bottleneck_z`]) with the demo's tool yaw. Empty when nothing is located.
pub fn start_poses(
    world: &mut Rig,
    params: &TeacherParams,
) -> Result<Vec<Isometry3<f64>>, TabletopError> {
    world.reset_arm(&overview_pose(world))?;
    let image = world.capture()?;
    Ok(locate_all(&image)
        .into_iter()
        .take(MAX_BLOBS)
        .map(|b| {
            Isometry3::from_parts(
                Translation3::new(b.centre.0, b.centre.1, teacher::bottleneck_z(b.top, params)),
                tool_down(0.0),
            )
        })
        .collect())
}

/// The single-object start: over the overview's largest blob. None when nothing is
/// located or the arm does not get there.
pub fn coarse_start(
    world: &mut Rig,
    params: &TeacherParams,
) -> Result<Option<Isometry3<f64>>, TabletopError> {
    let Some(&start) = start_poses(world, params)?.first() else {
        return Ok(None);
    };
    Ok((world.go_to(start, None) == JobState::Done).then_some(start))
}

/// The trial start with distractors: over the overview's blob whose wrist view from the
/// start height `likeness` scores highest (None: the view has no score; then from higher up,
/// [`survey`]), or the only blob when there is one (the old start exactly). The start pose reached; None when nothing is
/// located, no view has a score or the arm does not get there.
pub fn start_most_like(
    world: &mut Rig,
    params: &TeacherParams,
    likeness: impl FnMut(&RgbdImage) -> Option<f32>,
) -> Result<Option<Isometry3<f64>>, TabletopError> {
    let views = survey(world, params, likeness)?;
    let best = views.iter().max_by(|a, b| a.1.total_cmp(&b.1));
    Ok(best
        .map(|&(pose, _)| pose)
        .filter(|&pose| world.go_to(pose, None) == JobState::Done))
}

/// What `look` reads in the wrist view from the start height over each of the overview's
/// blobs (largest first), with the pose it was read from ([`look_from`]; blobs the arm
/// reaches no view of, or whose views `look` has nothing for, are left out). With one blob
/// it is not looked at: its start is the only one, and reads as `T::default()`.
pub fn survey<T: Default>(
    world: &mut Rig,
    params: &TeacherParams,
    mut look: impl FnMut(&RgbdImage) -> Option<T>,
) -> Result<Vec<(Isometry3<f64>, T)>, TabletopError> {
    let starts = start_poses(world, params)?;
    if starts.len() < 2 {
        return Ok(starts
            .first()
            .map(|&p| (p, T::default()))
            .into_iter()
            .collect());
    }
    let mut out = Vec::with_capacity(starts.len());
    for &pose in &starts {
        out.extend(look_from(world, pose, &mut look)?);
    }
    Ok(out)
}

/// What `look` reads from `pose`, or, when it reads nothing there (the object filling the
/// view has no crop to embed), from [`LOOK_WIDER_RISE_M`] higher, as `supervisor task`
/// looks wider: a view that fell back to the whole frame scores another embedding than the
/// rest, and no likeness compares the two. With the pose read from; None when neither view
/// reads or the arm reaches neither.
fn look_from<T>(
    world: &mut Rig,
    pose: Isometry3<f64>,
    look: &mut impl FnMut(&RgbdImage) -> Option<T>,
) -> Result<Option<(Isometry3<f64>, T)>, TabletopError> {
    let mut wider = pose;
    wider.translation.vector.z += LOOK_WIDER_RISE_M;
    for at in [pose, wider] {
        if world.go_to(at, None) != JobState::Done {
            continue;
        }
        if let Some(seen) = look(&world.capture()?) {
            return Ok(Some((at, seen)));
        }
    }
    Ok(None)
}

/// Rig (x, y) of the largest blob's centroid; None when nothing is located.
pub fn locate(image: &RgbdImage) -> Option<(f64, f64)> {
    locate_all(image).first().map(|b| b.centre)
}

/// The blobs of points standing above the table plane (z = 0) by more than
/// [`LOCATE_MIN_HEIGHT_M`], grown over table cells (8-connected), largest first.
pub fn locate_all(image: &RgbdImage) -> Vec<Blob> {
    let Some(points) = world_points(image) else {
        return Vec::new();
    };
    let Some(grid) = CellGrid::of(&points) else {
        return Vec::new();
    };
    let labels = grid.label();
    let mut blobs: Vec<(f64, f64, Vec<f64>)> = Vec::new();
    for p in points.iter().filter(|p| p.z > LOCATE_MIN_HEIGHT_M) {
        let Some(label) = grid.cell(p).and_then(|c| labels[c]) else {
            continue;
        };
        if blobs.len() <= label {
            blobs.resize(label + 1, (0.0, 0.0, Vec::new()));
        }
        let b = &mut blobs[label];
        (b.0, b.1) = (b.0 + p.x, b.1 + p.y);
        b.2.push(p.z);
    }
    let mut out: Vec<Blob> = blobs
        .into_iter()
        .filter(|b| b.2.len() >= LOCATE_MIN_POINTS)
        .map(|(x, y, mut z)| {
            let n = z.len();
            z.sort_by(f64::total_cmp);
            Blob {
                centre: (x / n as f64, y / n as f64),
                points: n,
                top: z[((n - 1) as f64 * TOP_QUANTILE) as usize],
            }
        })
        .collect();
    out.sort_by_key(|b| std::cmp::Reverse(b.points));
    out
}

/// Every valid depth pixel of `image` in rig coordinates; None without a camera pose.
fn world_points(image: &RgbdImage) -> Option<Vec<Point3<f64>>> {
    let wfc = image.world_from_camera?;
    let k = image.intrinsics;
    let (w, h) = (image.width as usize, image.height as usize);
    let mut out = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let d = f64::from(image.depth[v * w + u]) * image.depth_scale;
            if d > 0.0 && d.is_finite() {
                let ray = Point3::new(
                    (u as f64 - k.cx) / k.fx * d,
                    (v as f64 - k.cy) / k.fy * d,
                    d,
                );
                out.push(wfc * ray);
            }
        }
    }
    Some(out)
}

/// Table cells over the points' extent, each marked when it is mostly above the table.
struct CellGrid {
    origin: (f64, f64),
    size: (usize, usize),
    object: Vec<bool>,
}

impl CellGrid {
    fn of(points: &[Point3<f64>]) -> Option<Self> {
        let above: Vec<&Point3<f64>> = points
            .iter()
            .filter(|p| p.z > LOCATE_MIN_HEIGHT_M)
            .collect();
        let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
        for p in &above {
            lo = (lo.0.min(p.x), lo.1.min(p.y));
            hi = (hi.0.max(p.x), hi.1.max(p.y));
        }
        if above.is_empty() {
            return None;
        }
        let size = (
            ((hi.0 - lo.0) / CELL_M) as usize + 1,
            ((hi.1 - lo.1) / CELL_M) as usize + 1,
        );
        let mut grid = Self {
            origin: lo,
            size,
            object: vec![false; size.0 * size.1],
        };
        let (mut high, mut all) = (vec![0u32; grid.object.len()], vec![0u32; grid.object.len()]);
        for p in points {
            if let Some(c) = grid.cell(p) {
                all[c] += 1;
                high[c] += u32::from(p.z > LOCATE_MIN_HEIGHT_M);
            }
        }
        for (c, o) in grid.object.iter_mut().enumerate() {
            *o = high[c] > 0 && f64::from(high[c]) >= CELL_MIN_SHARE * f64::from(all[c]);
        }
        Some(grid)
    }

    fn cell(&self, p: &Point3<f64>) -> Option<usize> {
        let (cx, cy) = (
            (p.x - self.origin.0) / CELL_M,
            (p.y - self.origin.1) / CELL_M,
        );
        if cx < 0.0 || cy < 0.0 {
            return None;
        }
        let (cx, cy) = (cx as usize, cy as usize);
        (cx < self.size.0 && cy < self.size.1).then(|| cy * self.size.0 + cx)
    }

    /// Component label of each object cell (8-connected, imageproc's labelling).
    fn label(&self) -> Vec<Option<usize>> {
        use imageproc::region_labelling::{Connectivity, connected_components};
        let (w, h) = (self.size.0 as u32, self.size.1 as u32);
        let cells = image::GrayImage::from_fn(w, h, |x, y| {
            image::Luma([u8::from(self.object[(y * w + x) as usize]) * 255])
        });
        let labels = connected_components(&cells, Connectivity::Eight, image::Luma([0u8]));
        labels
            .pixels()
            .map(|l| (l[0] > 0).then(|| l[0] as usize - 1))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim::Scene;
    use std::path::Path;

    fn overview(scene: &Scene) -> RgbdImage {
        let cam = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, OVERVIEW_CAMERA_HEIGHT_M),
            tool_down(0.0),
        );
        crate::scenario::render(scene, &cam).unwrap()
    }

    fn scene() -> Scene {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/tabletop.toml");
        Scene::load(&path).unwrap()
    }

    fn near(got: (f64, f64), want: [f64; 2]) -> bool {
        (got.0 - want[0]).hypot(got.1 - want[1]) < 0.01
    }

    #[test]
    fn locate_finds_the_object_from_depth_alone() {
        let mut scene = scene();
        scene.objects.truncate(1);
        scene.set_object_pose(0, 0.15, -0.12, 0.3).unwrap();
        let (x, y) = locate(&overview(&scene)).unwrap();
        let c = scene.objects[0].footprint_centroid().unwrap();
        assert!(near((x, y), c), "({x}, {y}) vs {c:?}");
        // Nothing above the table: nothing located.
        scene.set_object_pose(0, 5.0, 5.0, 0.0).unwrap();
        assert_eq!(locate(&overview(&scene)), None);
    }

    #[test]
    fn objects_apart_are_separate_blobs() {
        let mut scene = scene();
        assert!(scene.objects.len() >= 2, "the test scene has two objects");
        scene.objects.truncate(2);
        scene.set_object_pose(0, -0.12, 0.05, 0.3).unwrap();
        scene.set_object_pose(1, 0.12, -0.05, -0.8).unwrap();
        let blobs = locate_all(&overview(&scene));
        assert_eq!(blobs.len(), 2, "{blobs:?}");
        for o in &scene.objects {
            let c = o.footprint_centroid().unwrap();
            let b = blobs.iter().find(|b| near(b.centre, c));
            let b = b.unwrap_or_else(|| panic!("{c:?} not in {blobs:?}"));
            assert!(
                (b.top - o.height).abs() < 0.005,
                "top {} vs {}",
                b.top,
                o.height
            );
        }
    }
}
