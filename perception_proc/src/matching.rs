//! Patch correspondences: mutual nearest neighbours ("best buddies") on cosine similarity,
//! then a diversity selection so the pairs spread over the object.

use crate::model::Features;
use crate::numeric;
use ndarray::{Array2, ArrayView2};
use rand::Rng;

/// One patch correspondence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchPair {
    /// Patch index in the first (bottleneck) image.
    pub a: usize,
    /// Patch index in the second (live) image.
    pub b: usize,
    /// Cosine similarity of their descriptors.
    pub similarity: f32,
    /// Mean saliency of the two patches.
    pub saliency: f32,
}

/// Rows of `f`'s descriptor matrix selected by `idx`, as a matrix.
fn rows(f: &Features, idx: &[usize]) -> Array2<f32> {
    let mut m = Array2::zeros((idx.len(), f.dim));
    for (r, &i) in idx.iter().enumerate() {
        m.row_mut(r)
            .assign(&ndarray::ArrayView1::from(f.descriptor(i)));
    }
    m
}

/// Mutual nearest neighbours between the patches of `a` allowed by `mask_a` and those of `b`
/// allowed by `mask_b`. Descriptors are unit length, so the similarity matrix is one GEMM.
pub fn best_buddies(
    a: &Features,
    mask_a: &[bool],
    b: &Features,
    mask_b: &[bool],
) -> Vec<PatchPair> {
    let ia: Vec<usize> = (0..a.patches()).filter(|&i| mask_a[i]).collect();
    let ib: Vec<usize> = (0..b.patches()).filter(|&i| mask_b[i]).collect();
    if ia.is_empty() || ib.is_empty() || a.dim != b.dim {
        return Vec::new();
    }
    let sim = rows(a, &ia).dot(&rows(b, &ib).t());
    mutual_best(sim.view())
        .into_iter()
        .map(|(r, c, s)| PatchPair {
            a: ia[r],
            b: ib[c],
            similarity: s,
            saliency: pair_saliency(a.saliency.get(ia[r]), b.saliency.get(ib[c])),
        })
        .collect()
}

/// The mean saliency of two patches, of the one that has one when the other view's pass
/// gave none (a lean crop pass), 0 when neither did.
fn pair_saliency(a: Option<&f32>, b: Option<&f32>) -> f32 {
    match (a, b) {
        (Some(a), Some(b)) => 0.5 * (a + b),
        (Some(s), None) | (None, Some(s)) => *s,
        (None, None) => 0.0,
    }
}

/// (row, col, value) of every entry that is the maximum of both its row and its column.
fn mutual_best(sim: ArrayView2<f32>) -> Vec<(usize, usize, f32)> {
    let argmax = |it: &mut dyn Iterator<Item = f32>| {
        it.enumerate().fold((0, f32::NEG_INFINITY), |best, (i, v)| {
            if v > best.1 { (i, v) } else { best }
        })
    };
    let col_best: Vec<usize> = (0..sim.ncols())
        .map(|c| argmax(&mut sim.column(c).iter().copied()).0)
        .collect();
    (0..sim.nrows())
        .filter_map(|r| {
            let (c, v) = argmax(&mut sim.row(r).iter().copied());
            (col_best[c] == r).then_some((r, c, v))
        })
        .collect()
}

/// Keeps at most `k` pairs spread over the descriptor space: k-means (k-means++ seeding, a few
/// Lloyd rounds) on the concatenated descriptor pairs, keeping each cluster's most salient
/// pair. With `k` or fewer pairs, all are kept. Only the `part` of each descriptor is
/// clustered (for log-binned descriptors, the patch's own cell: 17x fewer dims, same spread).
pub fn diverse(
    pairs: &[PatchPair],
    a: &Features,
    b: &Features,
    k: usize,
    part: std::ops::Range<usize>,
    rng: &mut impl Rng,
) -> Vec<PatchPair> {
    if pairs.len() <= k || k == 0 {
        return pairs.to_vec();
    }
    let common = a.dim.min(b.dim);
    let part = if part.end <= common && !part.is_empty() {
        part
    } else {
        0..common
    };
    let d = part.len();
    let mut x = Array2::<f32>::zeros((pairs.len(), 2 * d));
    for (r, p) in pairs.iter().enumerate() {
        let mut row = x.row_mut(r);
        row.slice_mut(ndarray::s![..d])
            .assign(&ndarray::ArrayView1::from(&a.descriptor(p.a)[part.clone()]));
        row.slice_mut(ndarray::s![d..])
            .assign(&ndarray::ArrayView1::from(&b.descriptor(p.b)[part.clone()]));
    }
    let labels = numeric::kmeans(&x, k, 8, rng);
    let mut best: Vec<Option<usize>> = vec![None; k];
    for (i, &l) in labels.iter().enumerate() {
        if best[l].is_none_or(|j| pairs[i].saliency > pairs[j].saliency) {
            best[l] = Some(i);
        }
    }
    best.into_iter().flatten().map(|i| pairs[i]).collect()
}

