//! Small statistics with one meaning each, used by every report and by retrieval.
//!
//! - [`median`]: the middle of the finite values; for an even count, the mean of the two
//!   middle ones.
//! - [`upper_median`]: the upper of the two middle values for an even count, found by
//!   selection in place: for the per-frame point sets of alignment, where a sort per call
//!   would cost more and averaging the two middle values buys nothing.
//! - [`percentile`]: nearest rank over the finite values: the smallest value with at least
//!   `p` % of the values at or below it (so `percentile(v, 100.0)` is the largest).
//! - [`cosine`]: cosine similarity in `[-1, 1]`, accumulated in `f64`; `0` (never NaN) when
//!   the lengths differ, a vector is empty or zero, or a value is not finite.
//!
//! Each returns `None` where there is nothing to summarise, so a report shows "no data"
//! rather than a made-up number.

/// The finite values, sorted.
fn sorted_finite(values: impl IntoIterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v
}

/// Median of the finite values (mean of the two middle ones for an even count).
///
/// ```
/// use node::stats::median;
/// assert_eq!(median([3.0, 1.0, 2.0]), Some(2.0));
/// assert_eq!(median([4.0, 1.0, 2.0, 3.0]), Some(2.5));
/// assert_eq!(median([f64::NAN]), None);
/// ```
#[must_use]
pub fn median(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let v = sorted_finite(values);
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
    }
}

/// Median of `values` by selection, the upper of the two middle ones for an even count; None
/// when empty. Reorders `values`; NaN sorts last ([`f64::total_cmp`]).
///
/// ```
/// use node::stats::upper_median;
/// assert_eq!(upper_median(&mut [3.0, 1.0, 2.0]), Some(2.0));
/// assert_eq!(upper_median(&mut [4.0, 1.0, 2.0, 3.0]), Some(3.0));
/// assert_eq!(upper_median(&mut []), None);
/// ```
#[must_use]
pub fn upper_median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    values.select_nth_unstable_by(mid, f64::total_cmp);
    Some(values[mid])
}

/// The `p`-th percentile (`p` in `[0, 100]`, clamped) of the finite values, nearest rank.
///
/// ```
/// use node::stats::percentile;
/// let v: Vec<f64> = (1..=10).map(f64::from).collect();
/// assert_eq!(percentile(v.iter().copied(), 90.0), Some(9.0));
/// assert_eq!(percentile(v.iter().copied(), 100.0), Some(10.0));
/// assert_eq!(percentile(v.iter().copied(), 0.0), Some(1.0));
/// assert_eq!(percentile([], 50.0), None);
/// ```
#[must_use]
pub fn percentile(values: impl IntoIterator<Item = f64>, p: f64) -> Option<f64> {
    let v = sorted_finite(values);
    percentile_of_sorted(&v, p)
}

/// [`percentile`] of values already sorted ascending and finite (several percentiles of one
/// sample without sorting it each time).
#[must_use]
pub fn percentile_of_sorted(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let q = p.clamp(0.0, 100.0) / 100.0;
    let rank = (q * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

/// Cosine similarity of two vectors, in `[-1, 1]`; `0` for mismatched lengths, empty or zero
/// vectors and non-finite values (never NaN).
///
/// ```
/// use node::stats::cosine;
/// assert!((cosine(&[1.0f32, 0.0], &[1.0f32, 0.0]) - 1.0).abs() < 1e-12);
/// assert_eq!(cosine(&[1.0f32], &[1.0f32, 0.0]), 0.0);
/// ```
#[must_use]
pub fn cosine<A, B>(a: &[A], b: &[B]) -> f64
where
    A: Copy + Into<f64>,
    B: Copy + Into<f64>,
{
    if a.len() != b.len() || a.is_empty() {
        return 0.0;
    }
    let (mut ab, mut aa, mut bb) = (0f64, 0f64, 0f64);
    for (x, y) in a.iter().zip(b) {
        let (x, y): (f64, f64) = ((*x).into(), (*y).into());
        ab += x * y;
        aa += x * x;
        bb += y * y;
    }
    if aa <= 0.0 || bb <= 0.0 || !(ab.is_finite() && aa.is_finite() && bb.is_finite()) {
        return 0.0;
    }
    (ab / (aa.sqrt() * bb.sqrt())).clamp(-1.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_is_safe_and_correct() {
        assert!(cosine(&[1.0f32, 0.0], &[0.0f32, 1.0]).abs() < 1e-12);
        assert_eq!(cosine(&[0.0f32, 0.0], &[1.0f32, 0.0]), 0.0);
        assert_eq!(cosine(&[f32::NAN, 1.0], &[1.0f32, 1.0]), 0.0);
        assert!((cosine(&[1.0f32, 1.0], &[-2.0f64, -2.0]) + 1.0).abs() < 1e-12);
    }

    #[test]
    fn percentiles_are_nearest_rank_over_finite_values() {
        let v = [5.0, f64::NAN, 1.0, 3.0, 2.0, 4.0];
        assert_eq!(percentile(v, 50.0), Some(3.0));
        assert_eq!(percentile(v, 99.0), Some(5.0));
        assert_eq!(percentile([7.0], 10.0), Some(7.0));
        assert_eq!(median(v), Some(3.0));
    }
}
