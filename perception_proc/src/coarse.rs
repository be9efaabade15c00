//! Coarse matching and fit of two prepared views: best-buddy pairs over their foreground,
//! the diverse subset, 3D lifting (below the patch grid where the similarity peaks) and the
//! RANSAC rigid fit. Its result ([`CoarseFit`]) becomes a stage-0 or stage-1
//! [`crate::align::Alignment`]; the refinement stages build on that.

use crate::matching::{self, PatchPair};
use crate::numeric::parabola_peak;
use crate::rigid::{self, RansacParams};
use crate::view::{AlignConfig, AlignError, PreparedView};
use nalgebra::{Isometry3, Point3};
use rand::SeedableRng;
use rand::rngs::StdRng;

/// Cells of a log-binned descriptor (the patch's own cell is number 4).
const LOG_BINNED_CELLS: usize = 17;

/// A matched pair that entered the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitPair {
    /// The patch pair.
    pub pair: PatchPair,
    /// Bottleneck point.
    pub bottleneck: Point3<f64>,
    /// Live point.
    pub live: Point3<f64>,
    /// Whether RANSAC kept it.
    pub inlier: bool,
}

/// The rigid fit of two views' patch matches.
#[derive(Debug, Clone, PartialEq)]
pub struct CoarseFit {
    /// Pose of the bottleneck camera in the live camera frame (`P_live = T * P_bottleneck`).
    pub camera_delta: Isometry3<f64>,
    /// Mean 3D distance of the inlier pairs after the fit, metres.
    pub residual_m: f64,
    /// Inlier count.
    pub inliers: usize,
    /// Best-buddy pairs before the diversity selection.
    pub candidates: usize,
    /// The pairs that entered the fit.
    pub pairs: Vec<FitPair>,
    /// RANSAC threshold used, metres.
    pub threshold_m: f64,
}

/// Correspondences between two views: the best buddies and the diverse subset kept.
#[derive(Debug, Clone, PartialEq)]
pub struct Matches {
    /// Best-buddy pairs before the selection.
    pub candidates: usize,
    /// The selected pairs (both patches have a 3D point).
    pub chosen: Vec<PatchPair>,
}

/// Best buddies over the foreground patches, then the diversity selection down to K.
pub fn correspond(
    bottleneck: &PreparedView,
    live: &PreparedView,
    cfg: &AlignConfig,
) -> Result<Matches, AlignError> {
    let need = cfg.min_inliers.max(3);
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let candidates = matching::best_buddies(
        &bottleneck.features,
        &bottleneck.mask,
        &live.features,
        &live.mask,
    );
    if candidates.len() < need {
        return Err(AlignError::TooFewMatches {
            found: candidates.len(),
            need,
        });
    }
    let dim = bottleneck.features.dim;
    let part = if cfg.log_binned {
        let raw = dim / LOG_BINNED_CELLS;
        4 * raw..5 * raw
    } else {
        0..dim
    };
    let chosen = matching::diverse(
        &candidates,
        &bottleneck.features,
        &live.features,
        cfg.pairs,
        part,
        &mut rng,
    );
    // The masks only admit patches with a point; the filter keeps that promise explicit.
    let chosen = chosen
        .into_iter()
        .filter(|p| bottleneck.points[p.a].is_some() && live.points[p.b].is_some())
        .collect();
    Ok(Matches {
        candidates: candidates.len(),
        chosen,
    })
}

/// Lifts the chosen pairs to 3D and fits `P_live = T * P_bottleneck` robustly.
pub fn fit(
    bottleneck: &PreparedView,
    live: &PreparedView,
    matches: &Matches,
    cfg: &AlignConfig,
) -> Result<CoarseFit, AlignError> {
    let need = cfg.min_inliers.max(3);
    let mut rng = StdRng::seed_from_u64(cfg.seed ^ 0x9e37_79b9);
    let (src, dst): (Vec<Point3<f64>>, Vec<Point3<f64>>) = matches
        .chosen
        .iter()
        .filter_map(|p| {
            let live_point = if cfg.subpatch {
                refined_point(bottleneck, live, p, cfg.depth_window).or(live.points[p.b])
            } else {
                live.points[p.b]
            };
            Some((bottleneck.points[p.a]?, live_point?))
        })
        .unzip();
    let threshold_m = cfg
        .ransac_threshold_m
        .unwrap_or(cfg.ransac_threshold_patches * live.patch_footprint_m);
    let params = RansacParams {
        threshold_m,
        iterations: cfg.ransac_iterations,
        min_inliers: need,
    };
    let fit = rigid::ransac(&src, &dst, cfg.dof, &live.vertical, &params, &mut rng)?;
    let pairs = matches
        .chosen
        .iter()
        .zip(src.iter().zip(&dst))
        .zip(&fit.inliers)
        .map(|((pair, (s, d)), &inlier)| FitPair {
            pair: *pair,
            bottleneck: *s,
            live: *d,
            inlier,
        })
        .collect();
    Ok(CoarseFit {
        camera_delta: fit.transform,
        residual_m: fit.residual_m,
        inliers: fit.inlier_count(),
        candidates: matches.candidates,
        pairs,
        threshold_m,
    })
}

/// The live point where the bottleneck patch's descriptor peaks, below the patch grid.
fn refined_point(
    bottleneck: &PreparedView,
    live: &PreparedView,
    pair: &PatchPair,
    window: usize,
) -> Option<Point3<f64>> {
    let f = &live.features;
    let g = f.grid as i64;
    let d = bottleneck.features.descriptor(pair.a);
    let sim = |r: i64, c: i64| -> Option<f32> {
        (r >= 0 && c >= 0 && r < g && c < g).then(|| {
            let e = f.descriptor((r * g + c) as usize);
            d.iter().zip(e).map(|(x, y)| x * y).sum()
        })
    };
    let (r, c) = ((pair.b / f.grid) as i64, (pair.b % f.grid) as i64);
    let centre = sim(r, c)?;
    let dr = parabola_peak(sim(r - 1, c), centre, sim(r + 1, c));
    let dc = parabola_peak(sim(r, c - 1), centre, sim(r, c + 1));
    let (u, v) = f.map.patch_point(r as f64 + dr, c as f64 + dc);
    live.depth.point_near(u, v, window)
}
