//! The mirror axis of an outline's body, pointed at its protrusions: the up of a round
//! object that encloses no handle, such as an apple (its stem and leaf stand out of the body
//! on the side its up points to).
//!
//! A round outline's moments have no axis, and DINO's matches between two drawings of the
//! class carry no turn. Its body is still close to mirror-symmetric about its own up, and the
//! stem tells up from down. The body is what a morphological opening by a disc keeps
//! ([`BODY_OPENING`]); the protrusions are what it removes.

use crate::numeric;
use crate::silhouette::Silhouette;

/// Radius of the disc the body is opened with, as a share of the outline's radius of
/// gyration: wide enough to remove a stem and a leaf, narrow enough to keep the body's own
/// dimple and lobes, which carry its symmetry.
pub const BODY_OPENING: f64 = 0.3;
/// Smallest share of the outline the protrusions must hold to point the axis: below it they
/// are the opening's discretisation along a smooth edge.
pub const PROTRUSION_MIN_SHARE: f64 = 0.005;
/// The protrusions' centroid must lie this far from the body's, in radii of gyration: closer,
/// they stand out on several sides and point nowhere.
pub const PROTRUSION_MIN_OFFSET: f64 = 0.5;
/// The axis is looked for within this many degrees of the protrusions' direction. A stem
/// grows near the axis but not on it; the body's other near-symmetries lie further off (an
/// apple's next one is about 60° away).
pub const MIRROR_SEARCH_DEG: f64 = 30.0;

/// An outline's mirror axis (cell coordinates: column, row).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MirrorAxis {
    /// The body's centroid, the axis's point.
    pub centre: (f64, f64),
    /// Unit direction along the axis, towards the protrusions.
    pub direction: (f64, f64),
    /// The body's asymmetry about the axis: 1 - IoU of the body and its mirror image.
    pub asymmetry: f64,
    /// The largest asymmetry within the search, less the axis's: how clearly the body
    /// singles the axis out (a disc: 0).
    pub contrast: f64,
}

/// The mirror axis of `silhouette`'s body, pointed at its protrusions; None without
/// protrusions that point one way, or when the best axis lies at the search's edge (no
/// minimum within it).
pub fn mirror_axis(silhouette: &Silhouette) -> Option<MirrorAxis> {
    let object = &silhouette.object;
    let (_, gyration) = spread(silhouette.width, object)?;
    let body = opened(silhouette, BODY_OPENING * gyration);
    let (centre, _) = spread(silhouette.width, &body)?;
    let protrusions: Vec<bool> = object.iter().zip(&body).map(|(&o, &b)| o && !b).collect();
    let share = protrusions.iter().filter(|&&p| p).count() as f64
        / object.iter().filter(|&&o| o).count() as f64;
    let (towards, _) = spread(silhouette.width, &protrusions)?;
    let offset = (towards.0 - centre.0, towards.1 - centre.1);
    if share < PROTRUSION_MIN_SHARE || offset.0.hypot(offset.1) < PROTRUSION_MIN_OFFSET * gyration {
        return None;
    }
    let cells = Cells::of(silhouette.width, &body);
    let pointing = offset.1.atan2(offset.0).to_degrees();
    let steps = (2.0 * MIRROR_SEARCH_DEG) as usize;
    let mut search = Search {
        at: vec![None; steps + 1],
        asymmetry: |i: usize| {
            let deg = pointing - MIRROR_SEARCH_DEG + i as f64;
            cells.asymmetry(centre, deg.to_radians())
        },
    };
    let best = search.minimum()?;
    let low = search.value(best);
    // The peak of the negated asymmetry is its minimum.
    let (before, after) = (search.value(best - 1), search.value(best + 1));
    let shift = numeric::parabola_peak(Some(-before as f32), -low as f32, Some(-after as f32));
    let angle = (pointing - MIRROR_SEARCH_DEG + best as f64 + shift).to_radians();
    let high = search.at.iter().flatten().copied().fold(low, f64::max);
    Some(MirrorAxis {
        centre,
        direction: (angle.cos(), angle.sin()),
        asymmetry: low,
        contrast: high - low,
    })
}

/// Degrees between the coarse search's angles; the fine search takes every degree around
/// the coarse minimum, walking downhill from it. The asymmetry is smooth in the angle (an
/// apple's rises by 0.10-0.13 from its axis to the search's edge, 30° off), so the coarse
/// grid lands in the minimum's valley.
const COARSE_STEP: usize = 3;

