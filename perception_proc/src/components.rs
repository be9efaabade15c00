//! The separate objects among what depth shows above the table: connected components of the
//! above-table samples on the sampled grid ([`label`]), each kept as a cell mask
//! ([`CellMask`]) that says which frame pixels belong to it. With a second object on the
//! table the foreground is no longer one object; perception picks one component
//! ([`crate::pick`]) and every stage reads that one's patches and outline only.
//!
//! Labelling runs on the table, not on the image ([`label_on_table`]): each sample's point is
//! dropped onto the support plane, and the footprints are labelled on cells of a few
//! millimetres ([`TABLE_CELL_M`]), grown by [`TABLE_GAP_CELLS`], so a hole in depth (a missing-depth
//! blob, a thin part seen edge-on) a few millimetres wide does not split an object. On the
//! image, two objects a centimetre apart join: a tall one's top face, nearer the camera,
//! spreads over its neighbour in perspective, and a pixel gap is more table the higher the
//! camera (the bench's demos with a distractor beside the object, `bench retrieval`: the
//! figures are in the README). Each component's mask is its samples' cells grown by
//! [`GAP_CELLS`] on the image, so its border pixels belong to it too, but never another
//! component's. `imageproc`'s labelling does the union-find.

use image::{GrayImage, Luma};
use imageproc::distance_transform::Norm;
use imageproc::region_labelling::{Connectivity, connected_components};
use nalgebra::{Point3, Unit, Vector3};

/// Image grid cells a component's mask is grown by (with the 4-pixel foreground grid: 8
/// pixels), so the pixels at its border belong to it; with [`label`], also the gap
/// tolerance of an image-grid labelling.
pub const GAP_CELLS: u8 = 2;
/// Least side of the table cells footprints are labelled on, metres: finer than the
/// centimetre between objects on a cluttered table. Where the samples lie further apart on
/// the table (a camera higher up: 4 pixels are 3.5 mm at 40 cm, 6 mm at 70 cm) the cells
/// are [`CELL_PER_SPACING`] of their spacing, so that neighbouring samples of one object stay
/// within a cell of each other.
pub const TABLE_CELL_M: f64 = 0.003;
/// Table cell side per spacing of neighbouring samples on the table.
const CELL_PER_SPACING: f64 = 0.6;
/// Table cells each footprint is grown by before labelling: footprints up to two cells
/// apart (6-9 mm at the least cell) are one object, a centimetre apart two.
pub const TABLE_GAP_CELLS: u8 = 1;

/// Which cells of a sampled frame grid belong to one object (its cells grown by
/// [`GAP_CELLS`]): cell `(c, r)` is centred on frame pixel `(offset + c step, offset + r step)`.
#[derive(Debug, Clone, PartialEq)]
pub struct CellMask {
    /// Frame pixels between cells.
    pub step: usize,
    /// Frame pixel of the first cell's centre, along both axes.
    pub offset: usize,
    /// Cells per row.
    pub cols: usize,
    /// Rows.
    pub rows: usize,
    /// Whether each cell (row-major) is the object's.
    pub cells: Vec<bool>,
}

impl CellMask {
    /// Whether frame pixel `(u, v)` lies in one of the mask's cells.
    pub fn contains(&self, u: f64, v: f64) -> bool {
        self.near(u, v, 0.0)
    }

    /// Whether a cell of the mask lies within `r` frame pixels (along each axis) of `(u, v)`.
    pub fn near(&self, u: f64, v: f64, r: f64) -> bool {
        let cell = |p: f64, n: usize| {
            let c = ((p - self.offset as f64) / self.step as f64).round();
            (c.max(0.0) as usize).min(n.saturating_sub(1))
        };
        let span = |p: f64, n: usize| (cell(p - r, n), cell(p + r, n));
        if !(u.is_finite() && v.is_finite()) || self.cols == 0 || self.rows == 0 {
            return false;
        }
        let (c0, c1) = span(u, self.cols);
        let (r0, r1) = span(v, self.rows);
        let inside = |p: f64, n: usize| {
            let lo = self.offset as f64 - self.step as f64 / 2.0 - r;
            p >= lo && p < lo + (n * self.step) as f64 + 2.0 * r
        };
        inside(u, self.cols)
            && inside(v, self.rows)
            && (r0..=r1).any(|row| (c0..=c1).any(|c| self.cells[row * self.cols + c]))
    }

    /// Cells of the mask.
    pub fn count(&self) -> usize {
        self.cells.iter().filter(|&&c| c).count()
    }
}

