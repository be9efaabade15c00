//! Retrieval: rank a task's demonstrations by the cosine similarity of their bottleneck CLS
//! embedding to the live frame's.

use crate::memory::Demo;

/// A demo and its similarity to the live frame.
#[derive(Debug, Clone)]
pub struct Ranked {
    /// The demo.
    pub demo: Demo,
    /// Cosine similarity of the CLS embeddings, in [-1, 1].
    pub score: f32,
}

/// Cosine similarity; 0 for mismatched lengths or zero vectors (never NaN).
pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    if a.len() != b.len() || a.is_empty() {
        return 0.0;
    }
    let (mut ab, mut aa, mut bb) = (0f64, 0f64, 0f64);
    for (x, y) in a.iter().zip(b) {
        ab += f64::from(*x) * f64::from(*y);
        aa += f64::from(*x) * f64::from(*x);
        bb += f64::from(*y) * f64::from(*y);
    }
    if aa <= 0.0 || bb <= 0.0 || !ab.is_finite() {
        return 0.0;
    }
    (ab / (aa.sqrt() * bb.sqrt())) as f32
}

/// The demos ranked best first. Each comes with its embedding; demos of another task must
/// already have been filtered out by the caller.
pub fn rank(live: &[f32], demos: Vec<(Demo, Vec<f32>)>) -> Vec<Ranked> {
    let mut ranked: Vec<Ranked> = demos
        .into_iter()
        .map(|(demo, e)| Ranked {
            score: cosine(live, &e),
            demo,
        })
        .collect();
    ranked.sort_by(|a, b| b.score.total_cmp(&a.score));
    ranked
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::memory::DemoMeta;

    fn demo(id: &str) -> Demo {
        Demo {
            dir: id.into(),
            meta: DemoMeta {
                format_version: crate::memory::FORMAT_VERSION,
                id: id.into(),
                task: "grasp".into(),
                object_class: None,
                created_unix_s: 0,
                control_rate_hz: 500.0,
                image_size: [1, 1],
                intrinsics: [1.0; 4],
                samples: 1,
                duration_s: 0.0,
            },
        }
    }

    #[test]
    fn cosine_is_safe_and_correct() {
        assert!((cosine(&[1.0, 0.0], &[1.0, 0.0]) - 1.0).abs() < 1e-6);
        assert!(cosine(&[1.0, 0.0], &[0.0, 1.0]).abs() < 1e-6);
        assert_eq!(cosine(&[0.0, 0.0], &[1.0, 0.0]), 0.0);
        assert_eq!(cosine(&[1.0], &[1.0, 0.0]), 0.0);
        assert_eq!(cosine(&[f32::NAN, 1.0], &[1.0, 1.0]), 0.0);
    }

    #[test]
    fn best_first() {
        let live = [1.0, 0.2, 0.0];
        let ranked = rank(
            &live,
            vec![
                (demo("far"), vec![0.0, 0.0, 1.0]),
                (demo("near"), vec![1.0, 0.25, 0.0]),
                (demo("mid"), vec![0.5, 0.5, 0.2]),
            ],
        );
        let ids: Vec<_> = ranked.iter().map(|r| r.demo.meta.id.as_str()).collect();
        assert_eq!(ids, ["near", "mid", "far"]);
    }
}
