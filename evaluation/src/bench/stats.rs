//! Percentile summaries of measured durations (hdrhistogram) and the ratios between them.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Largest duration a summary resolves (one minute); longer ones count as this.
const MAX_NS: u64 = 60_000_000_000;

/// Median, tail and extremes of a set of durations, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// How many durations.
    pub samples: u64,
    /// Median, us.
    pub median_us: f64,
    /// 99th percentile, us.
    pub p99_us: f64,
    /// Largest, us.
    pub max_us: f64,
    /// Mean, us.
    pub mean_us: f64,
}

/// Summarises durations given in nanoseconds; `None` when there are none.
pub fn summarize(values_ns: &[u64]) -> Option<Summary> {
    if values_ns.is_empty() {
        return None;
    }
    let mut h = Histogram::<u64>::new_with_bounds(1, MAX_NS, 3).expect("fixed, valid bounds");
    for &v in values_ns {
        // A 0 ns span (same clock tick) is real; the histogram's floor is 1 ns.
        h.saturating_record(v.max(1));
    }
    let us = |ns: u64| ns as f64 / 1e3;
    Some(Summary {
        samples: h.len(),
        median_us: us(h.value_at_quantile(0.5)),
        p99_us: us(h.value_at_quantile(0.99)),
        max_us: us(h.max()),
        mean_us: h.mean() / 1e3,
    })
}

/// `numerator / denominator`, or `None` when that is not a finite positive number (a zero
/// figure cannot give a meaningful ratio).
pub fn ratio(numerator: f64, denominator: f64) -> Option<f64> {
    let r = numerator / denominator;
    (numerator > 0.0 && denominator > 0.0 && r.is_finite()).then_some(r)
}

/// Events per second over `count` events whose first and last fell `span_ns` apart.
pub fn rate_hz(count: u64, span_ns: u64) -> Option<f64> {
    (count >= 2 && span_ns > 0).then(|| (count - 1) as f64 * 1e9 / span_ns as f64)
}

/// Median and 90th percentile (None for no values), as [`node::stats`] defines them.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Spread {
    /// Median.
    pub median: f64,
    /// 90th percentile (nearest rank).
    pub p90: f64,
}

impl Spread {
    /// Of the finite values.
    pub fn of(values: impl Iterator<Item = f64>) -> Option<Self> {
        let v: Vec<f64> = values.collect();
        Some(Self {
            median: node::stats::median(v.iter().copied())?,
            p90: node::stats::percentile(v, 90.0)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(got: f64, want: f64) -> bool {
        (got - want).abs() <= want.abs() * 2e-3
    }

    #[test]
    fn percentiles_of_known_values() {
        // 1..=1000 us: median 500 us, p99 990 us, max 1000 us, mean 500.5 us.
        let values: Vec<u64> = (1..=1000u64).map(|us| us * 1000).collect();
        let s = summarize(&values).unwrap();
        assert_eq!(s.samples, 1000);
        assert!(close(s.median_us, 500.0), "{s:?}");
        assert!(close(s.p99_us, 990.0), "{s:?}");
        assert!(close(s.max_us, 1000.0), "{s:?}");
        assert!(close(s.mean_us, 500.5), "{s:?}");
    }

    #[test]
    fn order_does_not_matter_and_tail_is_seen() {
        let mut values = vec![100_000u64; 99];
        values.push(50_000_000);
        values.reverse();
        let s = summarize(&values).unwrap();
        assert!(close(s.median_us, 100.0), "{s:?}");
        assert!(close(s.max_us, 50_000.0), "{s:?}");
    }

    #[test]
    fn empty_and_zero_inputs() {
        assert!(summarize(&[]).is_none());
        let s = summarize(&[0, 0]).unwrap();
        assert!(s.median_us > 0.0 && s.median_us < 0.01, "{s:?}");
    }

    #[test]
    fn ratios_only_of_positive_figures() {
        assert_eq!(ratio(30.0, 3.0), Some(10.0));
        assert_eq!(ratio(1.0, 0.0), None);
        assert_eq!(ratio(0.0, 1.0), None);
        assert_eq!(ratio(f64::NAN, 1.0), None);
        assert_eq!(rate_hz(31, 1_000_000_000), Some(30.0));
        assert_eq!(rate_hz(1, 5), None);
    }
}
