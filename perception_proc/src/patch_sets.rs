//! How alike two objects are when each is the set of its patch descriptors rather than
//! their mean: a mean keeps what the patches share and blurs the parts that tell two
//! classes apart, where a set compares part by part (`supervisor bench retrieval`, dev
//! split, noise and two distractors: the figures are in the README).
//!
//! A set travels as one vector ([`pack`]): its row length, then the L2-normalised rows one
//! after another. An empty or malformed set is like nothing (0). An object's set
//! ([`object_similarity`]) carries its crop's CLS as the first row: the crop's gist and its
//! parts, each half of the score.

use ndarray::{Array2, ArrayView2};

/// The cosine of every row of `a` with every row of `b` (rows `dim` long, unit length): one
/// GEMM (ndarray's, matrixmultiply), as the alignment's matcher computes its similarities. A
/// ranking compares a live set with every demo at every turn, so this is its cost
/// (`cargo bench -p perception_proc --bench patch_sets`).
fn cosines(a: &[f32], b: &[f32], dim: usize) -> Array2<f32> {
    matrix(a, dim).dot(&matrix(b, dim).t())
}

/// The whole `dim`-long rows of `rows` as a matrix view.
fn matrix(rows: &[f32], dim: usize) -> ArrayView2<'_, f32> {
    let n = rows.len() / dim;
    ArrayView2::from_shape((n, dim), &rows[..n * dim])
        .expect("a slice of whole rows is a matrix of them")
}

/// The rows of a packed set and their length; None when it is not one.
fn unpack(set: &[f32]) -> Option<(&[f32], usize)> {
    let (&dim, rows) = set.split_first()?;
    let dim = dim as usize;
    (dim > 0 && dim as f32 == set[0] && !rows.is_empty() && rows.len() % dim == 0)
        .then_some((rows, dim))
}

/// `rows` (each `dim` long, L2-normalised) packed as one vector.
pub fn pack(rows: &[f32], dim: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows.len() + 1);
    out.push(dim as f32);
    out.extend_from_slice(rows);
    out
}

/// Each row's best cosine on the other side, per side: (best over `b` for each row of `a`
/// with its index, best over `a` for each row of `b` with its index).
type Nearest = (Vec<(usize, f32)>, Vec<(usize, f32)>);

fn nearest(a: &[f32], b: &[f32], dim: usize) -> Nearest {
    let c = cosines(a, b, dim);
    let (na, nb) = c.dim();
    let mut ab = vec![(0, f32::MIN); na];
    let mut ba = vec![(0, f32::MIN); nb];
    for i in 0..na {
        for j in 0..nb {
            let v = c[[i, j]];
            if v > ab[i].1 {
                ab[i] = (j, v);
            }
            if v > ba[j].1 {
                ba[j] = (i, v);
            }
        }
    }
    (ab, ba)
}

/// The mean best match of two packed sets, both ways: each row's highest cosine on the
/// other side, averaged over each set, and the two averages' mean. In [-1, 1]; 0 for an
/// empty or malformed set or two of different row lengths.
pub fn mean_best_match(a: &[f32], b: &[f32]) -> f32 {
    match (unpack(a), unpack(b)) {
        (Some((a, dim)), Some((b, db))) if dim == db => rows_best_match(a, b, dim),
        _ => 0.0,
    }
}

fn rows_best_match(a: &[f32], b: &[f32], dim: usize) -> f32 {
    let (ab, ba) = nearest(a, b, dim);
    let mean = |n: &[(usize, f32)]| n.iter().map(|m| m.1).sum::<f32>() / n.len() as f32;
    (mean(&ab) + mean(&ba)) / 2.0
}

/// An object's set: its crop's CLS `gist` as the first row, then its patch descriptor
/// `rows` (each as long as the gist).
pub fn pack_object(gist: &[f32], rows: &[f32]) -> Vec<f32> {
    let mut all = gist.to_vec();
    all.extend_from_slice(rows);
    pack(&all, gist.len())
}

