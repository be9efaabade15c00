//! The arm's recent poses by time, so a frame can be lifted with the pose the arm had when
//! the frame was captured rather than the newest one: on hardware the camera's latency
//! (exposure to delivery) is tens of milliseconds, over which a moving tool travels
//! millimetres.
//!
//! A fixed-capacity ring, filled once at construction: pushing and looking up never allocate.

use nalgebra::{Isometry3, Translation3};

/// One recorded pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped {
    /// When the pose was true, CLOCK_MONOTONIC nanoseconds.
    pub stamp_ns: u64,
    /// The pose.
    pub pose: Isometry3<f64>,
    /// The producer's sequence number of the sample it came from.
    pub seq: u64,
}

/// Where a lookup's answer came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lookup {
    /// Interpolated between the two recorded poses around the stamp (or one exactly at it).
    Interpolated {
        /// The pose at the stamp.
        pose: Isometry3<f64>,
        /// The sequence number of the later of the two samples (of the one at the stamp).
        seq: u64,
    },
    /// The stamp is after the newest pose but within the hold limit: the newest pose.
    Held(Stamped),
    /// The stamp is older than anything kept.
    TooOld,
    /// The stamp is newer than the newest pose by more than the hold limit, or nothing
    /// has been recorded.
    TooNew,
}

impl Lookup {
    /// The pose found, if any.
    pub fn pose(&self) -> Option<Isometry3<f64>> {
        match self {
            Lookup::Interpolated { pose, .. } => Some(*pose),
            Lookup::Held(s) => Some(s.pose),
            Lookup::TooOld | Lookup::TooNew => None,
        }
    }

    /// The sequence number of the sample the pose came from.
    pub fn seq(&self) -> Option<u64> {
        match self {
            Lookup::Interpolated { seq, .. } => Some(*seq),
            Lookup::Held(s) => Some(s.seq),
            Lookup::TooOld | Lookup::TooNew => None,
        }
    }
}

/// The last `capacity` poses, oldest first, with strictly increasing stamps.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    ring: Box<[Stamped]>,
    /// Index of the oldest entry.
    head: usize,
    len: usize,
    /// How long after the newest pose a stamp may lie and still get it.
    hold_ns: u64,
}

impl PoseHistory {
    /// Room for `capacity` poses (at least 2); a stamp up to `hold_ns` after the newest gets
    /// the newest (the pose published next has not arrived yet), one later gets none.
    pub fn new(capacity: usize, hold_ns: u64) -> Self {
        let empty = Stamped {
            stamp_ns: 0,
            pose: Isometry3::identity(),
            seq: 0,
        };
        Self {
            ring: vec![empty; capacity.max(2)].into_boxed_slice(),
            head: 0,
            len: 0,
            hold_ns,
        }
    }

    /// Poses kept.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is kept.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Forgets every pose (the producer restarted: its clock of poses starts over).
    pub fn clear(&mut self) {
        self.len = 0;
        self.head = 0;
    }

    fn get(&self, i: usize) -> &Stamped {
        &self.ring[(self.head + i) % self.ring.len()]
    }

    /// The newest pose.
    pub fn newest(&self) -> Option<&Stamped> {
        (self.len > 0).then(|| self.get(self.len - 1))
    }

    /// The oldest pose.
    pub fn oldest(&self) -> Option<&Stamped> {
        (self.len > 0).then(|| self.get(0))
    }

    /// Records `sample`, dropping the oldest when full. A sample not newer than the newest
    /// is ignored and `false` returned: interpolation needs increasing stamps.
    pub fn push(&mut self, sample: Stamped) -> bool {
        if self.newest().is_some_and(|n| sample.stamp_ns <= n.stamp_ns) {
            return false;
        }
        let cap = self.ring.len();
        if self.len == cap {
            self.ring[self.head] = sample;
            self.head = (self.head + 1) % cap;
        } else {
            self.ring[(self.head + self.len) % cap] = sample;
            self.len += 1;
        }
        true
    }

