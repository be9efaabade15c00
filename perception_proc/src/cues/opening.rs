//! Openings an object's outline encloses, such as the space inside a mug's handle.
//!
//! A round outline has no axis, so its turn is invisible to the outline's moments, and DINO's
//! matches between two different mugs carry no turn either. The handle does: seen from above
//! it encloses a gap through which depth sees the table, and the direction from the outline's
//! centroid to that gap is the mug's own frame, the same for any mug.

use crate::silhouette::Silhouette;

/// An enclosed opening of a [`Silhouette`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Opening {
    /// Mean cell of the opening, (column, row).
    pub centre: (f64, f64),
    /// Cells in the opening.
    pub cells: usize,
}

/// Smallest share of the filled outline (object plus openings) an opening must cover to be
/// a handle's: below it is sampling noise at a drawing's inner edges.
pub const HANDLE_MIN_SHARE: f64 = 0.003;
/// Largest share: a bigger enclosed gap is part of the body (a glass mug's see-through top),
/// not the space inside a handle.
pub const HANDLE_MAX_SHARE: f64 = 0.06;
/// Fewest cells an opening needs, whatever the outline's size.
pub const HANDLE_MIN_CELLS: usize = 8;

/// The handle's opening: the largest enclosed gap of a handle's share, when it is the only
/// one (a second gap at least half its size makes the choice a guess, so None).
pub fn handle(silhouette: &Silhouette) -> Option<Opening> {
    let openings = enclosed(silhouette);
    let filled = silhouette.object.iter().filter(|&&o| o).count()
        + openings.iter().map(|o| o.cells).sum::<usize>();
    let share = |o: &Opening| o.cells as f64 / filled.max(1) as f64;
    let mut handles: Vec<Opening> = openings
        .into_iter()
        .filter(|o| o.cells >= HANDLE_MIN_CELLS)
        .filter(|o| (HANDLE_MIN_SHARE..=HANDLE_MAX_SHARE).contains(&share(o)))
        .collect();
    handles.sort_by_key(|o| std::cmp::Reverse(o.cells));
    match handles.as_slice() {
        [only] => Some(*only),
        [first, second, ..] if 2 * second.cells < first.cells => Some(*first),
        _ => None,
    }
}

/// Every 4-connected run of non-object cells that does not reach the region's border.
// Hand-written: imageproc 0.27's connected_components took 5.7x its CPU time (250 x 250 mug).
pub fn enclosed(silhouette: &Silhouette) -> Vec<Opening> {
    let (w, h) = (silhouette.width, silhouette.height);
    let mut seen: Vec<bool> = silhouette.object.clone();
    let mut openings = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let (mut cells, mut sx, mut sy, mut outside) = (0usize, 0.0, 0.0, false);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            cells += 1;
            sx += x as f64;
            sy += y as f64;
            outside |= x == 0 || y == 0 || x + 1 == w || y + 1 == h;
            let mut visit = |j: usize| {
                if !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        if !outside {
            openings.push(Opening {
                centre: (sx / cells as f64, sy / cells as f64),
                cells,
            });
        }
    }
    openings
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disc of radius `r` cells centred in a `size` x `size` grid, with a ring-shaped
    /// handle to its right when `handle_at` is given (angle in radians, image axes).
    fn mug(size: usize, r: f64, handle_at: Option<f64>) -> Silhouette {
        let c = size as f64 / 2.0;
        let mut object = vec![false; size * size];
        for y in 0..size {
            for x in 0..size {
                let (dx, dy) = (x as f64 - c, y as f64 - c);
                let mut inside = dx.hypot(dy) <= r;
                if let Some(a) = handle_at {
                    // Ring centred just outside the body, inner radius 0.25 r, outer 0.45 r.
                    let (hx, hy) = (c + 1.1 * r * a.cos(), c + 1.1 * r * a.sin());
                    let d = (x as f64 - hx).hypot(y as f64 - hy);
                    inside |= d <= 0.45 * r && (d >= 0.25 * r) && dx.hypot(dy) > 0.8 * r;
                }
                object[y * size + x] = inside;
            }
        }
        Silhouette {
            width: size,
            height: size,
            object,
        }
    }

    #[test]
    fn a_handle_points_from_the_body_to_its_opening() {
        let c = 40.0;
        for deg in [0.0f64, 35.0, -120.0, 180.0] {
            let a = deg.to_radians();
            let o = handle(&mug(80, 20.0, Some(a))).expect("a handle");
            let turned = (o.centre.1 - c).atan2(o.centre.0 - c).to_degrees();
            let off = (turned - deg + 180.0).rem_euclid(360.0) - 180.0;
            assert!(off.abs() < 3.0, "handle at {deg}: opening at {turned:.1}");
        }
    }

    #[test]
    fn a_round_body_and_a_see_through_top_are_no_handle() {
        assert_eq!(handle(&mug(80, 20.0, None)), None, "a disc has no opening");
        let mut glass = mug(80, 20.0, None);
        // A gap covering a seventh of the body: part of the body, not a handle.
        for y in 30..42 {
            for x in 30..45 {
                glass.object[y * 80 + x] = false;
            }
        }
        assert_eq!(enclosed(&glass).len(), 1);
        assert_eq!(handle(&glass), None);
        // A gap that reaches the border is outside, not enclosed.
        let mut cut = mug(80, 20.0, Some(0.0));
        for x in 40..80 {
            cut.object[40 * 80 + x] = false;
        }
        assert_eq!(handle(&cut), None);
    }

    #[test]
    fn two_openings_alike_in_size_are_a_guess() {
        let mut two = mug(80, 20.0, Some(0.0));
        let right = handle(&two).unwrap();
        // A second gap inside the body, about the handle opening's size.
        let side = (right.cells as f64).sqrt().round() as usize;
        for y in 36..36 + side {
            for x in 28..28 + side {
                two.object[y * 80 + x] = false;
            }
        }
        assert_eq!(enclosed(&two).len(), 2);
        assert_eq!(handle(&two), None);
    }
}