/// Log-binned descriptors: for each patch, the 1x1 cells of its 3x3 neighbourhood and the
/// 3x3-average-pooled cells at offset 3 in the 8 compass directions, concatenated (17 cells)
/// and L2-normalised. Cells beyond the border clamp to it. Patches outside `keep` get a zero
/// descriptor (never compared, not worth building).
pub fn log_binned(f: &Features, keep: &[bool]) -> Features {
    let (g, dim) = (f.grid as i64, f.dim);
    let clamp = |v: i64| v.clamp(0, g - 1) as usize;
    let cell = |r: i64, c: i64| clamp(r) * f.grid + clamp(c);
    let mut pooled = vec![0f32; f.descriptors.len()];
    for r in 0..g {
        for c in 0..g {
            let out = &mut pooled[cell(r, c) * dim..(cell(r, c) + 1) * dim];
            for dr in -1..=1 {
                for dc in -1..=1 {
                    out.iter_mut()
                        .zip(f.descriptor(cell(r + dr, c + dc)))
                        .for_each(|(o, v)| *o += v / 9.0);
                }
            }
        }
    }
    let cells = 17;
    let mut descriptors = Vec::with_capacity(f.patches() * cells * dim);
    for r in 0..g {
        for c in 0..g {
            let start = descriptors.len();
            if !keep.get(cell(r, c)).copied().unwrap_or(false) {
                descriptors.resize(start + cells * dim, 0.0);
                continue;
            }
            for dr in -1..=1 {
                for dc in -1..=1 {
                    descriptors.extend_from_slice(f.descriptor(cell(r + dr, c + dc)));
                }
            }
            for (dr, dc) in [
                (-1, -1),
                (-1, 0),
                (-1, 1),
                (0, -1),
                (0, 1),
                (1, -1),
                (1, 0),
                (1, 1),
            ] {
                let i = cell(r + 3 * dr, c + 3 * dc);
                descriptors.extend_from_slice(&pooled[i * dim..(i + 1) * dim]);
            }
            crate::model::normalise(&mut descriptors[start..]);
        }
    }
    Features {
        dim: cells * dim,
        descriptors,
        ..f.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::preprocess::CropMap;
    use rand::SeedableRng;

    /// Features whose descriptors are one-hot codes (patch i has code perm[i]).
    fn features(codes: &[usize], dim: usize) -> Features {
        let mut descriptors = vec![0f32; codes.len() * dim];
        for (i, &c) in codes.iter().enumerate() {
            descriptors[i * dim + c] = 1.0;
        }
        Features {
            grid: 2,
            dim,
            cls: vec![1.0; dim],
            descriptors,
            saliency: vec![0.5; codes.len()],
            map: CropMap::centred(28, 28, 28),
        }
    }

    #[test]
    fn best_buddies_are_mutual_and_respect_masks() {
        let a = features(&[0, 1, 2, 3], 4);
        let b = features(&[2, 3, 0, 1], 4);
        let all = [true; 4];
        let mut got = best_buddies(&a, &all, &b, &all);
        got.sort_by_key(|p| p.a);
        let idx: Vec<_> = got.iter().map(|p| (p.a, p.b)).collect();
        assert_eq!(idx, [(0, 2), (1, 3), (2, 0), (3, 1)]);
        // Mask out b's patch 0: a's patch 2 has no buddy any more.
        let got = best_buddies(&a, &all, &b, &[false, true, true, true]);
        assert!(got.iter().all(|p| p.a != 2));
        assert!(best_buddies(&a, &[false; 4], &b, &all).is_empty());
    }

    #[test]
    fn log_binned_has_17_cells_and_unit_length() {
        let f = features(&[0, 1, 2, 3], 4);
        let lb = log_binned(&f, &[true; 4]);
        assert!(
            log_binned(&f, &[false; 4])
                .descriptors
                .iter()
                .all(|&v| v == 0.0)
        );
        assert_eq!((lb.dim, lb.descriptors.len()), (68, 4 * 68));
        let n: f32 = lb.descriptor(0).iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-5);
        // Cell 4 of the neighbourhood is the patch itself.
        assert!(lb.descriptor(3)[4 * 4 + 3] > 0.0);
    }

    #[test]
    fn mutual_best_drops_one_sided_matches() {
        // Rows 0 and 1 both prefer column 0; only the stronger is mutual.
        let sim = ndarray::arr2(&[[0.9f32, 0.1], [0.8, 0.7]]);
        assert_eq!(mutual_best(sim.view()), [(0, 0, 0.9)]);
    }

    #[test]
    fn diverse_keeps_one_pair_per_cluster() {
        let codes = [0, 0, 1, 1];
        let a = features(&codes, 4);
        let b = features(&codes, 4);
        let mut pairs: Vec<PatchPair> = (0..4)
            .map(|i| PatchPair {
                a: i,
                b: i,
                similarity: 1.0,
                saliency: i as f32,
            })
            .collect();
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut kept = diverse(&pairs, &a, &b, 2, 0..4, &mut rng);
        kept.sort_by_key(|p| p.a);
        // The two clusters {0,1} and {2,3}: the more salient of each survives.
        assert_eq!(kept.iter().map(|p| p.a).collect::<Vec<_>>(), [1, 3]);
        pairs.truncate(2);
        assert_eq!(diverse(&pairs, &a, &b, 5, 0..4, &mut rng).len(), 2);
    }
}
