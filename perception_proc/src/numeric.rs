//! Numeric helpers the alignment layers share, with no knowledge of views or objects: the
//! sub-sample peak of a parabola, k-means clustering and the exact Euclidean
//! distance transform. The bottom layer: it imports nothing of this crate.

use image::GrayImage;
use imageproc::distance_transform::euclidean_squared_distance_transform;
use ndarray::Array2;
use rand::Rng;

/// Sub-patch offset of a peak from similarities at -1, 0, +1: the vertex of the parabola
/// through them, `(l - r) / (2 (l - 2c + r))`, positive towards the larger right neighbour,
/// within half a patch.
pub(crate) fn parabola_peak(left: Option<f32>, centre: f32, right: Option<f32>) -> f64 {
    match (left, right) {
        (Some(l), Some(r)) => {
            let curvature = l - 2.0 * centre + r;
            if curvature < -1e-6 {
                (0.5 * (l - r) / curvature).clamp(-0.5, 0.5) as f64
            } else {
                0.0
            }
        }
        _ => 0.0,
    }
}

fn sq_dist(a: ndarray::ArrayView1<f32>, b: ndarray::ArrayView1<f32>) -> f32 {
    a.iter().zip(b.iter()).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Cluster labels of the rows of `x`: k-means++ seeding, then `rounds` Lloyd rounds.
pub(crate) fn kmeans(x: &Array2<f32>, k: usize, rounds: usize, rng: &mut impl Rng) -> Vec<usize> {
    let n = x.nrows();
    let mut centres = Array2::<f32>::zeros((k, x.ncols()));
    centres.row_mut(0).assign(&x.row(rng.random_range(0..n)));
    let mut d2: Vec<f32> = (0..n).map(|i| sq_dist(x.row(i), centres.row(0))).collect();
    for c in 1..k {
        let total: f32 = d2.iter().sum();
        let mut pick = rng.random::<f32>() * total;
        let mut chosen = n - 1;
        for (i, d) in d2.iter().enumerate() {
            pick -= d;
            if pick <= 0.0 {
                chosen = i;
                break;
            }
        }
        centres.row_mut(c).assign(&x.row(chosen));
        for (i, d) in d2.iter_mut().enumerate() {
            *d = d.min(sq_dist(x.row(i), centres.row(c)));
        }
    }
    let mut labels = vec![0usize; n];
    for _ in 0..rounds {
        for (i, l) in labels.iter_mut().enumerate() {
            *l = (0..k)
                .map(|c| (c, sq_dist(x.row(i), centres.row(c))))
                .fold(
                    (0, f32::INFINITY),
                    |b, (c, d)| if d < b.1 { (c, d) } else { b },
                )
                .0;
        }
        let mut sums = Array2::<f32>::zeros(centres.dim());
        let mut counts = vec![0usize; k];
        for (i, &l) in labels.iter().enumerate() {
            let mut row = sums.row_mut(l);
            row += &x.row(i);
            counts[l] += 1;
        }
        for (c, &count) in counts.iter().enumerate() {
            if count > 0 {
                let mean = &sums.row(c) / count as f32;
                centres.row_mut(c).assign(&mean);
            }
        }
    }
    labels
}

/// Squared Euclidean distance from each cell of a `width x height` grid to the nearest set
/// cell (infinite when none is set), exact: imageproc's transform (Felzenszwalb and
/// Huttenlocher's lower envelope of parabolas) on the grid as an image.
pub(crate) fn squared_distances(set: &[bool], width: usize, height: usize) -> Vec<f64> {
    let cells = set.iter().map(|&s| u8::from(s)).collect();
    let image =
        GrayImage::from_raw(width as u32, height as u32, cells).expect("one grid cell per pixel");
    euclidean_squared_distance_transform(&image).into_raw()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parabola_peak_points_to_the_larger_neighbour() {
        assert!((parabola_peak(Some(0.0), 1.0, Some(0.5)) - 1.0 / 6.0).abs() < 1e-6);
        assert!(parabola_peak(Some(0.5), 1.0, Some(0.0)) < 0.0);
        assert_eq!(parabola_peak(Some(0.2), 1.0, Some(0.2)), 0.0);
        assert_eq!(parabola_peak(None, 1.0, Some(0.9)), 0.0);
        // A flat or inverted neighbourhood is no peak: no shift.
        assert_eq!(parabola_peak(Some(1.0), 1.0, Some(1.0)), 0.0);
    }

    #[test]
    fn distances_are_euclidean() {
        let (w, h) = (7, 5);
        let mut set = vec![false; w * h];
        set[2 * w + 1] = true;
        let d = squared_distances(&set, w, h);
        for y in 0..h {
            for x in 0..w {
                let e = (x as f64 - 1.0).powi(2) + (y as f64 - 2.0).powi(2);
                assert_eq!(d[y * w + x], e, "({x}, {y})");
            }
        }
        assert!(
            squared_distances(&[false; 4], 2, 2)
                .iter()
                .all(|d| d.is_infinite())
        );
    }
}
