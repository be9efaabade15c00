//! VINN (Pari et al., "The Surprising Effectiveness of Representation Learning for Visual
//! Imitation"), the paper's nearest-neighbour baseline, on the same DINO image embedding
//! DINOBot retrieves by (`[perception] embedding`), so the two are compared on one
//! representation. Frames only meet frames of the same embedding kind (a
//! view without an object crop is embedded whole, in the demos and live alike).
//!
//! Memory: every demonstration's wrist frames, embedded along its trajectory at a fixed
//! interval; each frame keeps the *action* taken at that moment. The action is the
//! end-effector twist `[vx, vy, vz, wx, wy, wz]` (ee frame, as the arm executed it) plus the
//! gripper command, averaged over the interval that frame stands for, so a neighbour's
//! action is what the demonstrator did until its next frame. Why a twist: it is what the
//! controller takes, it is expressed in the tool frame (so it transfers across object
//! positions the way the demos were recorded), and DINOBot replays the same quantity.
//!
//! Demos end at the grasp: the simulated object is not carried, so the lift's views equal
//! the descent's and would contradict them (see `trials::lift_start`).
//!
//! Policy: embed the live frame, take the `k` nearest memory frames by Euclidean distance of
//! the L2-normalised embeddings, and act with their average weighted by `exp(-distance)`
//! (VINN's kernel), holding the action until the next query. VINN looks at frames, not at
//! time: it has no notion of where in a demo it is.

use shm_types::EmbeddingKind;

/// One remembered frame.
#[derive(Debug, Clone)]
pub struct Frame {
    /// L2-normalised embedding.
    pub embedding: Vec<f32>,
    /// What it embeds.
    pub kind: EmbeddingKind,
    /// EE twist the demonstrator executed after this frame.
    pub twist: [f64; 6],
    /// Gripper command after this frame (0 open, 1 closed).
    pub gripper: f32,
}

/// The action VINN chose, and how far its nearest neighbour was.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Action {
    /// Weighted average twist.
    pub twist: [f64; 6],
    /// Weighted average gripper command.
    pub gripper: f32,
    /// Distance to the nearest neighbour.
    pub nearest: f64,
}

/// The nearest-neighbour memory.
#[derive(Debug, Clone, Default)]
pub struct Vinn {
    frames: Vec<Frame>,
}

fn distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let d = f64::from(*x) - f64::from(*y);
            d * d
        })
        .sum::<f64>()
        .sqrt()
}

impl Vinn {
    /// An empty memory.
    pub fn new() -> Self {
        Self::default()
    }

    /// Remembers a frame (frames with a different embedding size than the first are refused).
    pub fn push(&mut self, frame: Frame) -> bool {
        let fits = self
            .frames
            .first()
            .is_none_or(|f| f.embedding.len() == frame.embedding.len());
        let finite = frame.embedding.iter().all(|v| v.is_finite())
            && frame.twist.iter().all(|v| v.is_finite())
            && frame.gripper.is_finite();
        if fits && finite && !frame.embedding.is_empty() {
            self.frames.push(frame);
        }
        fits && finite
    }

    /// Remembered frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether nothing is remembered.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The action for a live embedding of `kind` from its `k` nearest frames of that kind;
    /// `None` when there are none, `k` is 0 or the embedding does not fit (the arm then gets
    /// zero velocity).
    pub fn act(&self, live: &[f32], kind: EmbeddingKind, k: usize) -> Option<Action> {
        if k == 0 || live.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let mut near: Vec<(f64, &Frame)> = self
            .frames
            .iter()
            .filter(|f| f.kind == kind && f.embedding.len() == live.len())
            .map(|f| (distance(live, &f.embedding), f))
            .collect();
        if near.is_empty() {
            return None;
        }
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        near.truncate(k);
        let nearest = near[0].0;
        // exp(-d) relative to the nearest: the same weights, without underflow.
        let weights: Vec<f64> = near.iter().map(|(d, _)| (nearest - d).exp()).collect();
        let total: f64 = weights.iter().sum();
        let mut twist = [0.0; 6];
        let mut gripper = 0.0;
        for (w, (_, f)) in weights.iter().zip(&near) {
            for (t, v) in twist.iter_mut().zip(f.twist) {
                *t += w * v / total;
            }
            gripper += w * f64::from(f.gripper) / total;
        }
        Some(Action {
            twist,
            gripper: gripper as f32,
            nearest,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CROP: EmbeddingKind = EmbeddingKind::ObjectCrop;

    fn frame(e: [f32; 2], vx: f64, g: f32) -> Frame {
        Frame {
            embedding: e.to_vec(),
            kind: CROP,
            twist: [vx, 0.0, 0.0, 0.0, 0.0, 0.0],
            gripper: g,
        }
    }

    #[test]
    fn weights_are_exp_minus_distance_over_the_k_nearest() {
        let mut v = Vinn::new();
        v.push(frame([1.0, 0.0], 1.0, 0.0));
        v.push(frame([0.0, 1.0], 3.0, 1.0));
        v.push(frame([-1.0, 0.0], 100.0, 1.0));
        let live = [1.0f32, 0.0];
        // k = 1: the nearest alone.
        let a = v.act(&live, CROP, 1).unwrap();
        assert_eq!(a.twist[0], 1.0);
        assert_eq!(a.nearest, 0.0);
        // k = 2: distances 0 and sqrt(2); weights 1 and exp(-sqrt 2).
        let a = v.act(&live, CROP, 2).unwrap();
        let w = (-(2f64).sqrt()).exp();
        let want = (1.0 + 3.0 * w) / (1.0 + w);
        assert!(
            (a.twist[0] - want).abs() < 1e-12,
            "{} vs {want}",
            a.twist[0]
        );
        assert!((f64::from(a.gripper) - w / (1.0 + w)).abs() < 1e-6);
        // The far frame only enters at k = 3, with weight exp(-2).
        let a3 = v.act(&live, CROP, 3).unwrap();
        let w2 = (-2f64).exp();
        let want3 = (1.0 + 3.0 * w + 100.0 * w2) / (1.0 + w + w2);
        assert!(
            (a3.twist[0] - want3).abs() < 1e-12,
            "{} vs {want3}",
            a3.twist[0]
        );
        // k larger than the memory is the whole memory.
        assert_eq!(v.act(&live, CROP, 50), v.act(&live, CROP, 3));
    }

    #[test]
    fn no_action_without_a_usable_neighbour() {
        let mut v = Vinn::new();
        assert_eq!(v.act(&[1.0, 0.0], CROP, 3), None);
        assert!(v.push(frame([1.0, 0.0], 1.0, 0.0)));
        assert!(!v.push(Frame {
            embedding: vec![1.0, 0.0, 0.0],
            kind: CROP,
            twist: [0.0; 6],
            gripper: 0.0
        }));
        assert!(!v.push(frame([f32::NAN, 0.0], 1.0, 0.0)));
        assert_eq!(v.len(), 1);
        assert_eq!(v.act(&[1.0, 0.0, 0.0], CROP, 3), None);
        assert_eq!(v.act(&[f32::NAN, 0.0], CROP, 3), None);
        assert_eq!(v.act(&[1.0, 0.0], CROP, 0), None);
        // A whole-frame embedding never meets crop embeddings.
        assert_eq!(v.act(&[1.0, 0.0], EmbeddingKind::Whole, 3), None);
    }
}