/// A search of the asymmetry over whole degrees of the window, each angle evaluated once.
struct Search<F> {
    at: Vec<Option<f64>>,
    asymmetry: F,
}

impl<F: FnMut(usize) -> f64> Search<F> {
    fn value(&mut self, i: usize) -> f64 {
        if let Some(v) = self.at[i] {
            return v;
        }
        let v = (self.asymmetry)(i);
        self.at[i] = Some(v);
        v
    }

    /// The degree of least asymmetry, coarse then fine: None when it is the window's edge
    /// (no minimum within it).
    fn minimum(&mut self) -> Option<usize> {
        let last = self.at.len() - 1;
        let coarse = (0..=last)
            .step_by(COARSE_STEP)
            .min_by(|&a, &b| self.value(a).total_cmp(&self.value(b)))?;
        let mut best = coarse;
        loop {
            if best == 0 || best == last {
                return None;
            }
            let next = [best - 1, best + 1]
                .into_iter()
                .find(|&i| self.value(i) < self.value(best));
            match next {
                Some(i) => best = i,
                None => return Some(best),
            }
        }
    }
}

/// Centroid and radius of gyration of the set cells; None when none is set.
fn spread(width: usize, set: &[bool]) -> Option<((f64, f64), f64)> {
    let cells = || {
        set.iter()
            .enumerate()
            .filter(|(_, s)| **s)
            .map(|(i, _)| ((i % width) as f64, (i / width) as f64))
    };
    let n = cells().count();
    if n == 0 {
        return None;
    }
    let (sx, sy) = cells().fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
    let c = (sx / n as f64, sy / n as f64);
    let inertia: f64 = cells()
        .map(|(x, y)| (x - c.0).powi(2) + (y - c.1).powi(2))
        .sum();
    Some((c, (inertia / n as f64).sqrt()))
}

/// The silhouette's object opened by a disc of `radius` cells (eroded, then dilated back):
/// what of it a disc that size can sweep. Outside the region counts as not the object.
fn opened(silhouette: &Silhouette, radius: f64) -> Vec<bool> {
    let (w, h) = (silhouette.width, silhouette.height);
    // One cell of background around the region, so that erosion also eats in from its edge.
    let (pw, ph) = (w + 2, h + 2);
    let mut background = vec![true; pw * ph];
    for y in 0..h {
        for x in 0..w {
            background[(y + 1) * pw + x + 1] = !silhouette.object[y * w + x];
        }
    }
    let r2 = radius * radius;
    let core: Vec<bool> = numeric::squared_distances(&background, pw, ph)
        .into_iter()
        .map(|d| d > r2)
        .collect();
    let near_core = numeric::squared_distances(&core, pw, ph);
    (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            silhouette.object[i] && near_core[(y + 1) * pw + x + 1] <= r2
        })
        .collect()
}

/// A set of cells, as a grid and a list, for sampling its mirror images.
struct Cells<'a> {
    width: usize,
    height: usize,
    set: &'a [bool],
    list: Vec<(f64, f64)>,
}

impl<'a> Cells<'a> {
    /// The set, its list the cells of one colour of a checkerboard: the mirror images are
    /// sampled bilinearly on the whole grid, so half the cells trace the same boundary at
    /// half the cost (a sparser grid of every other row and column aliases: 1.5° off).
    fn of(width: usize, set: &'a [bool]) -> Self {
        let list = set
            .iter()
            .enumerate()
            .filter(|&(i, s)| *s && (i % width + i / width).is_multiple_of(2))
            .map(|(i, _)| ((i % width) as f64, (i / width) as f64))
            .collect();
        Cells {
            width,
            height: set.len() / width,
            set,
            list,
        }
    }

    /// 1 - IoU of the set and its mirror image about the line through `centre` at `angle`
    /// (radians, cell axes); the mirror image sampled bilinearly.
    fn asymmetry(&self, centre: (f64, f64), angle: f64) -> f64 {
        let (c, s) = (angle.cos(), angle.sin());
        let shared: f64 = self
            .list
            .iter()
            .map(|&(x, y)| {
                let (dx, dy) = (x - centre.0, y - centre.1);
                let along = dx * c + dy * s;
                self.sample(
                    centre.0 + 2.0 * along * c - dx,
                    centre.1 + 2.0 * along * s - dy,
                )
            })
            .sum();
        let n = self.list.len() as f64;
        1.0 - shared / (2.0 * n - shared)
    }