/// The components of the `cols x rows` grid `above` (row-major): for each, the indices of
/// its own cells and its mask (those cells grown by `gap`), largest first (by own cells).
/// Cells closer than twice `gap` (8-connected after growing) are one component.
pub fn label(above: &[bool], cols: usize, rows: usize, gap: u8) -> Vec<(Vec<usize>, Vec<bool>)> {
    assert_eq!(above.len(), cols * rows, "grid of {cols} x {rows}");
    if cols == 0 || rows == 0 {
        return Vec::new();
    }
    let grid = GrayImage::from_fn(cols as u32, rows as u32, |x, y| {
        Luma([255 * u8::from(above[y as usize * cols + x as usize])])
    });
    let grown = imageproc::morphology::dilate(&grid, Norm::LInf, gap);
    let labels = connected_components(&grown, Connectivity::Eight, Luma([0u8]));
    let n = labels.pixels().map(|p| p[0]).max().unwrap_or(0) as usize;
    let mut out: Vec<(Vec<usize>, Vec<bool>)> = vec![(Vec::new(), vec![false; cols * rows]); n];
    for (x, y, p) in labels.enumerate_pixels() {
        let Some(id) = (p[0] as usize).checked_sub(1) else {
            continue;
        };
        let i = y as usize * cols + x as usize;
        out[id].1[i] = true;
        if above[i] {
            out[id].0.push(i);
        }
    }
    out.retain(|(own, _)| !own.is_empty());
    // Stable: equal sizes keep the labelling's raster order (reproducible choices).
    out.sort_by_key(|(own, _)| std::cmp::Reverse(own.len()));
    out
}

/// The components of the `cols x rows` sample grid whose above-table samples are `points`
/// (row-major, camera frame; None: not above the table), labelled by their footprints on the
/// support plane of unit `normal` (cells of at least [`TABLE_CELL_M`] grown by
/// [`TABLE_GAP_CELLS`]):
/// for each, its samples' indices and its image-grid mask (those cells grown by
/// [`GAP_CELLS`], less every other component's samples), largest first.
pub fn label_on_table(
    points: &[Option<Point3<f64>>],
    normal: &Unit<Vector3<f64>>,
    cols: usize,
    rows: usize,
) -> Vec<(Vec<usize>, Vec<bool>)> {
    assert_eq!(points.len(), cols * rows, "grid of {cols} x {rows}");
    let on_table = footprint_coordinates(points, normal);
    let cell = (CELL_PER_SPACING * sample_spacing(&on_table, cols)).max(TABLE_CELL_M);
    let Some(table) = TableGrid::over(&on_table, cell) else {
        return Vec::new();
    };
    let occupied: Vec<bool> = {
        let mut cells = vec![false; table.cols * table.rows];
        for c in on_table.iter().flatten() {
            cells[table.cell(*c)] = true;
        }
        cells
    };
    let labelled = label(&occupied, table.cols, table.rows, TABLE_GAP_CELLS);
    let mut id_of_cell = vec![usize::MAX; occupied.len()];
    for (id, (own, _)) in labelled.iter().enumerate() {
        for &c in own {
            id_of_cell[c] = id;
        }
    }
    let owner: Vec<Option<usize>> = (on_table.iter())
        .map(|c| c.map(|c| id_of_cell[table.cell(c)]))
        .collect();
    let mut own: Vec<Vec<usize>> = vec![Vec::new(); labelled.len()];
    for (i, id) in owner.iter().enumerate() {
        if let Some(id) = id {
            own[*id].push(i);
        }
    }
    let mut out: Vec<(Vec<usize>, Vec<bool>)> = (own.into_iter().enumerate())
        .map(|(id, samples)| {
            let mask = grown_mask(&samples, cols, rows)
                .into_iter()
                .zip(&owner)
                .map(|(m, o)| m && o.is_none_or(|o| o == id))
                .collect();
            (samples, mask)
        })
        .collect();
    out.sort_by_key(|(own, _)| std::cmp::Reverse(own.len()));
    out
}

/// Each point dropped onto the plane of unit `normal`, in metres along two fixed axes of it.
fn footprint_coordinates(
    points: &[Option<Point3<f64>>],
    normal: &Unit<Vector3<f64>>,
) -> Vec<Option<(f64, f64)>> {
    let helper = if normal.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let a = normal.cross(&helper).normalize();
    let b = normal.cross(&a);
    (points.iter())
        .map(|p| p.map(|p| (a.dot(&p.coords), b.dot(&p.coords))))
        .collect()
}

