//! Crop-only frames: after a refined estimate the next frames may image only the
//! bottleneck crop's window, carrying the last whole frame's support plane along with the
//! camera's motion (`CropFollow`).

use crate::align::Alignment;
use crate::geometry::{Plane, RgbdView};
use crate::model::Features;
use crate::view::{self, AlignConfig, PreparedView};
use nalgebra::Isometry3;

/// Frames in a row that may image only the crop before a whole frame is imaged again: the
/// support plane is carried along by the camera's motion meanwhile, and a whole frame
/// re-finds it (and its coarse estimate rechecks that the object is where the crop looks).
pub const CROP_FOLLOW_FRAMES: u32 = 4;
/// A crop-only frame may follow a refined estimate that still turns the object by up to this,
/// degrees. Wider than the refinement's own gate
/// ([`crate::pipeline::RefineConfig::below_deg`]), which judges a coarse estimate blind to
/// most of the turn; the refined estimate has measured this one, and a turn about the object
/// keeps it inside its crop.
pub const CROP_FOLLOW_MAX_TURN_DEG: f64 = 30.0;

/// After a refined estimate the arm is close, so the next frame may skip the whole-frame
/// pass and image only the bottleneck crop's window (the refinement's own view): one model
/// run less per step. Whole frames resume when that fails or after [`CROP_FOLLOW_FRAMES`].
#[derive(Debug, Clone)]
pub(crate) struct CropFollow {
    /// The goal it follows: its crop's CLS (the same cached features give the same values).
    pub(crate) goal_cls: Vec<f32>,
    /// The last whole-frame live view, whose support plane the crop stage reuses...
    pub(crate) whole: PreparedView,
    /// ...and the camera pose it was seen from (world from camera).
    pub(crate) whole_from: Isometry3<f64>,
    /// The last refined estimate...
    pub(crate) last: Alignment,
    /// ...and the camera pose of its frame.
    pub(crate) last_from: Isometry3<f64>,
    /// Crop-only frames since the last whole frame.
    pub(crate) frames: u32,
}

impl CropFollow {
    /// What a whole frame leaves when its estimate `a` is refined against the bottleneck's
    /// crop `fine`: the live view prepared from the frame's `features` (for its support
    /// plane), the estimate and the camera pose.
    pub(crate) fn after_whole_frame(
        fine: Option<&PreparedView>,
        features: Features,
        live: &RgbdView<'_>,
        seen_from: &Isometry3<f64>,
        a: &Alignment,
        cfg: &AlignConfig,
    ) -> Option<Self> {
        let fine = fine.filter(|_| a.stage >= 1)?;
        let whole = view::prepare_view(features, live, Some(seen_from), cfg, "live").ok()?;
        whole.plane?;
        Some(Self {
            goal_cls: fine.features.cls.clone(),
            whole,
            whole_from: *seen_from,
            last: a.clone(),
            last_from: *seen_from,
            frames: 0,
        })
    }

    /// The remaining motion the last estimate predicts for a camera now at `now` (object
    /// centre metres, radians), as [`Alignment::motion_size`] measures it.
    pub(crate) fn predicted_motion(&self, now: &Isometry3<f64>) -> (f64, f64) {
        let mut predicted = self.last.clone();
        predicted.camera_delta = now.inverse() * self.last_from * self.last.camera_delta;
        predicted.motion_size()
    }

    /// The last whole-frame view as seen from a camera now at `now`: its support plane and
    /// the vertical carried into this camera's frame.
    pub(crate) fn whole_view_from(&self, now: &Isometry3<f64>) -> PreparedView {
        let mut view = self.whole.clone();
        let now_from_then = now.inverse() * self.whole_from;
        view.plane = view.plane.map(|p| carry_plane(&p, &now_from_then));
        view.vertical = now.rotation.inverse() * nalgebra::Vector3::z_axis();
        view
    }
}

/// `plane` of one camera frame in another, `now_from_then` mapping the first's points
/// into the second's.
fn carry_plane(plane: &Plane, now_from_then: &Isometry3<f64>) -> Plane {
    // n.p + d = 0 in the old frame and p_old = R^T (p_now - t).
    let normal = now_from_then.rotation * plane.normal;
    let d = plane.d - normal.dot(&now_from_then.translation.vector);
    Plane { normal, d }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_carried_plane_keeps_the_heights_of_world_points() {
        use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
        // A table 0.45 m below a camera looking down, seen again after a move and a turn.
        let looking_down = |x: f64, y: f64, z: f64, yaw: f64| {
            Isometry3::from_parts(
                Translation3::new(x, y, z),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
                    * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            )
        };
        let then = looking_down(0.0, 0.0, 0.45, 0.0);
        let now = looking_down(0.03, -0.02, 0.40, 0.3);
        let table = Plane {
            normal: -Vector3::z_axis(),
            d: 0.45,
        };
        let carried = carry_plane(&table, &(now.inverse() * then));
        for world in [Point3::new(0.1, 0.0, 0.0), Point3::new(-0.05, 0.2, 0.03)] {
            let h_then = table.height(&(then.inverse() * world));
            let h_now = carried.height(&(now.inverse() * world));
            assert!((h_then - world.z).abs() < 1e-12, "{h_then}");
            assert!((h_now - world.z).abs() < 1e-12, "{h_now}");
        }
    }
}