    /// The set's indicator at `(x, y)`, bilinear (0 outside the grid).
    fn sample(&self, x: f64, y: f64) -> f64 {
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let (cx, cy) = (x0 as isize, y0 as isize);
        let (w, h) = (self.width as isize, self.height as isize);
        let at = |dx: isize, dy: isize| {
            let (x, y) = (cx + dx, cy + dy);
            let inside = x >= 0 && y >= 0 && x < w && y < h;
            f64::from(u8::from(inside && self.set[(y * w + x) as usize]))
        };
        let top = at(0, 0) + (at(1, 0) - at(0, 0)) * fx;
        let bottom = at(0, 1) + (at(1, 1) - at(0, 1)) * fx;
        top + (bottom - top) * fy
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An apple-like outline in a `size` grid, its up at `up_deg` (cell axes, rows down):
    /// a body wider at the shoulders with a dimple on top, and a stem out of the dimple,
    /// leaning `stem_lean_deg` off the axis (None: no stem).
    fn apple(size: usize, up_deg: f64, stem_lean_deg: Option<f64>) -> Silhouette {
        let c = size as f64 / 2.0;
        let r = size as f64 * 0.3;
        let (ux, uy) = (up_deg.to_radians().cos(), up_deg.to_radians().sin());
        let lean = (up_deg + stem_lean_deg.unwrap_or(0.0)).to_radians();
        let mut object = vec![false; size * size];
        for y in 0..size {
            for x in 0..size {
                let (dx, dy) = (x as f64 - c, y as f64 - c);
                // Body frame: a along up, b across it.
                let a = dx * ux + dy * uy;
                let b = -dx * uy + dy * ux;
                let widened = r * (1.0 + 0.12 * a / r);
                let dimple = a > 0.8 * r && b.abs() < 0.25 * r;
                let body = (a / r).powi(2) + (b / widened).powi(2) <= 1.0 && !dimple;
                // Stem: a thin bar from the dimple out to 1.4 r.
                let (sx, sy) = (dx - 0.8 * r * ux, dy - 0.8 * r * uy);
                let along = sx * lean.cos() + sy * lean.sin();
                let across = -sx * lean.sin() + sy * lean.cos();
                let stem = stem_lean_deg.is_some()
                    && (0.0..0.6 * r).contains(&along)
                    && across.abs() < 0.05 * r + 0.6;
                object[y * size + x] = body || stem;
            }
        }
        Silhouette {
            width: size,
            height: size,
            object,
        }
    }

    fn axis_deg(m: &MirrorAxis) -> f64 {
        m.direction.1.atan2(m.direction.0).to_degrees()
    }

    fn off(a: f64, b: f64) -> f64 {
        ((a - b + 180.0).rem_euclid(360.0) - 180.0).abs()
    }

    #[test]
    fn the_axis_is_the_bodys_up_whatever_the_stems_lean() {
        for (up, lean) in [(-90.0, 0.0), (-90.0, 20.0), (10.0, -20.0), (135.0, 15.0)] {
            let m = mirror_axis(&apple(120, up, Some(lean))).expect("an axis");
            assert!(
                off(axis_deg(&m), up) < 1.0,
                "up {up}, stem {lean}: {:.2}",
                axis_deg(&m)
            );
            assert!(m.contrast > 0.05, "{m:?}");
        }
    }

    /// Without a stem, the shoulders around the dimple stand out of the opened body and
    /// still point up.
    #[test]
    fn a_stemless_body_points_up_by_its_shoulders() {
        let m = mirror_axis(&apple(120, 40.0, None)).expect("an axis");
        assert!(off(axis_deg(&m), 40.0) < 1.0, "{:.2}", axis_deg(&m));
    }

    /// A disc has nothing standing out; a square's four corners stand out on all sides and
    /// point nowhere.
    #[test]
    fn a_disc_and_a_square_have_no_axis() {
        let size = 100;
        let grid = |inside: &dyn Fn(f64, f64) -> bool| Silhouette {
            width: size,
            height: size,
            object: (0..size * size)
                .map(|i| inside((i % size) as f64 - 50.0, (i / size) as f64 - 50.0))
                .collect(),
        };
        assert_eq!(mirror_axis(&grid(&|x, y| x.hypot(y) < 30.0)), None);
        assert_eq!(
            mirror_axis(&grid(&|x, y| x.abs() < 30.0 && y.abs() < 30.0)),
            None
        );
    }
}
