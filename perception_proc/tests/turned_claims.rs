//! The estimates a servo could end on, where yaw is hardest to read: smooth, nearly round
//! objects (dev split) turned on the spot by 10-45 degrees, nothing else moving (real ONNX
//! Runtime, rendered pairs). The feature stages read much of such a turn as none (the
//! dense stage an orange turned 15 degrees as 3.5, confidence 0.88); the photometric stage
//! started there drifts past its limit, and that contradiction holds the estimate's
//! confidence under the claim gate (`align::CONTRADICTED_CONFIDENCE`). So whatever the
//! pipeline returns is either near the truth or too unsure to be converged on.

mod common;

use common::perception;
use evaluation::scenario::{self, Motion};
use perception_proc::pipeline::view_of;

/// `control.servo.converge_min_stage` and `converge_min_confidence` (control's defaults):
/// what an estimate needs for the servo to end on it.
const CLAIMABLE: (u32, f32) = (1, 0.9);

const ROUND: [(&str, f64); 4] = [
    ("food/fruit/an_apple_01.png", 0.12),
    ("food/fruit/orange.png", 0.102),
    ("food/fruit/orange_dave_pena_01.png", 0.066),
    ("food/fruit/strawberry_01.png", 0.099),
];

#[test]
fn a_turned_round_object_is_never_claimed_at_the_wrong_yaw() {
    let mut p = perception();
    let (mut claimable, mut contradicted) = (0, 0);
    for (image, width) in ROUND {
        for yaw_deg in [10.0, 23.0, 45.0] {
            let motion = Motion {
                dx: 0.0,
                dy: 0.0,
                yaw_deg,
            };
            let t = scenario::trial(image, image, width, (0.0, 0.0, 0.0), motion).unwrap();
            let b = p.bottleneck_from_image(t.bottleneck.clone()).unwrap();
            p.forget();
            let live = t.live.world_from_camera;
            let Ok(a) = p.step(Some(&b), &view_of(&t.live), live.as_ref()).alignment else {
                continue;
            };
            let (te, re) = scenario::errors(&a.camera_delta, &t.truth, &t.object_in_bottleneck);
            let sure = a.stage >= CLAIMABLE.0 && a.confidence() >= CLAIMABLE.1;
            eprintln!(
                "{image} turned {yaw_deg}: stage {}, confidence {:.3}, {:.1} mm / {re:.1} deg \
                 off, photometric moved {:?} px",
                a.stage,
                a.confidence(),
                te * 1e3,
                a.contradicted_px
            );
            claimable += usize::from(sure);
            // The pixels' own fit moving far off a wrong pose is what keeps its confidence down.
            contradicted += usize::from(re > 5.0 && a.contradicted_px.is_some());
            assert!(
                !sure || re < 5.0,
                "{image} turned {yaw_deg}: claimable {re:.1} deg off"
            );
        }
    }
    // Most are read right: the test is not passed by the pipeline giving up.
    assert!(claimable >= 5, "{claimable} claimable estimates");
    assert!(
        contradicted >= 3,
        "{contradicted} wrong estimates contradicted"
    );
}