    /// The pose at `stamp_ns`: between two recorded poses, the translation interpolated
    /// linearly and the rotation along the shortest arc (what a tool moving smoothly between
    /// samples a few milliseconds apart does).
    pub fn at(&self, stamp_ns: u64) -> Lookup {
        let (Some(oldest), Some(newest)) = (self.oldest(), self.newest()) else {
            return Lookup::TooNew;
        };
        if stamp_ns >= newest.stamp_ns {
            return if stamp_ns - newest.stamp_ns <= self.hold_ns {
                Lookup::Held(*newest)
            } else {
                Lookup::TooNew
            };
        }
        if stamp_ns < oldest.stamp_ns {
            return Lookup::TooOld;
        }
        // The first entry later than the stamp; it exists (the newest is) and is not the
        // oldest (the stamp is at or after it).
        let (mut lo, mut hi) = (0, self.len - 1);
        while lo < hi {
            let mid = (lo + hi) / 2;
            if self.get(mid).stamp_ns > stamp_ns {
                hi = mid;
            } else {
                lo = mid + 1;
            }
        }
        let (a, b) = (self.get(lo - 1), self.get(lo));
        if a.stamp_ns == stamp_ns {
            return Lookup::Interpolated {
                pose: a.pose,
                seq: a.seq,
            };
        }
        let t = (stamp_ns - a.stamp_ns) as f64 / (b.stamp_ns - a.stamp_ns) as f64;
        Lookup::Interpolated {
            pose: interpolate(&a.pose, &b.pose, t),
            seq: b.seq,
        }
    }
}

/// The pose a fraction `t` (0..=1) of the way from `a` to `b`.
pub fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, t: f64) -> Isometry3<f64> {
    let translation = a.translation.vector.lerp(&b.translation.vector, t);
    // `try_slerp` has no answer for rotations half a turn apart, which two poses
    // milliseconds apart never are; the nearer end is then as good as any.
    let rotation = a
        .rotation
        .try_slerp(&b.rotation, t, 1e-12)
        .unwrap_or(if t < 0.5 { a.rotation } else { b.rotation });
    Isometry3::from_parts(Translation3::from(translation), rotation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{pose_error, pose_from_xyz_rpy_deg};

    fn at(x: f64, yaw_deg: f64) -> Isometry3<f64> {
        pose_from_xyz_rpy_deg([x, 0.0, 0.4], [180.0, 0.0, yaw_deg])
    }

    fn sample(stamp_ns: u64, x: f64, yaw_deg: f64) -> Stamped {
        Stamped {
            stamp_ns,
            pose: at(x, yaw_deg),
            seq: stamp_ns,
        }
    }

    #[test]
    fn a_stamp_between_two_poses_gets_the_pose_between_them() {
        let mut h = PoseHistory::new(8, 5);
        assert!(h.push(sample(100, 0.0, 0.0)));
        assert!(h.push(sample(200, 0.1, 10.0)));
        let Lookup::Interpolated { pose, seq } = h.at(125) else {
            panic!("{:?}", h.at(125))
        };
        let (lin, ang) = pose_error(&at(0.025, 2.5), &pose);
        assert!(lin.norm() < 1e-12 && ang.norm() < 1e-12, "{lin} {ang}");
        assert_eq!(seq, 200);
        assert_eq!(h.at(100).pose(), Some(at(0.0, 0.0)));
    }

    #[test]
    fn stamps_outside_the_history_are_told_apart() {
        let mut h = PoseHistory::new(8, 5);
        assert_eq!(h.at(0), Lookup::TooNew, "nothing recorded");
        h.push(sample(100, 0.0, 0.0));
        h.push(sample(200, 0.1, 0.0));
        assert_eq!(h.at(99), Lookup::TooOld);
        assert_eq!(h.at(205), Lookup::Held(sample(200, 0.1, 0.0)));
        assert_eq!(h.at(206), Lookup::TooNew);
    }

    #[test]
    fn a_full_ring_drops_the_oldest_and_keeps_order() {
        let mut h = PoseHistory::new(4, 0);
        for i in 1..=10u64 {
            assert!(h.push(sample(i * 10, i as f64, 0.0)));
        }
        assert_eq!(h.len(), 4);
        assert_eq!(h.oldest().unwrap().stamp_ns, 70);
        assert_eq!(h.at(69), Lookup::TooOld);
        let x = h.at(85).pose().unwrap().translation.x;
        assert!((x - 8.5).abs() < 1e-12, "{x}");
        // Out of order or repeated stamps are refused.
        assert!(!h.push(sample(100, 0.0, 0.0)));
        assert!(!h.push(sample(50, 0.0, 0.0)));
        h.clear();
        assert!(h.is_empty());
        assert!(h.push(sample(50, 0.0, 0.0)));
    }
}
