//! How alike two objects are when each is the set of its patch descriptors rather than
//! their mean: a mean keeps what the patches share and blurs the parts that tell two
//! classes apart, where a set compares part by part. Descriptors are L2-normalised, `dim`
//! values each, flattened row after row; an empty set is like nothing (0).

/// For each patch of one set, its highest cosine to the other set: the nearest patch's
/// index and the cosine, per patch of `a`.
fn nearest(a: &[f32], b: &[f32], dim: usize) -> Vec<(usize, f32)> {
    a.chunks_exact(dim)
        .map(|p| {
            b.chunks_exact(dim)
                .map(|q| p.iter().zip(q).map(|(x, y)| x * y).sum::<f32>())
                .enumerate()
                .fold(
                    (0, f32::MIN),
                    |best, (j, c)| if c > best.1 { (j, c) } else { best },
                )
        })
        .collect()
}

/// The mean best match, both ways: each patch's highest cosine on the other side,
/// averaged over each set, and the two averages' mean. In [-1, 1]; 0 with an empty set.
pub fn mean_best_match(a: &[f32], b: &[f32], dim: usize) -> f32 {
    if a.len() < dim || b.len() < dim {
        return 0.0;
    }
    let mean = |n: Vec<(usize, f32)>| n.iter().map(|m| m.1).sum::<f32>() / n.len() as f32;
    (mean(nearest(a, b, dim)) + mean(nearest(b, a, dim))) / 2.0
}

/// The best-buddy share: patches of `a` whose nearest patch in `b` has them as its nearest
/// in `a` (mutual nearest neighbours, the pairs DINOBot's alignment trusts), over the
/// smaller set's size. In [0, 1]; 0 with an empty set.
pub fn best_buddies(a: &[f32], b: &[f32], dim: usize) -> f32 {
    if a.len() < dim || b.len() < dim {
        return 0.0;
    }
    let (ab, ba) = (nearest(a, b, dim), nearest(b, a, dim));
    let mutual = (ab.iter().enumerate())
        .filter(|&(i, &(j, _))| ba[j].0 == i)
        .count();
    mutual as f32 / ab.len().min(ba.len()) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(angle: f32) -> [f32; 2] {
        [angle.cos(), angle.sin()]
    }

    #[test]
    fn a_set_is_most_like_itself_and_part_by_part() {
        let a: Vec<f32> = [0.0, 1.0, 2.0].iter().flat_map(|&t| unit(t)).collect();
        // The same parts in another order: alike as the set itself.
        let shuffled: Vec<f32> = [2.0, 0.0, 1.0].iter().flat_map(|&t| unit(t)).collect();
        assert!((mean_best_match(&a, &shuffled, 2) - 1.0).abs() < 1e-6);
        assert_eq!(best_buddies(&a, &shuffled, 2), 1.0);
        // One part changed: less alike, by that part.
        let other: Vec<f32> = [0.0, 1.0, 3.0].iter().flat_map(|&t| unit(t)).collect();
        let m = mean_best_match(&a, &other, 2);
        assert!(m < 1.0 && m > 0.7, "{m}");
        let bb = best_buddies(&a, &other, 2);
        assert!(
            (bb - 1.0).abs() < 1e-6 || (bb - 2.0 / 3.0).abs() < 1e-6,
            "{bb}"
        );
        // Far parts are unlike; an empty set is like nothing.
        let far: Vec<f32> = [3.5, 4.0].iter().flat_map(|&t| unit(t)).collect();
        assert!(mean_best_match(&a, &far, 2) < m);
        assert_eq!(mean_best_match(&a, &[], 2), 0.0);
        assert_eq!(best_buddies(&[], &a, 2), 0.0);
    }
}
