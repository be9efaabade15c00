//! The `/tf` tree as far as the `ros2` backend needs it: the latest transform of every link,
//! and the chain from the base frame to the tool (a real arm's driver publishes one link per
//! joint, `robot_state_publisher` style, and the fixed ones on `/tf_static`).

use nalgebra::Isometry3;
use std::collections::HashMap;

/// The longest chain followed: more links than any arm has, so a cycle in a broken tree
/// ends the walk instead of spinning.
const MAX_LINKS: usize = 64;

#[derive(Debug, Clone)]
struct Link {
    parent: String,
    parent_from_child: Isometry3<f64>,
    /// When it was true, ns on the publisher's clock; `None` for static links.
    stamp_ns: Option<u64>,
}

/// The newest transform of each child frame.
#[derive(Debug, Default)]
pub struct TfTree {
    links: HashMap<String, Link>,
}

impl TfTree {
    /// Records `parent_from_child`, true at `stamp_ns` (`None`: static).
    pub fn set(
        &mut self,
        parent: &str,
        child: &str,
        parent_from_child: Isometry3<f64>,
        stamp_ns: Option<u64>,
    ) {
        self.links.insert(
            child.to_string(),
            Link {
                parent: parent.to_string(),
                parent_from_child,
                stamp_ns,
            },
        );
    }

    /// `base_from_tool` through the chain of parents from `tool` up to `base`, with the
    /// oldest stamp of its moving links (the chain is only as new as that); `None` when
    /// `tool` does not hang below `base`. An all-static chain has no stamp.
    pub fn lookup(&self, base: &str, tool: &str) -> Option<(Isometry3<f64>, Option<u64>)> {
        let mut frame = tool;
        let mut base_from_tool = Isometry3::identity();
        let mut oldest: Option<u64> = None;
        for _ in 0..MAX_LINKS {
            if frame == base {
                return Some((base_from_tool, oldest));
            }
            let link = self.links.get(frame)?;
            base_from_tool = link.parent_from_child * base_from_tool;
            if let Some(t) = link.stamp_ns {
                oldest = Some(oldest.map_or(t, |o| o.min(t)));
            }
            frame = &link.parent;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn a_chain_of_links_composes_from_the_base_down_and_keeps_the_oldest_stamp() {
        let mut tf = TfTree::default();
        let turn = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        tf.set(
            "base_link",
            "shoulder",
            Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.3), turn),
            Some(200),
        );
        tf.set(
            "shoulder",
            "flange",
            Isometry3::translation(0.5, 0.0, 0.0),
            Some(100),
        );
        tf.set(
            "flange",
            "tool0",
            Isometry3::translation(0.0, 0.0, 0.1),
            None,
        );
        let (pose, stamp) = tf.lookup("base_link", "tool0").unwrap();
        // The shoulder's quarter turn carries the arm's 0.5 m along base y.
        let p = pose.translation.vector;
        assert!(
            (p - nalgebra::Vector3::new(0.0, 0.5, 0.4)).norm() < 1e-12,
            "{p}"
        );
        assert_eq!(stamp, Some(100));
        assert!(tf.lookup("base_link", "camera").is_none(), "unknown frame");
        assert!(tf.lookup("world", "tool0").is_none(), "not below that base");
        let (_, stamp) = tf.lookup("shoulder", "tool0").unwrap();
        assert_eq!(stamp, Some(100));
        assert_eq!(tf.lookup("flange", "tool0").unwrap().1, None, "static only");
    }

    #[test]
    fn a_cycle_in_a_broken_tree_ends_the_walk() {
        let mut tf = TfTree::default();
        tf.set("a", "b", Isometry3::identity(), Some(1));
        tf.set("b", "a", Isometry3::identity(), Some(1));
        assert!(tf.lookup("base_link", "a").is_none());
    }
}