/// How alike two objects' sets ([`pack_object`]) are: the mean of their gists' cosine and
/// their patches' mean best match. In [-1, 1]; 0 when either is not an object's set (no
/// patch row) or the row lengths differ.
pub fn object_similarity(a: &[f32], b: &[f32]) -> f32 {
    let (Some((a, dim)), Some((b, db))) = (unpack(a), unpack(b)) else {
        return 0.0;
    };
    if dim != db || a.len() < 2 * dim || b.len() < 2 * dim {
        return 0.0;
    }
    let gist: f32 = a[..dim].iter().zip(&b[..dim]).map(|(x, y)| x * y).sum();
    (gist + rows_best_match(&a[dim..], &b[dim..], dim)) / 2.0
}

/// The best-buddy share of two packed sets: rows of `a` whose nearest row in `b` has them
/// as its nearest in `a` (mutual nearest neighbours, the pairs DINOBot's alignment trusts),
/// over the smaller set's size. In [0, 1]; 0 as [`mean_best_match`] says.
pub fn best_buddies(a: &[f32], b: &[f32]) -> f32 {
    let (Some((a, dim)), Some((b, db))) = (unpack(a), unpack(b)) else {
        return 0.0;
    };
    if dim != db {
        return 0.0;
    }
    let (ab, ba) = nearest(a, b, dim);
    let mutual = (ab.iter().enumerate())
        .filter(|&(i, &(j, _))| ba[j].0 == i)
        .count();
    mutual as f32 / ab.len().min(ba.len()) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(angles: &[f32]) -> Vec<f32> {
        let rows: Vec<f32> = angles.iter().flat_map(|t| [t.cos(), t.sin()]).collect();
        pack(&rows, 2)
    }

    #[test]
    fn a_set_is_most_like_itself_and_part_by_part() {
        let a = set(&[0.0, 1.0, 2.0]);
        // The same parts in another order: alike as the set itself.
        let shuffled = set(&[2.0, 0.0, 1.0]);
        assert!((mean_best_match(&a, &shuffled) - 1.0).abs() < 1e-6);
        assert_eq!(best_buddies(&a, &shuffled), 1.0);
        // One part changed: less alike, by that part.
        let other = set(&[0.0, 1.0, 3.0]);
        let m = mean_best_match(&a, &other);
        assert!(m < 1.0 && m > 0.7, "{m}");
        let bb = best_buddies(&a, &other);
        assert!(
            (bb - 1.0).abs() < 1e-6 || (bb - 2.0 / 3.0).abs() < 1e-6,
            "{bb}"
        );
        // Far parts are unlike.
        assert!(mean_best_match(&a, &set(&[3.5, 4.0])) < m);
    }

    #[test]
    fn an_objects_set_scores_its_gist_and_its_parts_half_each() {
        let rows = |angles: &[f32]| -> Vec<f32> {
            angles.iter().flat_map(|t| [t.cos(), t.sin()]).collect()
        };
        let a = pack_object(&[1.0, 0.0], &rows(&[0.0, 1.0]));
        assert!((object_similarity(&a, &a) - 1.0).abs() < 1e-6);
        // Gists at right angles, the same parts: half.
        let b = pack_object(&[0.0, 1.0], &rows(&[1.0, 0.0]));
        assert!((object_similarity(&a, &b) - 0.5).abs() < 1e-6);
        // A gist without parts is no object's set.
        assert_eq!(object_similarity(&a, &pack(&[1.0, 0.0], 2)), 0.0);
    }

    #[test]
    fn empty_malformed_or_mismatched_sets_are_like_nothing() {
        let a = set(&[0.0, 1.0]);
        assert_eq!(mean_best_match(&a, &pack(&[], 2)), 0.0);
        assert_eq!(best_buddies(&[], &a), 0.0);
        // Rows not a whole number of the stated length, or another length.
        assert_eq!(mean_best_match(&a, &[2.0, 1.0, 0.0, 1.0]), 0.0);
        assert_eq!(mean_best_match(&a, &pack(&[1.0, 0.0, 0.0], 3)), 0.0);
        assert_eq!(mean_best_match(&a, &[0.5, 1.0]), 0.0);
    }
}
