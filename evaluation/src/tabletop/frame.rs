//! The objects' own frames, the ground truth of the protocol.
//!
//! A card's pose is its image's centre and the image's axes; the object drawn on it may sit
//! off that centre and lean (`pear_01` leans about 23° right, `green_pear_01` 33° left). A grasp
//! judged in card frames would call a correct alignment onto another pear wrong by that lean.
//! So every object's frame is its footprint's centroid (alpha > 0.5, measured from the image)
//! turned by the bench file's `upright_deg` (the drawn object's up against the image's up).
//! For the same object both offsets cancel: same-object judgements are unchanged.
//!
//! `upright_deg` follows a stated rule per class, measured from the image (the tests check
//! the file against it): a pear's up is its footprint's major axis; a mug's is turned so that
//! the handle's opening lies to its right; an apple's is its body's mirror axis, pointed at
//! its stem (`perception_proc::cues::mirror`).

use nalgebra::{Isometry3, Vector3};
use sim::scene::SceneObject;

/// Rig pose of the drawn object on card `obj`: at its footprint centroid on the top face,
/// turned by `upright_deg` from the card's yaw. The card's own pose when it has no footprint.
pub fn object_frame(obj: &SceneObject, upright_deg: f64) -> Isometry3<f64> {
    let [x, y] = obj.footprint_centroid().unwrap_or([obj.x, obj.y]);
    Isometry3::new(
        Vector3::new(x, y, obj.height),
        Vector3::z() * (obj.yaw + upright_deg.to_radians()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use perception_proc::silhouette::Silhouette;

    // The rules the bench file's `upright_deg` follow, measured from the images.

    /// Major axis of the footprint in the world, degrees from world x in [0, 180), and the
    /// ratio of its principal standard deviations (1: round, so no axis to speak of). None
    /// without a footprint.
    fn footprint_axis(obj: &SceneObject) -> Option<(f64, f64)> {
        let (w, h) = (obj.texture.width(), obj.texture.height());
        let (mut n, mut sx, mut sy, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for ty in 0..h {
            for tx in 0..w {
                if obj.texture.alpha_at(tx, ty) > 0.5 {
                    let [x, y] = obj.texel_to_world(tx as f64 + 0.5, ty as f64 + 0.5);
                    n += 1.0;
                    sx += x;
                    sy += y;
                    sxx += x * x;
                    syy += y * y;
                    sxy += x * y;
                }
            }
        }
        if n < 3.0 {
            return None;
        }
        let (mx, my) = (sx / n, sy / n);
        let (vxx, vyy, vxy) = (sxx / n - mx * mx, syy / n - my * my, sxy / n - mx * my);
        let angle = 0.5 * (2.0 * vxy).atan2(vxx - vyy);
        let half_trace = (vxx + vyy) / 2.0;
        let spread = (half_trace * half_trace - (vxx * vyy - vxy * vxy))
            .max(0.0)
            .sqrt();
        let ratio = ((half_trace + spread) / (half_trace - spread).max(1e-12)).sqrt();
        Some((angle.to_degrees().rem_euclid(180.0), ratio))
    }

    /// Direction from the footprint's centroid to its handle's opening (`perception_proc::cues::
    /// opening::handle` on the alpha > 0.5 texels), degrees from world x in (-180, 180]. None
    /// without such an opening.
    fn footprint_handle(obj: &SceneObject) -> Option<f64> {
        let opening = perception_proc::cues::opening::handle(&texels(obj))?;
        let [x, y] = obj.texel_to_world(opening.centre.0 + 0.5, opening.centre.1 + 0.5);
        let [cx, cy] = obj.footprint_centroid()?;
        Some((y - cy).atan2(x - cx).to_degrees())
    }

    /// The footprint's mirror axis, pointed at its protrusions (`perception_proc::cues::mirror::
    /// mirror_axis` on the alpha > 0.5 texels), degrees from world x in (-180, 180]. None
    /// without one.
    fn footprint_mirror(obj: &SceneObject) -> Option<f64> {
        let axis = perception_proc::cues::mirror::mirror_axis(&texels(obj))?;
        let (c, d) = (axis.centre, axis.direction);
        let [x0, y0] = obj.texel_to_world(c.0 + 0.5, c.1 + 0.5);
        let [x1, y1] = obj.texel_to_world(c.0 + 0.5 + d.0, c.1 + 0.5 + d.1);
        Some((y1 - y0).atan2(x1 - x0).to_degrees())
    }

    /// The card's alpha > 0.5 texels.
    fn texels(obj: &SceneObject) -> Silhouette {
        let (w, h) = (obj.texture.width(), obj.texture.height());
        Silhouette {
            width: w,
            height: h,
            object: (0..w * h)
                .map(|i| obj.texture.alpha_at(i % w, i / w) > 0.5)
                .collect(),
        }
    }
    use crate::tabletop::BenchObjects;
    use sim::Scene;
    use std::path::Path;

    fn repo() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
    }

    /// The bench file's objects as scene cards at yaw `yaw_deg`, in file order.
    fn cards(yaw_deg: f64) -> Vec<(crate::tabletop::BenchObject, SceneObject)> {
        let bench = BenchObjects::load(&repo().join("bench/tabletop_objects.toml")).unwrap();
        let scene_path = repo().join("scenes/tabletop.toml");
        let mut table: toml::Table =
            toml::from_str(&std::fs::read_to_string(&scene_path).unwrap()).unwrap();
        let objects: Vec<toml::Value> = bench
            .objects
            .iter()
            .map(|o| {
                let text = format!(
                    "class = {:?}\nimage = {:?}\nwidth = {}\nheight = {}\n\
                     pose = {{ x = 0.1, y = -0.05, yaw_deg = {yaw_deg} }}",
                    o.class, o.image, o.width, o.height
                );
                toml::Value::Table(toml::from_str(&text).unwrap())
            })
            .collect();
        table.insert("object".into(), toml::Value::Array(objects));
        let scene = Scene::from_toml(&toml::to_string(&table).unwrap(), &scene_path).unwrap();
        bench.objects.into_iter().zip(scene.objects).collect()
    }

    /// Each elongated drawing's annotated up is its footprint's major axis (within 1°), and
    /// the frame turns with the card: the annotation is a measurement, not a fudge.
    #[test]
    fn annotated_uprights_are_the_footprints_axes() {
        let mut elongated = 0;
        for yaw in [0.0, 30.0] {
            for (o, card) in cards(yaw) {
                let (axis, ratio) = footprint_axis(&card).unwrap();
                if ratio < 1.2 || o.class != "pear" {
                    continue;
                }
                elongated += 1;
                let want = (90.0 + o.upright_deg + yaw).rem_euclid(180.0);
                let off = (axis - want + 90.0).rem_euclid(180.0) - 90.0;
                assert!(off.abs() < 1.0, "{}: axis {axis:.1} vs {want:.1}", o.name());
                let f = object_frame(&card, o.upright_deg);
                let turned = f.rotation.euler_angles().2.to_degrees();
                let d = (turned - (yaw + o.upright_deg) + 180.0).rem_euclid(360.0) - 180.0;
                assert!(d.abs() < 1e-9, "{}", o.name());
            }
        }
        assert!(elongated >= 6, "the pears should all be elongated");
    }

    /// Each mug's annotated up puts its handle's opening to its right (within 1.5°); the
    /// other drawings enclose no opening of a handle's size, and the frame turns with the card.
    #[test]
    fn annotated_uprights_of_mugs_put_their_handles_right() {
        let mut mugs = 0;
        for yaw in [0.0, 30.0] {
            for (o, card) in cards(yaw) {
                let handle = footprint_handle(&card);
                if o.class != "mug" {
                    assert_eq!(handle, None, "{}", o.name());
                    continue;
                }
                mugs += 1;
                let handle = handle.unwrap_or_else(|| panic!("{} has no handle", o.name()));
                let off = (handle - (o.upright_deg + yaw) + 180.0).rem_euclid(360.0) - 180.0;
                assert!(off.abs() < 1.5, "{}: handle at {handle:.1}°", o.name());
            }
        }
        assert_eq!(mugs, 6, "three mugs, two yaws");
    }

    /// Each apple's annotated up is its body's mirror axis, pointed at its stem (within 1°),
    /// and the frame turns with the card.
    #[test]
    fn annotated_uprights_of_apples_are_their_mirror_axes() {
        let mut apples = 0;
        for yaw in [0.0, 30.0] {
            for (o, card) in cards(yaw) {
                let axis = footprint_mirror(&card);
                if o.class != "apple" {
                    continue;
                }
                apples += 1;
                let axis = axis.unwrap_or_else(|| panic!("{} has no mirror axis", o.name()));
                let off = (axis - (90.0 + o.upright_deg + yaw) + 180.0).rem_euclid(360.0) - 180.0;
                assert!(off.abs() < 1.0, "{}: axis at {axis:.1}°", o.name());
            }
        }
        assert_eq!(apples, 6, "three apples, two yaws");
    }

    /// The frame sits on the footprint's centroid, which for pear_01 is off the card centre.
    #[test]
    fn frame_origin_is_the_footprint_centroid() {
        for (o, card) in cards(20.0) {
            let f = object_frame(&card, o.upright_deg);
            let c = card.footprint_centroid().unwrap();
            assert!((f.translation.x - c[0]).abs() < 1e-12, "{}", o.name());
            assert!((f.translation.y - c[1]).abs() < 1e-12, "{}", o.name());
            assert_eq!(f.translation.z, card.height);
        }
    }
}