/// The median distance on the table between samples side by side in a row of the
/// `cols`-wide grid, both above the table; 0 with no such pair.
fn sample_spacing(on_table: &[Option<(f64, f64)>], cols: usize) -> f64 {
    let mut gaps: Vec<f64> = (0..on_table.len().saturating_sub(1))
        .filter(|i| (i + 1) % cols != 0)
        .filter_map(|i| Some((on_table[i]?, on_table[i + 1]?)))
        .map(|(a, b)| (a.0 - b.0).hypot(a.1 - b.1))
        .collect();
    if gaps.is_empty() {
        return 0.0;
    }
    let mid = gaps.len() / 2;
    *gaps.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// Square cells `side` metres wide over the extent of some footprint coordinates.
struct TableGrid {
    origin: (f64, f64),
    side: f64,
    cols: usize,
    rows: usize,
}

impl TableGrid {
    /// Most cells along a side: a footprint several metres wide is depth gone wrong, and
    /// the grid stays small.
    const MAX_CELLS: usize = 2048;

    fn over(coords: &[Option<(f64, f64)>], side: f64) -> Option<Self> {
        let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
        for &(x, y) in coords.iter().flatten() {
            lo = (lo.0.min(x), lo.1.min(y));
            hi = (hi.0.max(x), hi.1.max(y));
        }
        if !(lo.0 <= hi.0 && lo.0.is_finite() && hi.0.is_finite()) {
            return None;
        }
        let side = side.max((hi.0 - lo.0).max(hi.1 - lo.1) / (Self::MAX_CELLS - 1) as f64);
        let span = |lo: f64, hi: f64| ((hi - lo) / side) as usize + 1;
        Some(Self {
            origin: lo,
            side,
            cols: span(lo.0, hi.0),
            rows: span(lo.1, hi.1),
        })
    }

    fn cell(&self, (x, y): (f64, f64)) -> usize {
        let at = |v: f64, o: f64, n: usize| (((v - o) / self.side) as usize).min(n - 1);
        at(y, self.origin.1, self.rows) * self.cols + at(x, self.origin.0, self.cols)
    }
}

/// The image-grid cells `samples` grown by [`GAP_CELLS`].
fn grown_mask(samples: &[usize], cols: usize, rows: usize) -> Vec<bool> {
    let mut grid = GrayImage::new(cols as u32, rows as u32);
    for &i in samples {
        grid.put_pixel((i % cols) as u32, (i / cols) as u32, Luma([255]));
    }
    let grown = imageproc::morphology::dilate(&grid, Norm::LInf, GAP_CELLS);
    grown.pixels().map(|p| p[0] > 0).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grid from rows of `#` (above) and `.`.
    fn grid(rows: &[&str]) -> (Vec<bool>, usize, usize) {
        let cols = rows[0].len();
        let cells = rows
            .iter()
            .flat_map(|r| r.chars().map(|c| c == '#'))
            .collect();
        (cells, cols, rows.len())
    }

    #[test]
    fn separate_blobs_are_separate_components_largest_first() {
        let (g, c, r) = grid(&[
            "##.......#",
            "##.......#",
            "##.......#",
            "..........",
            "..........",
        ]);
        let comps = label(&g, c, r, 1);
        let sizes: Vec<usize> = comps.iter().map(|(own, _)| own.len()).collect();
        assert_eq!(sizes, [6, 3]);
        // The mask is the component grown by one cell, the other's cells not in it.
        let (own, mask) = &comps[0];
        assert!(own.iter().all(|&i| mask[i]));
        assert!(mask[3 * c] && mask[2] && !mask[9] && !mask[3]);
    }

    #[test]
    fn a_gap_narrower_than_twice_the_tolerance_does_not_split_an_object() {
        // An object with a two-cell hole across it (missing depth).
        let (g, c, r) = grid(&["###..###", "###..###", "###..###"]);
        assert_eq!(label(&g, c, r, 1).len(), 1);
        assert_eq!(label(&g, c, r, 0).len(), 2);
        // Three cells apart are two objects at a tolerance of one.
        let (g, c, r) = grid(&["##...##", "##...##"]);
        assert_eq!(label(&g, c, r, 1).len(), 2);
        // Diagonal neighbours touch.
        let (g, c, r) = grid(&["#...", ".#..", "..#."]);
        assert_eq!(label(&g, c, r, 0).len(), 1);
    }

    /// Samples of a 320 x 240 camera (focal 500 px, every 4th pixel) looking straight down
    /// at a table `table_m` away, with boxes `(x0, x1, y0, y1, height)` (metres) standing on
    /// it: each sample's point on the first top face its ray meets, None on the table.
    fn boxes_seen_from(
        table_m: f64,
        boxes: &[(f64, f64, f64, f64, f64)],
    ) -> (Vec<Option<Point3<f64>>>, usize) {
        let (cols, rows) = (80, 60);
        let points = (0..cols * rows)
            .map(|i| {
                let (u, v) = ((i % cols * 4 + 2) as f64, (i / cols * 4 + 2) as f64);
                let ray = Vector3::new((u - 160.0) / 500.0, (v - 120.0) / 500.0, 1.0);
                (boxes.iter())
                    .map(|&(.., h)| Point3::from(ray * (table_m - h)))
                    .zip(boxes)
                    .filter(|(p, b)| (b.0..b.1).contains(&p.x) && (b.2..b.3).contains(&p.y))
                    .min_by(|a, b| a.0.z.total_cmp(&b.0.z))
                    .map(|(p, _)| p)
            })
            .collect();
        (points, cols)
    }

    fn boxes_seen(boxes: &[(f64, f64, f64, f64, f64)]) -> (Vec<Option<Point3<f64>>>, usize) {
        boxes_seen_from(0.4, boxes)
    }

    #[test]
    fn objects_a_centimetre_apart_are_two_however_tall_one_is() {
        // An 8 cm box and a 1 cm card 1 cm apart: in perspective the box's top spreads to 14
        // pixels (3.5 samples) from the card, which an image-grid labelling joins.
        let (points, cols) = boxes_seen(&[
            (-0.06, -0.005, -0.03, 0.03, 0.08),
            (0.005, 0.06, -0.03, 0.03, 0.01),
        ]);
        let rows = points.len() / cols;
        let above: Vec<bool> = points.iter().map(Option::is_some).collect();
        assert_eq!(label(&above, cols, rows, GAP_CELLS).len(), 1);
        let normal = Unit::new_normalize(Vector3::new(0.0, 0.0, -1.0));
        let comps = label_on_table(&points, &normal, cols, rows);
        assert_eq!(comps.len(), 2);
        for (id, (own, mask)) in comps.iter().enumerate() {
            let side = points[own[0]].unwrap().x.signum();
            assert!(own.iter().all(|&i| points[i].unwrap().x.signum() == side));
            // Its mask holds its samples and none of the other's.
            assert!(own.iter().all(|&i| mask[i]));
            assert!(comps[1 - id].0.iter().all(|&i| !mask[i]));
        }
    }

    #[test]
    fn a_hole_of_a_few_millimetres_does_not_split_an_object_on_the_table() {
        // One card with a 5 mm strip of missing depth across it.
        let (mut points, cols) = boxes_seen(&[(-0.06, 0.06, -0.03, 0.03, 0.02)]);
        for p in points.iter_mut() {
            if p.is_some_and(|p| (0.0..0.005).contains(&p.x)) {
                *p = None;
            }
        }
        let normal = Unit::new_normalize(Vector3::new(0.0, 0.0, -1.0));
        let rows = points.len() / cols;
        assert_eq!(label_on_table(&points, &normal, cols, rows).len(), 1);
        // From 1.5 m the samples lie 12 mm apart on the table, four of the least cells: the
        // cells widen with them, and the card stays one.
        let (points, cols) = boxes_seen_from(1.5, &[(-0.2, 0.2, -0.15, 0.15, 0.02)]);
        assert_eq!(label_on_table(&points, &normal, cols, rows).len(), 1);
        // Nothing above the table: nothing.
        let none = vec![None; cols * rows];
        assert!(label_on_table(&none, &normal, cols, rows).is_empty());
    }

    #[test]
    fn an_empty_grid_has_no_components() {
        let (g, c, r) = grid(&["....", "...."]);
        assert!(label(&g, c, r, 2).is_empty());
        assert!(label(&[], 0, 0, 2).is_empty());
    }

    #[test]
    fn a_cell_mask_says_which_frame_pixels_are_the_objects() {
        // Cells centred on pixels 2, 6, 10 (step 4, offset 2); only the middle one is set.
        let mask = CellMask {
            step: 4,
            offset: 2,
            cols: 3,
            rows: 3,
            cells: vec![false, false, false, false, true, false, false, false, false],
        };
        assert!(mask.contains(6.0, 6.0) && mask.contains(4.1, 7.9));
        assert!(!mask.contains(2.0, 6.0) && !mask.contains(6.0, 10.0));
        assert!(mask.near(2.0, 6.0, 2.5) && !mask.near(2.0, 6.0, 1.0));
        // Outside the grid nothing belongs, however near its edge cell.
        assert!(!mask.contains(-50.0, 6.0) && !mask.contains(f64::NAN, 6.0));
        assert_eq!(mask.count(), 1);
    }
}
