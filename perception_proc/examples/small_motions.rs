//! Small motions (where the patch grid's dead zone bites): what the coarse stage and the
//! refined (crop) stage return, with the true motion, on rendered pairs.
//! `cargo run --release -p perception_proc --example small_motions [same|other]`

use evaluation::scenario::{self, Motion};
use perception_proc::model::DinoOptions;
use perception_proc::pipeline::{Perception, view_of};
use perception_proc::view::AlignConfig;

fn main() -> anyhow::Result<()> {
    let same = std::env::args().nth(1).as_deref() != Some("other");
    let mut p = Perception::new(DinoOptions::default(), AlignConfig::default())?;
    let motions = [
        (0.002, 0.0, 0.0),
        (0.0, 0.0, 1.0),
        (0.0, 0.0, 2.0),
        (0.0, 0.0, 3.0),
        (0.003, -0.002, 2.0),
        (0.005, 0.0, 5.0),
        (-0.004, 0.006, -4.0),
        (0.0, 0.0, -7.0),
        (0.008, 0.004, 10.0),
        (0.0, 0.0, 0.0),
    ];
    let mut totals = [Vec::new(), Vec::new()];
    println!(
        "object motion (mm, mm, deg) | stage | est: yaw deg | err: mm deg | conf (inliers/pairs) | refine ms"
    );
    for (obj, (name, first, other, width)) in scenario::OBJECTS.iter().enumerate().take(2) {
        let live_image = if same { first } else { other };
        for &(dx, dy, yaw_deg) in &motions {
            let start = (0.01 * obj as f64, -0.01, 10.0);
            let t = scenario::trial(first, live_image, *width, start, Motion { dx, dy, yaw_deg })?;
            let b = p.bottleneck_from_image(t.bottleneck.clone())?;
            for refine in [false, true] {
                p.config.refine = refine;
                let out = p.step(
                    Some(&b),
                    &view_of(&t.live),
                    t.live.world_from_camera.as_ref(),
                );
                match out.alignment {
                    Ok(a) => {
                        let (te, re) =
                            scenario::errors(&a.camera_delta, &t.truth, &t.object_in_bottleneck);
                        let yaw = a.camera_delta.rotation.scaled_axis().z.to_degrees();
                        println!(
                            "{name} {:5.1} {:5.1} {:5.1} | {} | {yaw:6.2} | {:5.1} {:5.2} | {:.2} ({}/{}) | {:.0}",
                            dx * 1e3,
                            dy * 1e3,
                            yaw_deg,
                            a.stage,
                            te * 1e3,
                            re,
                            a.confidence(),
                            a.inliers,
                            a.pairs.len(),
                            out.timing.refine_ms
                        );
                        totals[usize::from(refine)].push(out.timing.total_ms);
                        if let Some(ph) = &a.photometric {
                            println!(
                                "      photometric: zncc {:.3}, {} samples",
                                ph.zncc, ph.samples
                            );
                        }
                        if let Some(d) = &a.dense {
                            println!(
                                "      dense: agreement {:.2}, min eigen {:.3}, {} samples, {} iterations",
                                d.agreement, d.min_eigen, d.samples, d.iterations
                            );
                        }
                    }
                    Err(e) => println!("{name} {dx} {dy} {yaw_deg} | error {e}"),
                }
            }
        }
    }
    for (name, mut t) in ["coarse only", "coarse + refinement"]
        .into_iter()
        .zip(totals)
    {
        t.sort_by(f64::total_cmp);
        if !t.is_empty() {
            println!(
                "{name}: median step {:.0} ms over {} frames",
                t[t.len() / 2],
                t.len()
            );
        }
    }
    Ok(())
}
